# Two towers of three blocks side by side.
name: twin-tower
split: unseen
stand: '2'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.0, 0.0, 1]
  - [0.0, 0.05, 1]
  - [0.0, 0.0, 2]
  - [0.0, 0.05, 2]
