# Stage 2 (V-A): three random cylinders, starting from stage 1's agents (train.init_from).
# Same learner and filter as configs/paper_stage1.yaml, plus three departures (docs/reproduction.md,
# "Departures"): each robot observes its stuck counter, the formation's shaping term, and SAC's entropy
# target lowered over the first 20k iterations so that training meets the deterministic policy's stops.
# 3 seeds vmapped (--set train.seeds=3): ~80 min on a 2-core CPU beside a second such run.
env:
  n_robots: 3
  mode: train
  max_steps: 500
  reward_scale: 0.05
  w_progress: 1000.0
  w_formation_progress: 2000.0  # potential-based shaping of the formation term; 0 in the paper (1000 / 3000: docs/notes.md)
  n_static_min: 3
  n_static_max: 3
  observe_stuck: true  # the stuck rule's count as the last observation column; not in the paper
filter:
  mode: paper
  iterations: 10
agent:
  critic: attention
  batch_size: 128
  lr: 0.0003
  gamma: 0.99
  target_entropy_end: -10.0  # from the default -2 (SAC's -|A|)
  target_entropy_iterations: 20000
train:
  seeds: 1
  envs: 64
  iterations: 30000
  segment: 5000
  updates_per_iteration: 1
  warmup: 5000
  buffer_size: 1000000
  init_from: runs/paper_stage1
  eval_episodes: 1000
  eval_steps: 500
