"""Default names and QoS of every topic and service of the TVF graph, in one place.

Each node takes these as parameter defaults, so a real robot is wired by remapping or by
parameters (README: real-robot bring-up). Only standard interfaces are used.
"""

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)

# Cameras, as RealSense drivers name them; `{camera}` is the calibration file's camera_name.
CAMERA_COLOR_TOPIC = '/{camera}/color/image_raw'
CAMERA_DEPTH_TOPIC = '/{camera}/aligned_depth_to_color/image_raw'
CAMERA_INFO_TOPIC = '/{camera}/color/camera_info'

# Perception output: the fused top-down maps, one stamp for both.
HEIGHTMAP_COLOR_TOPIC = '/tvf/heightmap/color'
HEIGHTMAP_HEIGHT_TOPIC = '/tvf/heightmap/height'
# Calibration self-check of the perception node (std_srvs/Trigger) and its diagnostics.
CALIBRATION_CHECK_SERVICE = '/tvf/perception/check_calibration'
CALIBRATION_REFINE_SERVICE = '/tvf/perception/refine_calibration'
DIAGNOSTICS_TOPIC = '/diagnostics'

# Planner.
PICK_PLACE_TOPIC = '/tvf/planner/pick_place'
IMAGINED_COLOR_TOPIC = '/tvf/planner/imagined/color'
IMAGINED_HEIGHT_TOPIC = '/tvf/planner/imagined/height'
GOAL_COLOR_TOPIC = '/tvf/planner/goal/color'
GOAL_HEIGHT_TOPIC = '/tvf/planner/goal/height'
PLANNER_STATUS_TOPIC = '/tvf/planner/status'
CAPTURE_GOAL_SERVICE = '/tvf/planner/capture_goal'
START_SERVICE = '/tvf/planner/start'
STOP_SERVICE = '/tvf/planner/stop'

# Executor and robot.
JOINT_STATES_TOPIC = '/joint_states'
JOINT_TRAJECTORY_TOPIC = '/panda_arm_controller/joint_trajectory'
SUCTION_SERVICE = '/suction/set'
SUCTION_GRASPED_TOPIC = '/suction/grasped'
EXECUTOR_STATUS_TOPIC = '/tvf/executor/status'
HAND_POSE_TOPIC = '/tvf/executor/hand_pose'

# Simulation only.
SIM_RESET_SERVICE = '/tvf/sim/reset'
SIM_SHOW_GOAL_SERVICE = '/tvf/sim/show_goal'
SIM_EVALUATE_SERVICE = '/tvf/sim/evaluate'
SIM_ORACLE_ACTION_TOPIC = '/tvf/sim/oracle_action'
# Fault injection: the simulated robot stops answering (std_srvs/SetBool).
SIM_SET_SILENT_SERVICE = '/tvf/sim/set_silent'

# Teleop.
CLICKED_POINT_TOPIC = '/clicked_point'
TELEOP_STATUS_TOPIC = '/tvf/teleop/status'
# rqt_image_view publishes left clicks on an image as geometry_msgs/Point on
# `<image topic>_mouse_left` (x the column, y the row).
IMAGE_CLICK_SUFFIX = '_mouse_left'
HEIGHTMAP_COLOR_CLICK_TOPIC = HEIGHTMAP_COLOR_TOPIC + IMAGE_CLICK_SUFFIX
TELEOP_PLACE_YAW_TOPIC = '/tvf/teleop/place_yaw_deg'
TELEOP_FINISH_SERVICE = '/tvf/teleop/finish'
TELEOP_ABORT_SERVICE = '/tvf/teleop/abort'
TELEOP_UNDO_SERVICE = '/tvf/teleop/undo'
TELEOP_MARK_RANDOM_SERVICE = '/tvf/teleop/mark_random'

# Drivers publish reliable; consumers of raw sensor streams use sensor-data QoS (best
# effort matches both reliable and best-effort publishers).
SENSOR_QOS = qos_profile_sensor_data

# What drivers (and the sim bridge standing in for them) publish: reliable, not replayed to
# late subscribers.
DRIVER_QOS = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)

# Maps, goals and statuses: a late subscriber (RViz, the planner started after perception)
# gets the latest message at once.
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Commands: reliable, not replayed to a node that joins later (a stale command must never
# move the robot).
COMMAND_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
