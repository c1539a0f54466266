# Stage 3 (not in the paper): stage 2's agents a further 12k iterations with the formation's shaping
# weight raised, at SAC's final entropy target and a third of stage 2's learning rate. Raised from the
# start of stage 2 the robots learn to wait for one another and stop; raised once they reach the goals it
# tightens the formation. At 3e-4 and 6k, one seed in three drifted into hovering near a target at any
# weight past 4000 (docs/reproduction.md, "Stage 3"). A fresh replay buffer: stage 2's rewards used another
# weight. 3 seeds vmapped (--set train.seeds=3): 551 s on the 2-core AMD EPYC of docs/reproduction.md, alone.
env:
  n_robots: 3
  mode: train
  max_steps: 500
  reward_scale: 0.05
  w_progress: 1000.0
  w_formation_progress: 4500.0  # stage 2: 2000 (the sweep: docs/reproduction.md)
  n_static_min: 3
  n_static_max: 3
  observe_stuck: true
filter:
  mode: paper
  iterations: 10
agent:
  critic: attention
  batch_size: 128
  lr: 0.0001  # stage 2: 3e-4
  gamma: 0.99
  target_entropy: -10.0  # stage 2's final target, held
train:
  seeds: 1
  envs: 64
  iterations: 12000
  segment: 3000
  updates_per_iteration: 1
  warmup: 1000  # 16 iterations of random actions (the buffer counts transitions, 64 per iteration)
  buffer_size: 1000000
  init_from: runs/paper_stage2
  eval_episodes: 1000
  eval_steps: 500
