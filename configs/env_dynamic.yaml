# Harder tests (paper table more_obst): 3-4 dynamic obstacles bouncing off the walls.
env:
  n_robots: 3
  mode: single
  max_steps: 500
  n_dynamic_min: 3
  n_dynamic_max: 4
  dynamic_speed_max: 0.3
