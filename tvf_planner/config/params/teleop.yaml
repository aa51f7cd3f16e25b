# Parameters of tvf_planner's teleop_node (`--ros-args --params-file teleop.yaml`); `/**`
# applies them whatever the node's name and namespace. output_dir (the dataset root) and
# task have no default: the teleop launch file passes them.
/**:
  ros__parameters:
    # fr3 or panda, as the executor's: clicks and commands are in its base frame.
    robot: fr3
    split: train
    # -1: the next free episode number.
    seed: -1
    command_ack_timeout_s: 5.0
    pick_window_px: 1
    block_height_m: 0.04
    release_clearance_m: 0.005
    workspace_file: ''
    place_yaw_deg: 0.0
    max_image_age_s: 5.0
    # Relative names (`-r __ns:=/cell1` moves them). RViz publishes on /clicked_point:
    # remap it into a namespaced cell. '' = <heightmap_color_topic>_mouse_left.
    heightmap_color_topic: tvf/heightmap/color
    heightmap_height_topic: tvf/heightmap/height
    pixel_click_topic: ''
    clicked_point_topic: clicked_point
    place_yaw_topic: tvf/teleop/place_yaw_deg
    executor_status_topic: tvf/executor/status
    pick_place_topic: tvf/planner/pick_place
    status_topic: tvf/teleop/status
    finish_service: tvf/teleop/finish
    abort_service: tvf/teleop/abort
    undo_service: tvf/teleop/undo
    mark_random_service: tvf/teleop/mark_random
