"""Time to the paper's result: evaluate every saved policy of a training run on 1,000 single-goal trials.

    python -m jaxform.train --config configs/paper_stage1.yaml --set train.name=stage1
    python benchmarks/time_to_result.py runs/stage1 [--episodes 1000] [--every 1]

For each `RUN/policies/<iteration>` (one per segment): success, collision and timeout rates on the goal
protocol (empty arena, random starts, the run's filter), beside the environment steps, updates and the
training wall-clock at that iteration (from metrics_seed0.csv). The first iteration with success >= 95% and
no collision is the time to the paper's result. Writes benchmarks/results/time_to_result.json.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from common import write_results  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--every", type=int, default=1, help="evaluate every k-th saved policy")
    ap.add_argument("--target", type=float, default=0.95)
    ap.add_argument("--filter", choices=["paper", "certified", "off"], default=None, help="default: the run's")
    ap.add_argument("--iterations", type=int, nargs="*", default=None, help="only these saved policies")
    ap.add_argument("--name", default=None, help="results file benchmarks/results/NAME.json "
                    "(default time_to_result[_FILTER]); a different run under the same name replaces it")
    args = ap.parse_args(argv)

    from jaxform import checkpoint
    from jaxform.evaluate import evaluate_run

    sections = checkpoint.load_sections(args.run)
    tc = sections["train"]
    with open(os.path.join(args.run, "metrics_seed0.csv")) as f:
        wall = {int(float(r["iteration"])): float(r["wall_s"]) for r in csv.DictReader(f)}
    its = checkpoint.saved_policies(args.run)[:: args.every]
    if args.iterations:
        its = [i for i in its if i in set(args.iterations)]
    # Merge with an earlier call on the same run and filter (evaluate more policies later).
    name = args.name or "time_to_result" + ("" if args.filter is None else f"_{args.filter}")
    old_path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", f"{name}.json")
    records = []
    if os.path.exists(old_path):
        with open(old_path) as f:
            old = json.load(f)
        if old.get("run") == os.path.abspath(args.run) and old.get("episodes") == args.episodes:
            records = [r for r in old["records"] if r["iteration"] not in set(its)]
    for it in its:
        res = evaluate_run(args.run, "goal", args.episodes, filter_mode=args.filter, checkpoint=it)
        row = res["rows"][0]
        rec = {"iteration": it, "env_steps": it * tc.envs * tc.seeds, "updates": it * tc.updates_per_iteration,
               "train_wall_s": wall.get(it), "success": row["success"], "collision": row["collision"],
               "timeout": row["timeout"], "formation_error_m": row["formation_error_m"], "time_s": row["time_s"],
               "eval_wall_s": res["wall_s"], "filter": res["filter"]}
        records.append(rec)
        print(f"it {it:7d}  env steps {rec['env_steps']:>10,}  train {rec['train_wall_s'] or float('nan'):7.0f} s  "
              f"success {row['success']:.1%}  collision {row['collision']:.1%}  timeout {row['timeout']:.1%}", flush=True)
    records.sort(key=lambda r: r["iteration"])
    reached = next((r for r in records if r["success"] >= args.target and r["collision"] == 0), None)
    if reached:
        print(f"reached >= {args.target:.0%} success with 0 collisions at iteration {reached['iteration']} "
              f"after {reached['train_wall_s']:.0f} s of training")
    else:
        print(f"not reached: best success {max(r['success'] for r in records):.1%}")
    write_results(name, records, {"run": os.path.abspath(args.run), "episodes": args.episodes,
                                               "target": args.target, "reached": reached,
                                               "config": {k: str(v) for k, v in sections.items()}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
