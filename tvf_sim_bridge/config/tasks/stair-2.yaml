# Two blocks side by side and one on the first: a two-step stair.
name: stair-2
split: unseen
stand: '2'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.0, 0.0, 1]
alternative_orders:  # the upper step before the second block
  - [0, 2, 1]
