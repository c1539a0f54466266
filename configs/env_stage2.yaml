# Stage 2 (paper V-A): three random cylinders of radius 0.15-0.3 m.
env:
  n_robots: 3
  mode: train
  start: random
  n_static_min: 3
  n_static_max: 3
  static_kinds: [cylinder]
