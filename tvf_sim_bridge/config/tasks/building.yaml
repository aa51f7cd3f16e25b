# A 2 x 2 wall with a bridge block on top.
name: building
split: unseen
stand: '2'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.0, 0.0, 1]
  - [0.0, 0.05, 1]
  - [0.0, 0.025, 2]
