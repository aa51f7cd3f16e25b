# The T stand with a tower of three on its odd tile.
name: t-tower
split: unseen
stand: t
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.05, 0.025, 0]
  - [0.05, 0.025, 1]
  - [0.05, 0.025, 2]
alternative_orders:  # the tower first
  - [2, 3, 4, 0, 1]
