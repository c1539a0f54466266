"""Table-sims cells of several trained runs side by side, from their evaluation JSONs.

    python benchmarks/eval_summary.py RUN [RUN ...] [--filter paper] [--name formation_finetune]

For each run: its training budget and wall-clock (from its metrics), the shaping weights of its config,
and the cells of the paper's table sims (goal and goal_obstacles: success / collision / timeout; spath:
goals reached / completion time / collisions per test / formation error) from
`RUN/eval/{goal,goal_obstacles,spath}_FILTER.json`, plus the stuck share and the single-goal formation
error, which the table does not show. Prints a markdown table and writes the records to
benchmarks/results/NAME.json. Evaluate first (`python -m jaxform.evaluate RUN --protocol P --filter F`);
a missing evaluation reads "not run".
"""

from __future__ import annotations

import argparse
import os
import sys

import yaml

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import write_results  # noqa: E402

PROTOCOLS = ("goal", "goal_obstacles", "spath")
HEADER = ("run", "w_formation_progress", "training", "goal: success / coll / timeout", "obstacles: success / coll / timeout",
          "S-path: goals / time (s) / coll per test / formation error (m)", "stuck (goal, obstacles)",
          "formation error, single goal (m)")


def summarise(run: str, filt: str) -> dict:
    from jaxform.env import EnvParams
    from jaxform.report import read_eval, sims_cells, training_summary

    res = {p: read_eval(run, p, filt) for p in PROTOCOLS}
    with open(os.path.join(run, "config.yaml")) as f:
        env = yaml.safe_load(f).get("env", {})
    shaping = ("w_progress", "w_formation_progress", "w_formation")  # a key the config omits has its default
    return {"run": run, "filter": filt, "training": training_summary(run),
            "shaping": {k: env.get(k, getattr(EnvParams(), k)) for k in shaping},
            "cells": sims_cells(*res.values()),
            "rows": {p: (r["rows"][0] if r else None) for p, r in res.items()}}


def markdown_row(rec: dict) -> str:
    t, rows = rec["training"], rec["rows"]
    single = [rows[p] for p in ("goal", "goal_obstacles")]
    cells = rec["cells"]
    return "| " + " | ".join([
        rec["run"], f"{rec['shaping']['w_formation_progress']:g}",
        f"{t['iteration'] / 1000:g}k it, {t['wall_s']:.0f} s" if t else "not run",
        " / ".join(cells[0:3]), " / ".join(cells[3:6]), " / ".join(cells[6:10]),
        ", ".join(f"{100 * r['stuck']:.1f}%" if r else "not run" for r in single),
        ", ".join(f"{r['formation_error_m']:.2f}" if r else "not run" for r in single)]) + " |"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--filter", default="paper", choices=("paper", "certified", "off"))
    ap.add_argument("--name", default="eval_summary")
    args = ap.parse_args(argv)
    missing = [r for r in args.runs if not os.path.exists(os.path.join(r, "config.yaml"))]
    if missing:
        raise SystemExit(f"not a training run (no config.yaml): {', '.join(missing)}")
    records = [summarise(r, args.filter) for r in args.runs]
    print("| " + " | ".join(HEADER) + " |\n|" + "---|" * len(HEADER))
    for rec in records:
        print(markdown_row(rec))
    return write_results(args.name, records)


if __name__ == "__main__":
    main()
