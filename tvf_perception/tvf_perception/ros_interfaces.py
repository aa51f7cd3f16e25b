"""Default names and QoS of every topic and service of the TVF graph, and stamps, in one place.

Each node takes these as parameter defaults, so a real robot is wired by remapping or by
parameters (docs/real_cell_bringup.md). Only standard interfaces are used.

Every name is relative (no leading '/'): a node started without a namespace resolves them to
'/<name>' exactly as before, and `--ros-args -r __ns:=/cell1` moves all of a node's topics
and services under /cell1, so one namespace moves a whole cell.
"""

from dataclasses import dataclass

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, qos_profile_sensor_data, QoSProfile,
                       ReliabilityPolicy)

from tvf_perception.frame_sync import NS_PER_S  # noqa: F401 (re-exported for the nodes)

# Cameras, as RealSense drivers name them; `{camera}` is the calibration file's camera_name.
CAMERA_COLOR_TOPIC = '{camera}/color/image_raw'
CAMERA_DEPTH_TOPIC = '{camera}/aligned_depth_to_color/image_raw'
CAMERA_INFO_TOPIC = '{camera}/color/camera_info'


@dataclass(frozen=True)
class CameraTopics:
    """The camera topic parameters of the nodes that publish (sim bridge) or read
    (perception) the camera streams, `{camera}` in each."""

    color_topic: str = CAMERA_COLOR_TOPIC
    depth_topic: str = CAMERA_DEPTH_TOPIC
    camera_info_topic: str = CAMERA_INFO_TOPIC


# Perception output: the fused top-down maps, one stamp for both.
HEIGHTMAP_COLOR_TOPIC = 'tvf/heightmap/color'
HEIGHTMAP_HEIGHT_TOPIC = 'tvf/heightmap/height'
# Calibration self-check of the perception node (std_srvs/Trigger) and its diagnostics.
CALIBRATION_CHECK_SERVICE = 'tvf/perception/check_calibration'
CALIBRATION_REFINE_SERVICE = 'tvf/perception/refine_calibration'
# The ROS convention for node health: absolute, one topic for the whole system.
DIAGNOSTICS_TOPIC = '/diagnostics'

# Planner.
PICK_PLACE_TOPIC = 'tvf/planner/pick_place'
IMAGINED_COLOR_TOPIC = 'tvf/planner/imagined/color'
IMAGINED_HEIGHT_TOPIC = 'tvf/planner/imagined/height'
GOAL_COLOR_TOPIC = 'tvf/planner/goal/color'
GOAL_HEIGHT_TOPIC = 'tvf/planner/goal/height'
PLANNER_STATUS_TOPIC = 'tvf/planner/status'
# visualization_msgs/MarkerArray: the planned pick and place and the other proposals.
PLANNER_MARKERS_TOPIC = 'tvf/planner/markers'
CAPTURE_GOAL_SERVICE = 'tvf/planner/capture_goal'
START_SERVICE = 'tvf/planner/start'
STOP_SERVICE = 'tvf/planner/stop'

# Executor and robot.
JOINT_STATES_TOPIC = 'joint_states'
# `{robot_type}` is the robot description's `robot_type` (fr3, fer): franka_ros2 names its
# JointTrajectoryController `<robot_type>_arm_controller` (fr3_arm_controller in
# franka_fr3_moveit_config), and the controller listens on `<controller>/joint_trajectory`.
JOINT_TRAJECTORY_TOPIC = '{robot_type}_arm_controller/joint_trajectory'
SUCTION_SERVICE = 'suction/set'
SUCTION_GRASPED_TOPIC = 'suction/grasped'
EXECUTOR_STATUS_TOPIC = 'tvf/executor/status'
# std_srvs/Trigger: end the running command now, hold the arm where it is (suction as it is).
EXECUTOR_STOP_SERVICE = 'tvf/executor/stop'
# std_srvs/Trigger, the operator's decisions after a stop or an abort, while no command runs:
# put a held block down on the nearest free table spot (then home), or switch the suction
# off where the arm is (a held block drops there).
EXECUTOR_PUT_DOWN_SERVICE = 'tvf/executor/put_down'
EXECUTOR_RELEASE_SERVICE = 'tvf/executor/release'
HAND_POSE_TOPIC = 'tvf/executor/hand_pose'

# Simulation only.
SIM_RESET_SERVICE = 'tvf/sim/reset'
SIM_SHOW_GOAL_SERVICE = 'tvf/sim/show_goal'
SIM_EVALUATE_SERVICE = 'tvf/sim/evaluate'
SIM_ORACLE_ACTION_TOPIC = 'tvf/sim/oracle_action'
# Fault injection: the simulated robot stops answering (std_srvs/SetBool).
SIM_SET_SILENT_SERVICE = 'tvf/sim/set_silent'

# Teleop.
CLICKED_POINT_TOPIC = 'clicked_point'
TELEOP_STATUS_TOPIC = 'tvf/teleop/status'
# rqt_image_view publishes left clicks on an image as geometry_msgs/Point on
# `<image topic>_mouse_left` (x the column, y the row).
IMAGE_CLICK_SUFFIX = '_mouse_left'
TELEOP_PLACE_YAW_TOPIC = 'tvf/teleop/place_yaw_deg'
TELEOP_FINISH_SERVICE = 'tvf/teleop/finish'
TELEOP_ABORT_SERVICE = 'tvf/teleop/abort'
TELEOP_UNDO_SERVICE = 'tvf/teleop/undo'
TELEOP_MARK_RANDOM_SERVICE = 'tvf/teleop/mark_random'

# Drivers publish reliable; consumers of raw sensor streams use sensor-data QoS (best
# effort matches both reliable and best-effort publishers).
SENSOR_QOS = qos_profile_sensor_data


def _reliable(depth: int, durability: DurabilityPolicy) -> QoSProfile:
    """Every profile below: reliable, keeping the last `depth` messages."""
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE, durability=durability)


# What drivers (and the sim bridge standing in for them) publish: reliable, not replayed to
# late subscribers.
DRIVER_QOS = _reliable(5, DurabilityPolicy.VOLATILE)

# Maps, goals and statuses: a late subscriber (RViz, the planner started after perception)
# gets the latest message at once.
LATCHED_QOS = _reliable(1, DurabilityPolicy.TRANSIENT_LOCAL)

# Commands: reliable, not replayed to a node that joins later (a stale command must never
# move the robot).
COMMAND_QOS = _reliable(10, DurabilityPolicy.VOLATILE)

# Images subscribed reliably (perception's parameter reliable_images): best effort drops most
# megabyte-sized images between processes unless the DDS transport is tuned.
RELIABLE_SENSOR_QOS = _reliable(5, DurabilityPolicy.VOLATILE)

# /diagnostics, as diagnostic_aggregator and rqt_robot_monitor subscribe: reliable, volatile
# (every node republishes its status periodically, so nothing needs replaying).
DIAGNOSTICS_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)

# Executor statuses as their readers subscribe: reliable and latched like the publisher, deep
# enough to keep a refusal published right before the status of the command that executes.
EXECUTOR_STATUS_QOS = _reliable(10, DurabilityPolicy.TRANSIENT_LOCAL)


def stamp_to_ns(stamp) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)
