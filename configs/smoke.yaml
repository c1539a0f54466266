# The README default: stage 1 (empty arena), a few minutes on a laptop CPU.
env:
  n_robots: 3
  mode: train
  max_steps: 500
filter:
  mode: paper
  iterations: 10
agent:
  critic: attention
  batch_size: 128
train:
  seeds: 1
  envs: 16
  iterations: 1000
  segment: 250
  updates_per_iteration: 1
  warmup: 2000
  buffer_size: 50000
  eval_episodes: 100
  eval_steps: 400
