# Parameters of tvf_perception's perception_node (`--ros-args --params-file perception.yaml`),
# for a real cell; `/**` applies them whatever the node's name and namespace. calibration_file
# has no default: the launch files pass it (the cell's camera calibration YAML).
/**:
  ros__parameters:
    # fr3 or panda: the arm, whose base frame (fr3_link0, fer_link0) the maps are in and
    # every fixed camera's parent_frame must be (a wrist camera's: fr3_hand, fer_hand).
    robot: fr3
    # Empty: tvf_perception's config/workspace.yaml.
    workspace_file: ''
    # Relative names (`-r __ns:=/cell1` moves them); `{camera}` is each calibrated
    # camera's camera_name (realsense2_camera: camera/camera).
    color_topic: '{camera}/color/image_raw'
    depth_topic: '{camera}/aligned_depth_to_color/image_raw'
    camera_info_topic: '{camera}/color/camera_info'
    hand_pose_topic: tvf/executor/hand_pose
    heightmap_color_topic: tvf/heightmap/color
    heightmap_height_topic: tvf/heightmap/height
    # Colour and depth of one capture must be stamped this close (s); a wrist camera's
    # image this close to a hand pose.
    sync_tolerance_s: 0.05
    hand_pose_tolerance_s: 0.05
    camera_info_grace_s: 1.0
    sync_queue_size: 8
    # Sensor-data (best effort) image subscriptions, as for a driver on this host.
    reliable_images: false
    # Background filter (see config/perception.yaml): raise min_value on the real table to
    # drop dark shadows.
    min_height_m: 0.0025
    min_value: 0.0
    # Temporal filter: each camera's depth is the per-pixel median over this many frames of
    # the scene at rest, and a map is published once per window (8 at 30 fps: 0.27 s);
    # 1 = every set fused (see config/perception.yaml, section temporal_filter).
    temporal_frames: 8
