# Harder tests (paper table more_obst): 4-8 static obstacles mixing cylinders, boxes, wall sections.
env:
  n_robots: 3
  mode: single
  max_steps: 500
  n_static_min: 4
  n_static_max: 8
  static_kinds: [cylinder, box, wall]
