# Two layers of four blocks on the square stand.
name: pallet
split: unseen
stand: square
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.05, 0.0, 0]
  - [0.05, 0.05, 0]
  - [0.0, 0.0, 1]
  - [0.0, 0.05, 1]
  - [0.05, 0.0, 1]
  - [0.05, 0.05, 1]
