# The T stand with a second layer (plane-t has one): a bridge over its two aligned tiles.
name: t-bridge
split: unseen
stand: t
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.05, 0.025, 0]
  - [0.0, 0.025, 1]
alternative_orders:  # the bridge as soon as its two supports stand
  - [0, 1, 3, 2]
