# Stage 1 of the paper's curriculum (V-A): the empty walled arena, 3 robots, the paper's filter.
# The paper trains 4000 episodes x 3 seeds in Gazebo; this budget is sized for a 2-core CPU: 30k iterations
# of 3 seeds vmapped in ~47 min (docs/training.md: the update is the bottleneck, so environments are cheap).
env:
  n_robots: 3
  mode: train
  max_steps: 500
  reward_scale: 0.05  # the authors' code uses 2; smaller targets keep SAC's critic well scaled
  w_progress: 1000.0  # potential-based shaping of the centroid term (docs/env.md); 0 in the paper
filter:
  mode: paper
  iterations: 10
agent:
  critic: attention
  batch_size: 128
  lr: 0.0003
  gamma: 0.99
train:
  seeds: 1
  envs: 64
  iterations: 30000
  segment: 5000
  updates_per_iteration: 1
  warmup: 5000
  buffer_size: 1000000
  eval_episodes: 1000
  eval_steps: 500
