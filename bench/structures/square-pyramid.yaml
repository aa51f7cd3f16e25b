# Four blocks on the square stand and one on top resting on all four.
name: square-pyramid
split: unseen
stand: square
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.05, 0.0, 0]
  - [0.05, 0.05, 0]
  - [0.025, 0.025, 1]
