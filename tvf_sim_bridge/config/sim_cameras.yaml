# The three simulated RGB-D cameras (REFERENCE section 2), written as a real calibration
# file is: ROS camera_calibration intrinsics plus the optical frame's pose (z forward,
# x right, y down) in its parent frame. Orientations are Ravens' Euler angles
# front (pi/4, pi, -pi/2), left (pi/4.5, pi, pi/4), right (pi/4.5, pi, 3 pi/4)
# turned into quaternions. The parent is the simulated Panda's base frame (fer_link0, robot
# panda); a simulated FR3 (robot fr3) needs a copy with fr3_link0.
cameras:
  - camera_name: front
    frame_id: front_camera_optical_frame
    image_width: 640
    image_height: 480
    camera_matrix: {rows: 3, cols: 3, data: [450.0, 0.0, 320.0, 0.0, 450.0, 240.0, 0.0, 0.0, 1.0]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [0.0, 0.0, 0.0, 0.0, 0.0]}
    depth_range_m: [0.01, 10.0]
    parent_frame: fer_link0
    pose_in_parent:
      position: [1.0, 0.0, 0.75]
      quat_xyzw: [0.653281482438, 0.653281482438, -0.270598050073, -0.270598050073]
  - camera_name: left
    frame_id: left_camera_optical_frame
    image_width: 640
    image_height: 480
    camera_matrix: {rows: 3, cols: 3, data: [450.0, 0.0, 320.0, 0.0, 450.0, 240.0, 0.0, 0.0, 1.0]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [0.0, 0.0, 0.0, 0.0, 0.0]}
    depth_range_m: [0.01, 10.0]
    parent_frame: fer_link0
    pose_in_parent:
      position: [0.0, 0.5, 0.75]
      quat_xyzw: [-0.35960479749, 0.868162779196, -0.315985410125, 0.130885442386]
  - camera_name: right
    frame_id: right_camera_optical_frame
    image_width: 640
    image_height: 480
    camera_matrix: {rows: 3, cols: 3, data: [450.0, 0.0, 320.0, 0.0, 450.0, 240.0, 0.0, 0.0, 1.0]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [0.0, 0.0, 0.0, 0.0, 0.0]}
    depth_range_m: [0.01, 10.0]
    parent_frame: fer_link0
    pose_in_parent:
      position: [0.0, -0.5, 0.75]
      quat_xyzw: [-0.868162779196, 0.35960479749, -0.130885442386, 0.315985410125]
