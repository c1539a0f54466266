# Stage 2 (V-A): three random cylinders, starting from stage 1's agents (train.init_from).
# Same learner, filter and budget shape as configs/paper_stage1.yaml.
env:
  n_robots: 3
  mode: train
  max_steps: 500
  reward_scale: 0.05
  w_progress: 1000.0
  n_static_min: 3
  n_static_max: 3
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
  iterations: 60000
  segment: 5000
  updates_per_iteration: 1
  warmup: 5000
  buffer_size: 1000000
  init_from: runs/paper_stage1
  eval_episodes: 1000
  eval_steps: 500
