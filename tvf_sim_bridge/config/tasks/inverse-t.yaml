# Two blocks, a bridge block across them and one more block on the bridge.
name: inverse-t
split: train
stand: '2'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.0, 0.025, 1]
  - [0.0, 0.025, 2]
