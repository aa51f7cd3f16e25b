# The square stand with one tile left empty (no task leaves a stand tile free) and a
# block on the corner.
name: l-corner
split: unseen
stand: square
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.05, 0.0, 0]
  - [0.0, 0.0, 1]
alternative_orders:  # the corner's tower first
  - [0, 3, 1, 2]
