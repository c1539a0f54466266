# Stage 2 (V-A): three random cylinders, starting from stage 1's agents (set train.init_from).
env:
  n_robots: 3
  mode: train
  max_steps: 500
  reward_scale: 0.05
  n_static_min: 3
  n_static_max: 3
filter:
  mode: paper
  iterations: 10
agent:
  critic: attention
  batch_size: 128
train:
  seeds: 1
  envs: 16
  iterations: 40000
  segment: 2000
  updates_per_iteration: 2
  warmup: 5000
  buffer_size: 1000000
  init_from: runs/paper_stage1
  eval_episodes: 1000
  eval_steps: 500
