#!/usr/bin/env bash
# Regenerate docs/reproduction.md from scratch: train every agent of the paper's table sims through
# both curriculum stages, evaluate every protocol, write the report.
#
#   bash benchmarks/reproduce.sh                 # the full budget: SEEDS=3, the configs' iterations
#   SEEDS=1 SCALE=0.25 bash benchmarks/reproduce.sh   # a quarter of the iterations, one seed
#   JOBS=2 bash benchmarks/reproduce.sh          # two agents training at a time
#   SMOKE=1 bash benchmarks/reproduce.sh         # the whole pipeline at a toy budget, to check it first
#
# SMOKE=1 trains every stage for 200 iterations and evaluates 20 episodes per case (SEEDS defaults to 1,
# ROOT to runs/smoke_repro), and writes the report and the fine-tune summary into ROOT instead of docs/
# and benchmarks/results/: every command of a real run, with numbers that mean nothing.
#
# Expected run time on the 2-core CPU of docs/ (AMD EPYC, ~40 training iterations/s per seed with the
# paper's networks, 64 environments): stage 1 = 120k iterations ~ 50 min per seed, stage 2 = 60k ~ 25 min.
# Seven trained agents x 2 stages x 3 seeds ~ 7 x 75 min x 3 ~ 26 h, plus evaluation (~1 h, of which the
# table sims' ~30 min repeat for each further seed, and ~1 h more for the ten more_obstacles evaluations of
# the prediction at the end, 390-460 s each as measured alone, 830-850 s with three jobs sharing the
# cores). With
# SEEDS=1 SCALE=0.25 JOBS=2 about 2 h, ~35 min more for ours_fp (1,299 s + 771 s, two trainings sharing
# the cores, on another 2-core machine) and ~40 min for ours_ft's stage 2 (2,423 s with two other
# trainings sharing the cores, on the Intel Xeon of the notes' fine-tune). Measured for
# docs/reproduction.md, the quarter-budget agents took 18 (MADDPG) to 51 (ours) min each with 2-3
# trainings sharing the cores, ~1 h 50 min in all.
# On a GPU the seeds vmap at little extra cost. With SEEDS=3 the seeds vmap on the CPU too: the 2-core
# AMD EPYC trained "ours" stage 1 at ~8.4 iterations/s for the 3 seeds (30k in 3,568 s, runs/s18), so a
# 3-seed stage 1 at the full budget is ~4 h alone. With JOBS=2 (runs/full3, ours and ours_nofilter stage 1
# side by side, 2026-12-18) ran at 6.0 and 6.3 iterations/s for their 3 seeds (benchmarks/train_rate.py),
# ~12.3 together: 1.46x one job, so a 3-seed stage 1 pair takes ~5.5 h; ours' stage 2 (60k, 3 seeds) took
# 9,699 s beside ours_nofilter's. The full budget at SEEDS=3 JOBS=2 is then ~28-30 h of training (the
# MADDPG agents train faster) and 3-4 h of evaluation. Keep ROOT on a disk that outlives the machine.
# Stopped at any point (a session's end, Ctrl-C), the script starts again where it was: finished runs
# are skipped, interrupted ones resume from their latest checkpoint (every train.segment iterations).
set -euo pipefail
cd "$(dirname "$0")/.."
SMOKE=${SMOKE:-0}
if [ "$SMOKE" = 1 ]; then ROOT=${ROOT:-runs/smoke_repro}; SEEDS=${SEEDS:-1}; else ROOT=${ROOT:-runs/repro}; SEEDS=${SEEDS:-3}; fi
SCALE=${SCALE:-1}
iters() { python -c "import yaml,sys; c=yaml.safe_load(open('$1'))['train']; s=c['segment']; print(max(s, int(c['iterations']*$SCALE)//s*s))"; }
I1=$(iters configs/paper_stage1.yaml)
I2=$(iters configs/paper_stage2.yaml)
SMOKE_SET=()  # added to every training command
EV_EPISODES=()  # added to every evaluation
REPORT=docs/reproduction.md
SUMMARY=formation_finetune  # benchmarks/results/NAME.json
if [ "$SMOKE" = 1 ]; then
  I1=200; I2=200
  SMOKE_SET=(--set train.segment=200 --set train.eval_episodes=20)
  EV_EPISODES=(--episodes 20)
  mkdir -p "$ROOT"
  REPORT=$ROOT/reproduction.md
  SUMMARY=$(cd "$ROOT" && pwd)/formation_finetune
fi

stage() {  # one training run: its name, then the train command's arguments. A run with its final
  # evaluation (eval_goal.json) is done; one with checkpoints only was interrupted, and goes on from its
  # latest (with its own config.yaml); the script can be stopped and started again at any point.
  local dir="$ROOT/$1"; shift
  if [ -f "$dir/eval_goal.json" ]; then return; fi
  if [ -d "$dir/checkpoints" ]; then python -m jaxform.train --resume "$dir"; else python -m jaxform.train "$@"; fi
}

train() {  # name, then --set overrides shared by both stages
  local name=$1; shift
  stage "${name}_stage1" --config configs/paper_stage1.yaml \
    --set train.out="$ROOT" --set train.name="${name}_stage1" --set train.seeds="$SEEDS" --set train.iterations="$I1" \
    "${SMOKE_SET[@]}" "$@"
  stage "${name}_stage2" --config configs/paper_stage2.yaml \
    --set train.out="$ROOT" --set train.name="${name}_stage2" --set train.seeds="$SEEDS" --set train.iterations="$I2" \
    --set train.init_from="$ROOT/${name}_stage1" "${SMOKE_SET[@]}" "$@"
}

# Each agent: name, then its --set overrides. JOBS=2 trains two agents at a time: on the 2-core CPU
# that gave ~1.5x the throughput of one (one training program does not keep both cores busy).
AGENTS=("ours"
        "ours_nofilter --set filter.mode=off"
        "masac --set agent.critic=central --set filter.mode=off"
        "masac_filter --set agent.critic=central"
        "maddpg --set agent.algorithm=maddpg --set agent.critic=central --set filter.mode=off"
        "maddpg_filter --set agent.algorithm=maddpg --set agent.critic=central"
        "ours_fp --set env.w_formation_progress=1000")  # ours with the formation's shaping term (not in the paper)
JOBS=${JOBS:-1}
mkdir -p "$ROOT/logs"
running=0
for spec in "${AGENTS[@]}"; do
  if [ "$JOBS" -le 1 ]; then
    train $spec
  else
    echo "training ${spec%% *} (log: $ROOT/logs/${spec%% *}.log)"
    train $spec > "$ROOT/logs/${spec%% *}.log" 2>&1 &
    running=$((running + 1))
    if [ "$running" -ge "$JOBS" ]; then wait -n; running=$((running - 1)); fi
  fi
done
wait
# Beyond the paper: the formation's shaping in stage 2 only, from our unshaped stage 1 (the notes,
# "Formation shaping": it tightens the S-path formation by 0.2-0.3 m on both stage 1s measured; whether
# it adds single-goal success or costs it varied with the stage 1 and the seed).
stage ours_ft_stage2 --config configs/paper_stage2.yaml \
  --set train.out="$ROOT" --set train.name=ours_ft_stage2 --set train.seeds="$SEEDS" --set train.iterations="$I2" \
  --set train.init_from="$ROOT/ours_stage1" --set env.w_formation_progress=1000 "${SMOKE_SET[@]}"

ev() { python -m jaxform.evaluate "$@" "${EV_EPISODES[@]}" --skip-existing; }  # an evaluation finished in an earlier sitting is kept
# The table sims: every trained seed of each agent (the report gives their mean +- sd), GIFs of seed 0.
evs() { ev "$@"; for s in $(seq 1 $((SEEDS - 1))); do ev "$@" --agent-seed "$s" --render 0; done; }
for p in goal goal_obstacles spath; do
  evs "$ROOT/ours_stage2" --protocol $p --filter paper
  evs "$ROOT/ours_stage2" --protocol $p --filter certified --render "$([ "$p" = spath ] && echo 1 || echo 0)"
  evs "$ROOT/ours_stage2" --protocol $p --filter off
  evs "$ROOT/ours_fp_stage2" --protocol $p --filter paper
  evs "$ROOT/ours_fp_stage2" --protocol $p --filter certified
  evs "$ROOT/masac_stage2" --protocol $p --filter off
  evs "$ROOT/maddpg_stage2" --protocol $p --filter off
  evs "$ROOT/masac_filter_stage2" --protocol $p --filter paper
  evs "$ROOT/maddpg_filter_stage2" --protocol $p --filter paper
  ev dmpc --config configs/paper_stage1.yaml --set train.out="$ROOT" --protocol $p --filter off
  evs "$ROOT/ours_ft_stage2" --protocol $p --filter paper
done
python benchmarks/eval_summary.py "$ROOT/ours_stage2" "$ROOT/ours_ft_stage2" "$ROOT/ours_fp_stage2" --name "$SUMMARY" \
  --agent-seeds "$(seq -s, 0 $((SEEDS - 1)))"
# Our other tables with the certified check and with the paper's filter (the report shows both); GIFs of
# the five configurations (and, above, of an S-path) come from the certified evaluation.
for p in configs configs_obstacles more_obstacles generalisation; do
  ev "$ROOT/ours_stage2" --protocol $p --filter certified --render "$([ "$p" = configs ] && echo 1 || echo 0)"
  ev "$ROOT/ours_stage2" --protocol $p --filter paper
done
# Beyond the paper: the filter with the oracle's velocities among dynamic obstacles (the notes and
# docs/safety.md, "Prediction and the dodge"; ~7 min per line on the 2-core CPU).
for a in ours_stage2 ours_fp_stage2; do
  for f in certified paper; do
    ev "$ROOT/$a" --protocol more_obstacles --filter $f --set filter.prediction=oracle
  done
  ev "$ROOT/$a" --protocol more_obstacles --filter certified --set filter.prediction=oracle --set filter.nmpc_prediction=false
  ev "$ROOT/$a" --protocol more_obstacles --filter certified --set filter.prediction=scan  # the robot's own scans
done
ev "$ROOT/ours_fp_stage2" --protocol more_obstacles --filter certified
ev "$ROOT/ours_fp_stage2" --protocol more_obstacles --filter paper
python -m jaxform.report --root "$ROOT" --out "$REPORT" --notes docs/reproduction_notes.md
