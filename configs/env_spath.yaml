# S-shaped paths (paper V-B): 8 paths x 15 start configurations, 200 steps per target.
env:
  n_robots: 3
  mode: path
  path_len: 6
  target_steps: 200
  max_steps: 1200
