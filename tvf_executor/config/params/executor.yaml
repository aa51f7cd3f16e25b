# Parameters of tvf_executor's executor_node for a real arm
# (`--ros-args --params-file executor.yaml`). `/**` applies them whatever the node's name and
# namespace. The values are the node's defaults (tvf_executor.execution.ExecutorConfig and
# tvf_perception.ros_interfaces); a test loads this file into the node, so a misspelt or
# retired name fails there. The simulator runs with executor_sim.yaml instead.
/**:
  ros__parameters:
    # The arm: fr3 (joints fr3_joint1..7) or panda (fer_joint1..7); config/robots/<robot>.yaml.
    robot: fr3
    # Wiring. Relative names: `-r __ns:=/cell1` moves them all. `{robot_type}` is fr3 or fer:
    # the JointTrajectoryController franka_ros2 calls <robot_type>_arm_controller.
    pick_place_topic: tvf/planner/pick_place
    trajectory_topic: '{robot_type}_arm_controller/joint_trajectory'
    joint_states_topic: joint_states
    suction_service: suction/set
    suction_grasped_topic: suction/grasped
    status_topic: tvf/executor/status
    hand_pose_topic: tvf/executor/hand_pose
    stop_service: tvf/executor/stop
    release_service: tvf/executor/release
    put_down_service: tvf/executor/put_down
    # The put-down service finds a free table spot in perception's latest heightmap.
    heightmap_height_topic: tvf/heightmap/height
    status_period_s: 1.0
    # Health on /diagnostics: every this many seconds, and on change.
    diagnostics_period_s: 1.0
    # Empty: tvf_perception's config/workspace.yaml and config/robots/<robot>.yaml.
    workspace_file: ''
    robot_description_file: ''
    # A phase is done when every joint is this close (rad) to its final point, at the
    # latest motion_timeout_s after the trajectory's own duration.
    goal_tolerance_rad: 0.005
    motion_timeout_s: 2.0
    # Joint states older than this mean the robot stopped answering: the run aborts.
    joint_state_timeout_s: 0.5
    suction_timeout_s: 1.0
    # A suction request unanswered this long is sent again, within suction_timeout_s.
    suction_retry_s: 0.5
    grasp_timeout_s: 0.5
    approach_height_m: 0.1
    # Lowest tip height while carrying: the held block's bottom is one block lower, and must
    # pass above the tallest structure (three blocks on a stand: 0.125 m).
    transfer_height_m: 0.2
    # Speeds for a first bring-up: 0.4 of the joint velocity, acceleration and jerk limits,
    # the suction tip never faster than 0.25 m/s (the flange may do 3.0 m/s on an FR3,
    # 1.7 m/s on a Panda), and the last 3 cm onto a block or onto its place at 0.05 m/s.
    safety_factor: 0.4
    max_tip_speed_m_s: 0.25
    final_approach_distance_m: 0.03
    final_approach_speed_m_s: 0.05
    # Where put_down releases a held block: a 4 cm block on the table plus 5 mm.
    put_down_tip_height_m: 0.045
    sample_dt_s: 0.01
    max_tilt_rad: 0.01
    hold_time_s: 0.2
    # End every command at the home pose so that the cameras see the whole scene.
    return_home: true
    poll_period_s: 0.005
    # The suction switches at the bottom of a descent only once every joint moves slower
    # than settle_speed_rad_s over settle_window_s of joint states (the controller may still
    # be closing the last millimetres when the trajectory's duration is over).
    settle_speed_rad_s: 0.005
    settle_window_s: 0.05
    # Where the suction holds nothing at the commanded pick height, the tip goes on down
    # pick_search_step_m at a time at the final approach speed, switching the suction on at
    # each step, at most pick_search_depth_m (0: no search): a map from real depth cameras
    # reads a block's top a few millimetres high now and then. The step must not exceed the
    # distance at which the cup takes hold of a block (its compliance).
    pick_search_depth_m: 0.006
    pick_search_step_m: 0.002
