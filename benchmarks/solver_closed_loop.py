"""The filter's solvers in closed loop: one agent on the same trials of every protocol under each solver.

    python benchmarks/solver_closed_loop.py [--run pretrained/recipe] [--variants fast:10 gated:6:newton=3]
        [--protocols goal goal_obstacles spath more_obstacles configs configs_obstacles generalisation]
        [--agent-seeds 0 1 2] [--episodes more_obstacles=100 configs=50 configs_obstacles=50] [--filter certified]

filter.json scores each solver against IPOPT one problem at a time; this asks whether the difference
reaches the outcomes. Every evaluation is `jaxform.evaluate`'s (its files under RUN/eval, resumed with
--skip-existing), a variant SOLVER:K[:KEY=VALUE...] being its `--set filter.*` keys that differ from the
run's own filter (none for the run's own: its plain files, the ones docs/reproduction.md reads). Per
variant and case: success (S-paths: the share of goals), collisions, the share of robot-steps whose
action the filter changed, formation errors, mean ± sd and the worst seed over the agent seeds, and each protocol's wall-clock as a ratio
to the first variant's (from the evaluations' files: the same machine, but resumed runs need not have
run in one sitting; filter.json has the solvers' speed).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import filter_variant, write_results  # noqa: E402

PROTOCOLS = ("goal", "goal_obstacles", "spath", "more_obstacles", "configs", "configs_obstacles", "generalisation")
KEYS = ("success", "collision", "interventions", "formation_error_m", "final_formation_error_m")


def overrides(spec: str, run_fp) -> list:
    """`--set` strings for variant `spec` over the run's filter: solver, iterations, then the extra keys in
    the order given (evaluate names its files by them), each only where it differs from the run's."""
    fp = filter_variant(spec, run_fp)
    keys = ["solver", "iterations"] + [e.partition("=")[0] for e in spec.split(":")[2:]]
    return [f"filter.{k}={getattr(fp, k)}" for k in keys if getattr(fp, k) != getattr(run_fp, k)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", default="pretrained/recipe")
    ap.add_argument("--variants", nargs="+", default=["fast:10", "gated:6:newton=3"])
    ap.add_argument("--protocols", nargs="+", default=list(PROTOCOLS), choices=PROTOCOLS)
    ap.add_argument("--agent-seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--episodes", nargs="*", default=["more_obstacles=100", "configs=50", "configs_obstacles=50"],
                    help="PROTOCOL=N trials per case (the others: the paper's count)")
    ap.add_argument("--filter", default="certified", choices=("paper", "certified"))
    ap.add_argument("--name", default="solver_closed_loop", help="benchmarks/results/NAME.json")
    args = ap.parse_args(argv)
    episodes = {}
    for e in args.episodes:
        k, _, n = e.partition("=")
        if k not in PROTOCOLS or not n.isdigit() or int(n) < 1:
            raise SystemExit(f"--episodes: {e!r} is not PROTOCOL=N with N >= 1")
        episodes[k] = int(n)
    import numpy as np

    from jaxform import checkpoint
    from jaxform.evaluate import evaluate_run

    run_fp = checkpoint.load_sections(args.run)["filter"]
    sets = {v: overrides(v, run_fp) for v in args.variants}  # every variant checked before the first evaluation
    records, wall = [], {}
    for v in args.variants:
        for proto in args.protocols:
            for seed in args.agent_seeds:
                res = evaluate_run(args.run, proto, episodes.get(proto), filter_mode=args.filter, overrides=sets[v],
                                   agent_seed=seed, skip_existing=True)
                wall[v, proto] = wall.get((v, proto), 0.0) + res["wall_s"]
                for row in res["rows"]:
                    rec = {"variant": v, "protocol": proto, "case": row["case"], "agent_seed": seed,
                           "episodes": row["episodes"], "file": os.path.basename(res["paths"][0]),
                           **{k: row[k] for k in KEYS}}
                    rec["success"] = row.get("goals_reached", row["success"])
                    records.append(rec)
    summary = []
    for v in args.variants:
        for proto in args.protocols:
            for case in dict.fromkeys(r["case"] for r in records if r["protocol"] == proto):
                rs = [r for r in records if (r["variant"], r["protocol"], r["case"]) == (v, proto, case)]
                s = {"variant": v, "protocol": proto, "case": case, "seeds": len(rs),
                     "wall_s": round(wall[v, proto], 1), "wall_ratio": round(wall[v, proto] / wall[args.variants[0], proto], 2)}
                for k in KEYS:
                    x = np.array([r[k] for r in rs], float)
                    s[f"{k}_mean"], s[f"{k}_sd"] = round(float(x.mean()), 4), round(float(x.std()), 4)
                s["success_worst_seed"] = round(min(r["success"] for r in rs), 4)
                summary.append(s)
                print(f"{v:18s} {proto:17s} {case:22s} success {s['success_mean']:.4f} ± {s['success_sd']:.4f} "
                      f"(worst {s['success_worst_seed']:.4f}) collisions {s['collision_mean']:.4f} "
                      f"changed {s['interventions_mean']:.3f} final formation {s['final_formation_error_m_mean']:.3f} m "
                      f"wall x{s['wall_ratio']}", flush=True)
    write_results(args.name, records, {"summary": summary, "agent": args.run, "filter": args.filter,
                                            "variants": {v: sets[v] for v in args.variants}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
