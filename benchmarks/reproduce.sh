#!/usr/bin/env bash
# Regenerate docs/reproduction.md from scratch: train every agent of the paper's table sims through
# the paper's two curriculum stages, ours also through our third (configs/stage3_formation.yaml: the
# formation's weight raised; part of our method, not of the paper's training, and it costs MASAC most of
# its success: docs/reproduction.md), evaluate every protocol, write the report.
#
#   bash benchmarks/reproduce.sh                 # the full budget: SEEDS=3, the configs' iterations
#   SEEDS=1 SCALE=0.25 bash benchmarks/reproduce.sh   # a quarter of the iterations, one seed
#   JOBS=2 bash benchmarks/reproduce.sh          # two agents training at a time
#   SMOKE=1 bash benchmarks/reproduce.sh         # the whole pipeline at a toy budget, to check it first
#
# SMOKE=1: 200 iterations per stage, 20 episodes per case, into runs/smoke_repro (docs/ untouched).
# Full budget, SEEDS=3 JOBS=2: ~10-11 h of training on the 2-core AMD EPYC of docs/ (one agent: stage 1
# in 50 min, stage 2 in 36 min, stage 3 in 14 min: the committed agent's logs), ~4 h on a 2-core
# Intel Xeon (stage 2 in 31 min), then 3-4 h of evaluation.
# Stopped at any point, it starts again where it was: finished runs are skipped, interrupted ones resume.
set -euo pipefail
cd "$(dirname "$0")/.."
SMOKE=${SMOKE:-0}
if [ "$SMOKE" = 1 ]; then ROOT=${ROOT:-runs/smoke_repro}; SEEDS=${SEEDS:-1}; else ROOT=${ROOT:-runs/repro}; SEEDS=${SEEDS:-3}; fi
SCALE=${SCALE:-1}
iters() { python -c "import yaml,sys; c=yaml.safe_load(open('$1'))['train']; s=c['segment']; print(max(s, int(c['iterations']*$SCALE)//s*s))"; }
I1=$(iters configs/paper_stage1.yaml)
I2=$(iters configs/paper_stage2.yaml)
I3=$(iters configs/stage3_formation.yaml)
W3=$(python -c "import yaml; print(yaml.safe_load(open('configs/stage3_formation.yaml'))['env']['w_formation_progress'])")
SMOKE_SET=()  # added to every training command
EV_EPISODES=()  # added to every evaluation
REPORT=docs/reproduction.md
if [ "$SMOKE" = 1 ]; then
  I1=200; I2=200; I3=200
  SMOKE_SET=(--set train.segment=200 --set train.eval_episodes=20)
  EV_EPISODES=(--episodes 20)
  mkdir -p "$ROOT"
  REPORT=$ROOT/reproduction.md
fi

stage() {  # one training run: its name, then the train command's arguments. A run with its end-of-training
  # check (eval/goal_<filter>.json) is done; one with checkpoints only was interrupted, and goes on from its
  # latest (with its own config.yaml); the script can be stopped and started again at any point.
  local dir="$ROOT/$1"; shift
  if compgen -G "$dir/eval/goal_*.json" > /dev/null; then return; fi
  if [ -d "$dir/checkpoints" ]; then python -m jaxform.train --resume "$dir"; else python -m jaxform.train "$@"; fi
}

train() {  # name, its stage count (2: the paper's; 3: and ours), then --set overrides shared by its stages
  local name=$1 stages=$2; shift 2
  stage "${name}_stage1" --config configs/paper_stage1.yaml \
    --set train.out="$ROOT" --set train.name="${name}_stage1" --set train.seeds="$SEEDS" --set train.iterations="$I1" \
    "${SMOKE_SET[@]}" "$@"
  stage "${name}_stage2" --config configs/paper_stage2.yaml \
    --set train.out="$ROOT" --set train.name="${name}_stage2" --set train.seeds="$SEEDS" --set train.iterations="$I2" \
    --set train.init_from="$ROOT/${name}_stage1" "${SMOKE_SET[@]}" "$@"
  if [ "$stages" -lt 3 ]; then return; fi
  # stage 3's own formation weight wins over an agent's (ours_fp sets stage 1's)
  stage "${name}_stage3" --config configs/stage3_formation.yaml \
    --set train.out="$ROOT" --set train.name="${name}_stage3" --set train.seeds="$SEEDS" --set train.iterations="$I3" \
    --set train.init_from="$ROOT/${name}_stage2" "${SMOKE_SET[@]}" "$@" --set env.w_formation_progress="$W3"
}

# Each agent: name, stages, then its --set overrides. JOBS=2 trains two agents at a time: on the 2-core CPU
# that gave ~1.5x the throughput of one (one training program does not keep both cores busy).
AGENTS=("ours 3"
        "ours_nofilter 3 --set filter.mode=off"
        "masac 2 --set agent.critic=central --set filter.mode=off"
        "masac_filter 2 --set agent.critic=central"
        "maddpg 2 --set agent.algorithm=maddpg --set agent.critic=central --set filter.mode=off"
        "maddpg_filter 2 --set agent.algorithm=maddpg --set agent.critic=central"
        "ours_fp 3 --set env.w_formation_progress=2000")  # the formation's shaping from stage 1 on (ours: stage 2 only)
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
ev() { python -m jaxform.evaluate "$@" "${EV_EPISODES[@]}" --skip-existing; }  # an evaluation finished in an earlier sitting is kept
# The table sims: every trained seed of each agent (the report gives their mean +- sd), GIFs of seed 0.
evs() { ev "$@"; for s in $(seq 1 $((SEEDS - 1))); do ev "$@" --agent-seed "$s" --render 0; done; }
for p in goal goal_obstacles spath; do
  evs "$ROOT/ours_stage3" --protocol $p --filter paper
  evs "$ROOT/ours_stage3" --protocol $p --filter certified --render "$([ "$p" = spath ] && echo 1 || echo 0)"
  evs "$ROOT/ours_stage3" --protocol $p --filter off
  evs "$ROOT/ours_fp_stage3" --protocol $p --filter paper
  evs "$ROOT/ours_fp_stage3" --protocol $p --filter certified
  evs "$ROOT/masac_stage2" --protocol $p --filter off
  evs "$ROOT/maddpg_stage2" --protocol $p --filter off
  evs "$ROOT/masac_filter_stage2" --protocol $p --filter paper
  evs "$ROOT/maddpg_filter_stage2" --protocol $p --filter paper
  ev dmpc --config configs/paper_stage1.yaml --set train.out="$ROOT" --protocol $p --filter off
done
# Our other tables with the certified check and with the paper's filter (the report shows both); GIFs of
# the five configurations (and, above, of an S-path) come from the certified evaluation.
for p in configs configs_obstacles more_obstacles generalisation; do
  ev "$ROOT/ours_stage3" --protocol $p --filter certified --render "$([ "$p" = configs ] && echo 1 || echo 0)"
  ev "$ROOT/ours_stage3" --protocol $p --filter paper
done
ev "$ROOT/ours_fp_stage3" --protocol more_obstacles --filter certified
python -m jaxform.report --root "$ROOT" --out "$REPORT"
