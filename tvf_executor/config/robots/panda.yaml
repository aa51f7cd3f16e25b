# The Franka Panda (franka_ros2 robot_type `fer`) with a suction cup: the one description of
# the arm that the executor (IK, trajectories, limit checks) and the sim bridge (pybullet
# model) both read through tvf_executor.robot.load_robot_description(robot='panda').
robot_type: fer
# The names on the wire (JointTrajectory, JointState): franka_ros2's <robot_type>_joint1..7.
arm_joint_names: [fer_joint1, fer_joint2, fer_joint3, fer_joint4, fer_joint5, fer_joint6,
                  fer_joint7]
# The same joints in the kinematic model (pybullet_data franka_panda/panda.urdf), in order.
model_joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5,
                    panda_joint6, panda_joint7]
# The model's link the suction tool is mounted on: the arm's hand frame
# (tvf_perception/config/workspace.yaml robot_frames), whose pose the executor publishes.
tool_mount_link: panda_hand
suction_tool:
  # The suction tip (the point that touches a block's top) lies this far below the
  # mount link along its z axis: a 6 cm suction extension below the URDF's grasp target
  # (panda_grasptarget, 0.105 m). With the bare 0.105 m the hand itself swept over a
  # three-block tower beside a block placed on the table; much longer and the far corners
  # of the workspace go out of reach at travel height.
  tip_offset_m: 0.165
  # The collision body of the tip: a cylinder ending at the tip point.
  tip_radius_m: 0.01
  tip_length_m: 0.06
# Joint positions (rad) of the home / capture pose: tip at about (0.21, 0, 0.32) m, outside
# the workspace and above its z range, so the arm hides nothing the cameras need to see.
home_joint_positions: [0.0, -1.2, 0.0, -2.8, 0.0, 1.6, 0.785]
# Franka Panda limits per joint 1..7 (Franka's datasheet; REFERENCE section 6).
joint_limits:
  position_min_rad: [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
  position_max_rad: [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
  velocity_max_rad_s: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
  acceleration_max_rad_s2: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
  jerk_max_rad_s3: [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]
# Cartesian translation limit of the flange (Franka datasheet, FER): a ceiling that the
# executor's max_tip_speed_m_s must stay below.
cartesian_speed_max_m_s: 1.7
