# Three blocks, two bridge blocks on them and a bridge block on top.
name: pyramid
split: train
stand: '3'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.0, 0.10, 0]
  - [0.0, 0.025, 1]
  - [0.0, 0.075, 1]
  - [0.0, 0.05, 2]
alternative_orders:  # each bridge block as soon as its two supports stand
  - [0, 1, 3, 2, 4, 5]
  - [2, 1, 4, 0, 3, 5]
