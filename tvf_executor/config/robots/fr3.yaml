# The Franka Research 3 (franka_ros2 robot_type `fr3`) with a suction cup, read through
# tvf_executor.robot.load_robot_description(robot='fr3').
robot_type: fr3
# The names on the wire (JointTrajectory, JointState): franka_ros2's <robot_type>_joint1..7
# (prefix them, e.g. left_fr3_joint1, by copying this file for an arm_prefix).
arm_joint_names: [fr3_joint1, fr3_joint2, fr3_joint3, fr3_joint4, fr3_joint5, fr3_joint6,
                  fr3_joint7]
# The kinematic model: the FR3 shares the Panda's kinematic parameters (link lengths and
# joint axes), so the pybullet Panda model serves for FK/IK; only names and limits differ.
model_joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5,
                    panda_joint6, panda_joint7]
# The model's link the suction tool is mounted on: the arm's hand frame
# (tvf_perception/config/workspace.yaml robot_frames), whose pose the executor publishes.
tool_mount_link: panda_hand
suction_tool:
  # As for the Panda (robots/panda.yaml): measure and set the real cup's offset.
  tip_offset_m: 0.165
  tip_radius_m: 0.01
  tip_length_m: 0.06
# The home / capture pose, inside the FR3's tighter joint 4 and joint 6 ranges as well.
home_joint_positions: [0.0, -1.2, 0.0, -2.8, 0.0, 1.6, 0.785]
# FR3 limits per joint 1..7 (REFERENCE section 8): positions are franka_description's
# URDF limits (tighter than the datasheet's); the FR3's velocity limits depend on the
# position near the ends of each range, so velocities are the constant "rectangular" ones
# Franka suggests for planners that ignore that (datasheet maxima 2.62 x4, 5.26, 4.18,
# 5.26); acceleration 10 and jerk 5000 on every joint.
joint_limits:
  position_min_rad: [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159]
  position_max_rad: [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159]
  velocity_max_rad_s: [2.0, 1.0, 1.5, 1.25, 3.0, 1.5, 3.0]
  acceleration_max_rad_s2: [10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0]
  jerk_max_rad_s3: [5000.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0]
# Cartesian translation limit of the flange (Franka datasheet, FR3).
cartesian_speed_max_m_s: 3.0
