# Three blocks, two bridge blocks on them and a block on each bridge block.
name: palace
split: train
stand: '3'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.0, 0.10, 0]
  - [0.0, 0.025, 1]
  - [0.0, 0.075, 1]
  - [0.0, 0.025, 2]
  - [0.0, 0.075, 2]
alternative_orders:  # one side up to the top, then the other
  - [0, 1, 3, 5, 2, 4, 6]
  - [2, 1, 4, 6, 0, 3, 5]
