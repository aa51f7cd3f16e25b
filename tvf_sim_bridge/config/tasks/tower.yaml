# Three blocks stacked on the one-tile stand.
name: tower
split: train
stand: '1'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.0, 1]
  - [0.0, 0.0, 2]
