# Parameters of tvf_executor's executor_node (`--ros-args --params-file executor.yaml`).
# The values are the node's defaults (tvf_executor.execution.ExecutorConfig and
# tvf_perception.ros_interfaces); a test loads this file into the node, so a misspelt or
# retired name fails there. Change what the robot needs: the controller's topic, timeouts.
executor_node:
  ros__parameters:
    # Wiring (ros2_control's JointTrajectoryController listens on <controller>/joint_trajectory).
    pick_place_topic: /tvf/planner/pick_place
    trajectory_topic: /panda_arm_controller/joint_trajectory
    joint_states_topic: /joint_states
    suction_service: /suction/set
    suction_grasped_topic: /suction/grasped
    status_topic: /tvf/executor/status
    hand_pose_topic: /tvf/executor/hand_pose
    status_period_s: 1.0
    # Empty: the packages' config/workspace.yaml and config/robot.yaml.
    workspace_file: ''
    robot_description_file: ''
    # A phase is done when every joint is this close (rad) to its final point, at the
    # latest motion_timeout_s after the trajectory's own duration.
    goal_tolerance_rad: 0.005
    motion_timeout_s: 2.0
    # Joint states older than this mean the robot stopped answering: the run aborts.
    joint_state_timeout_s: 0.5
    suction_timeout_s: 1.0
    grasp_timeout_s: 0.5
    approach_height_m: 0.1
    # Lowest tip height while carrying: the held block's bottom is one block lower, and must
    # pass above the tallest structure (three blocks on a stand: 0.125 m).
    transfer_height_m: 0.2
    # Fraction of the Franka velocity, acceleration and jerk limits that motions use.
    safety_factor: 0.9
    sample_dt_s: 0.01
    max_tilt_rad: 0.01
    hold_time_s: 0.2
    # End every command at the home pose so that the cameras see the whole scene.
    return_home: true
    poll_period_s: 0.005
