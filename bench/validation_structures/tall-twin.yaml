# For validation seeds only (never a test-seed table): taller than any training task,
# a tower of four beside a tower of two on the two-tile stand.
name: tall-twin
split: unseen
stand: '2'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.05, 0]
  - [0.0, 0.0, 1]
  - [0.0, 0.05, 1]
  - [0.0, 0.0, 2]
  - [0.0, 0.0, 3]
