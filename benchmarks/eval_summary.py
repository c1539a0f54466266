"""Table-sims cells of several trained runs side by side, from their evaluation JSONs.

    python benchmarks/eval_summary.py RUN [RUN ...] [--filter paper] [--name formation_finetune] [--agent-seeds 0,1,2]
        [--set SECTION.KEY=VALUE ...]

For each run: its training budget and wall-clock (from its metrics), the shaping weights of its config,
and the cells of the paper's table sims (goal and goal_obstacles: success / collision / timeout; spath:
goals reached / completion time / collisions per test / formation error) from
`RUN/eval/{goal,goal_obstacles,spath}_FILTER.json`, plus the stuck share and the single-goal formation
error, which the table does not show. Prints a markdown table and writes the records to
benchmarks/results/NAME.json. Evaluate first (`python -m jaxform.evaluate RUN --protocol P --filter F`);
a missing evaluation reads "not run".

For runs trained with train.seeds > 1, `--agent-seeds 0,1,2` reads each trained seed's evaluation
(`python -m jaxform.evaluate RUN --agent-seed S`, files `..._FILTER_seedS.json`), gives a row per seed and
one more per run with the mean ± (population) standard deviation over those seeds.

`--set SECTION.KEY=VALUE` reads the evaluations run with those overrides instead (`jaxform.evaluate ...
--set filter.solver=exact` writes `..._FILTER[_seedS]_filter.solver=exact.json`), in the order given there.
`--overlay FILE` likewise reads those run with `jaxform.evaluate ... --overlay FILE` (`..._FILTER_dodge_scan.json`).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import yaml

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import parse_seeds, write_results  # noqa: E402

PROTOCOLS = ("goal", "goal_obstacles", "spath")
HEADER = ("run", "w_formation_progress", "training", "goal: success / coll / timeout", "obstacles: success / coll / timeout",
          "S-path: goals / time (s) / coll per test / formation error (m)", "stuck (goal, obstacles)",
          "formation error, single goal (m)")


# The columns averaged over seeds, per protocol.
SPREAD = {"goal": ("success", "collision", "timeout", "stuck"), "goal_obstacles": ("success", "collision", "timeout", "stuck"),
          "spath": ("goals_reached", "time_s", "collisions_per_test", "formation_error_m")}


def summarise(run: str, filt: str, agent_seed: int = 0, overrides=()) -> dict:
    from jaxform.env import EnvParams
    from jaxform.report import read_eval, sims_cells, training_summary

    res = {p: read_eval(run, p, filt, agent_seed, overrides) for p in PROTOCOLS}
    with open(os.path.join(run, "config.yaml")) as f:
        env = yaml.safe_load(f).get("env", {})
    shaping = ("w_progress", "w_formation_progress", "w_formation")  # a key the config omits has its default
    return {"run": run, "agent_seed": agent_seed, "filter": filt, "overrides": list(overrides),
            "training": training_summary(run),
            "shaping": {k: env.get(k, getattr(EnvParams(), k)) for k in shaping},
            "cells": sims_cells(*res.values()),
            "rows": {p: (r["rows"][0] if r else None) for p, r in res.items()}}


def spread(records: list) -> dict:
    """Mean and population sd over one run's seed records; a protocol that some seed lacks is None."""
    out = {}
    for p, keys in SPREAD.items():
        rows = [r["rows"][p] for r in records]
        out[p] = None if any(x is None for x in rows) else {
            k: (float(np.mean([x[k] for x in rows])), float(np.std([x[k] for x in rows]))) for k in keys}
    return {"run": records[0]["run"], "filter": records[0]["filter"], "agent_seeds": [r["agent_seed"] for r in records],
            "mean_sd": out}


def spread_row(sp: dict, records: list) -> str:
    """The mean ± sd row of `spread(records)`, its table-sims cells formatted as the report's."""
    from jaxform.report import seed_cells

    m = sp["mean_sd"]
    cells = seed_cells(*([{"rows": [r["rows"][p]]} for r in records] if m[p] else [] for p in PROTOCOLS))
    groups = [" / ".join(c) if m[p] else "not run" for p, c in zip(PROTOCOLS, (cells[0:3], cells[3:6], cells[6:10]))]
    stuck = ", ".join(f"{100 * m[p]['stuck'][0]:.1f} ± {100 * m[p]['stuck'][1]:.1f}%" if m[p] else "not run"
                      for p in ("goal", "goal_obstacles"))
    seeds = ",".join(str(s) for s in sp["agent_seeds"])
    return f"| {sp['run']}, seeds {seeds}: mean ± sd | | | {' | '.join(groups)} | {stuck} | |"


def markdown_row(rec: dict, label: str = "") -> str:
    t, rows = rec["training"], rec["rows"]
    single = [rows[p] for p in ("goal", "goal_obstacles")]
    cells = rec["cells"]
    return "| " + " | ".join([
        label or rec["run"], f"{rec['shaping']['w_formation_progress']:g}",
        f"{t['iteration'] / 1000:g}k it, {t['wall_s']:.0f} s" if t else "not run",
        " / ".join(cells[0:3]), " / ".join(cells[3:6]), " / ".join(cells[6:10]),
        ", ".join(f"{100 * r['stuck']:.1f}%" if r else "not run" for r in single),
        ", ".join(f"{r['formation_error_m']:.2f}" if r else "not run" for r in single)]) + " |"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--filter", default="paper", choices=("paper", "certified", "off"))
    ap.add_argument("--name", default="eval_summary")
    ap.add_argument("--agent-seeds", default="0", metavar="S,S,...",
                    help="the trained seeds whose evaluations to read (default 0); more than one adds a mean ± sd row")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="read the evaluations run with these --set overrides")
    ap.add_argument("--overlay", action="append", default=[], metavar="FILE",
                    help="read the evaluations run with these --overlay files (before the --set overrides)")
    args = ap.parse_args(argv)
    missing = [r for r in args.runs if not os.path.exists(os.path.join(r, "config.yaml"))]
    if missing:
        raise SystemExit(f"not a training run (no config.yaml): {', '.join(missing)}")
    seeds = parse_seeds(args.agent_seeds)
    from jaxform.config import eval_tags

    tags = eval_tags(args.overlay, args.set)  # as jaxform.evaluate names its files
    print("| " + " | ".join(HEADER) + " |\n|" + "---|" * len(HEADER))
    records, spreads = [], []
    for run in args.runs:
        recs = [summarise(run, args.filter, s, tags) for s in seeds]
        for rec in recs:
            print(markdown_row(rec, rec["run"] if len(seeds) == 1 else f"{rec['run']}, seed {rec['agent_seed']}"))
        if len(seeds) > 1:
            spreads.append(spread(recs))
            print(spread_row(spreads[-1], recs))
        records += recs
    return write_results(args.name, records, {"spread": spreads} if spreads else None)


if __name__ == "__main__":
    main()
