# Taller than any training task: four blocks on one tile (tower has three).
name: tower-4
split: unseen
stand: '1'
targets:  # build order, stand frame: [x_m, y_m, layer]
  - [0.0, 0.0, 0]
  - [0.0, 0.0, 1]
  - [0.0, 0.0, 2]
  - [0.0, 0.0, 3]
