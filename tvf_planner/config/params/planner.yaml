# Parameters of tvf_planner's planner_node (`--ros-args --params-file planner.yaml`); `/**`
# applies them whatever the node's name and namespace. gctn_checkpoint and vf_checkpoint are
# left to their defaults: the shipped models in share/tvf_planner/models.
/**:
  ros__parameters:
    # fr3 or panda, as the executor's: commands are sent in its base frame (fr3_link0,
    # fer_link0).
    robot: fr3
    # tvf-large, tvf-small, gctn (or oracle, in simulation only).
    policy: tvf-large
    # 0: the policy's own K and depth.
    k: 0
    depth: 0
    # true: place at the sub-bin peak of GCTN's rotation values; false: at the bin centre,
    # as the paper does (docs/results.md).
    refine_rotation: true
    # true: pick at the centre of the block the map shows and set it on the goal's block
    # and yaw there (search.goal_alignment); false: GCTN's pixel centres, as the paper does.
    align_to_goal: true
    max_steps: 8
    # 0: any number of the max_steps may move something (retries and corrections).
    max_moves: 0
    # true: a planned step that would set its block down where it stands is not sent and
    # the run finishes ('finished: nothing left to move').
    finish_on_no_op: true
    # torch (and ONNX Runtime) threads for planning; 0: one per core.
    torch_threads: 1
    # An observation older than this is not planned on (s).
    max_observation_age_s: 5.0
    command_ack_timeout_s: 5.0
    oracle_timeout_s: 5.0
    decide_period_s: 0.05
    pick_window_px: 1
    block_height_m: 0.04
    release_clearance_m: 0.005
    goal_xy_tolerance_m: 0.01
    goal_max_pixels: 6
    workspace_file: ''
    # Relative names (`-r __ns:=/cell1` moves them).
    heightmap_color_topic: tvf/heightmap/color
    heightmap_height_topic: tvf/heightmap/height
    executor_status_topic: tvf/executor/status
    oracle_action_topic: tvf/sim/oracle_action
    pick_place_topic: tvf/planner/pick_place
    imagined_color_topic: tvf/planner/imagined/color
    imagined_height_topic: tvf/planner/imagined/height
    goal_color_topic: tvf/planner/goal/color
    goal_height_topic: tvf/planner/goal/height
    status_topic: tvf/planner/status
    markers_topic: tvf/planner/markers
    capture_goal_service: tvf/planner/capture_goal
    start_service: tvf/planner/start
    stop_service: tvf/planner/stop
