# Three blocks side by side on the three-tile stand.
name: row
split: train
stand: '3'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.0, 0.10, 0]
