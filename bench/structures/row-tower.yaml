# A row of three with a tower of two more on its middle block.
name: row-tower
split: unseen
stand: '3'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.0, 0.10, 0]
  - [0.0, 0.05, 1]
  - [0.0, 0.05, 2]
alternative_orders:  # the tower before the row's ends
  - [1, 3, 4, 0, 2]
