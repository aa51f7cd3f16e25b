# Parameters of tvf_sim_bridge's sim_bridge_node (`--ros-args --params-file sim_bridge.yaml`);
# `/**` applies them whatever the node's name and namespace.
/**:
  ros__parameters:
    task: tower
    seed: 0
    # The arm whose names and limits the simulated Panda takes: panda (fer_joint*) or fr3.
    # The executor must use the same (config/params/executor_sim.yaml: panda).
    robot: panda
    # Empty: config/sim_cameras.yaml.
    calibration_file: ''
    camera_rate_hz: 2.0
    depth_encoding: 32FC1
    joint_state_rate_hz: 100.0
    suction_state_rate_hz: 10.0
    max_catch_up_s: 0.25
    silent: false
    # Relative names (`-r __ns:=/cell1` moves them).
    joint_states_topic: joint_states
    trajectory_topic: '{robot_type}_arm_controller/joint_trajectory'
    suction_service: suction/set
    suction_grasped_topic: suction/grasped
    color_topic: '{camera}/color/image_raw'
    depth_topic: '{camera}/aligned_depth_to_color/image_raw'
    camera_info_topic: '{camera}/color/camera_info'
    reset_service: tvf/sim/reset
    show_goal_service: tvf/sim/show_goal
    evaluate_service: tvf/sim/evaluate
    set_silent_service: tvf/sim/set_silent
    oracle_action_topic: tvf/sim/oracle_action
