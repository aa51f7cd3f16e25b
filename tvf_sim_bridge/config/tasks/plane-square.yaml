# Four blocks flat on the square stand.
name: plane-square
split: unseen
stand: square
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.05, 0.0, 0]
  - [0.05, 0.05, 0]
