# A three-step stair on the three-tile stand.
name: stair-3
split: unseen
stand: '3'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.0, 0.10, 0]
  - [0.0, 0.0, 1]
  - [0.0, 0.05, 1]
  - [0.0, 0.0, 2]
