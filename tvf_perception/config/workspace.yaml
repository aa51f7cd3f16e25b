# The one definition of the tabletop workspace: every package reads it through
# tvf_perception.workspace.load_workspace(). Bounds are in the robot base frame.
frame_id: panda_link0
x_range_m: [0.25, 0.75]
y_range_m: [-0.25, 0.25]
# Heights are measured from the table top (z = 0 in the base frame); points above
# z_max (the arm, a held block on its way) are left out of the heightmap.
z_range_m: [0.0, 0.28]
# 6.25 mm/pixel: an 80 x 80 map of the 0.5 m x 0.5 m table. The paper used 160 x 160
# (3.125 mm); a quarter of the pixels is what lets GCTN, foresight and the tree search train
# and plan on a 2-core CPU (see models/README.md). A 4 cm block still spans 6.4 pixels.
pixel_size_m: 0.00625
