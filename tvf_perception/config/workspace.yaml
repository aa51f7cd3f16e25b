# The one definition of the tabletop workspace: every package reads it through
# tvf_perception.workspace.load_workspace(). Bounds are in the robot base frame.
# The arm's frames per value of the nodes' `robot` parameter, as franka_description names
# them on ROS 2 Jazzy (<robot_type>_link0, <robot_type>_hand). base_frame: every map,
# command, hand pose and fixed camera is given in it (z up, the table top at z = 0).
# hand_frame: the hand (the flange turned -45 deg about z), the parent of wrist cameras and
# the link whose pose the executor publishes. For an arm_prefix (left_fr3_link0) pass a copy
# of this file as every node's workspace_file.
robot_frames:
  fr3: {base_frame: fr3_link0, hand_frame: fr3_hand}
  panda: {base_frame: fer_link0, hand_frame: fer_hand}
x_range_m: [0.25, 0.75]
y_range_m: [-0.25, 0.25]
# Heights are measured from the table top (z = 0 in the base frame); points above
# z_max (the arm, a held block on its way) are left out of the heightmap.
z_range_m: [0.0, 0.28]
# 6.25 mm/pixel: an 80 x 80 map of the 0.5 m x 0.5 m table. The paper used 160 x 160
# (3.125 mm); a quarter of the pixels is what lets GCTN, foresight and the tree search train
# and plan on a 2-core CPU (see models/README.md). A 4 cm block still spans 6.4 pixels.
pixel_size_m: 0.00625
