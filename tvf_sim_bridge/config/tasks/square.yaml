# A 2 x 2 wall standing on the two-tile stand.
name: square
split: train
stand: '2'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.0, 0.0, 1]
  - [0.0, 0.05, 1]
alternative_orders:  # column by column
  - [0, 2, 1, 3]
  - [1, 3, 0, 2]
