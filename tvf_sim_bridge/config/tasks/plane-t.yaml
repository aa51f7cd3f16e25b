# Three blocks flat on the T-shaped stand.
name: plane-t
split: unseen
stand: t
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.05, 0.025, 0]
