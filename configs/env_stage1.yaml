# Stage 1 (paper V-A): the empty walled arena, 3 robots, training episodes.
env:
  n_robots: 3
  mode: train
  start: random
