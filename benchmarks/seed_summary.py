"""Per-seed summary of training runs' metrics (the 3-seed table of docs/reproduction_notes.md).

    python benchmarks/seed_summary.py runs/seeds3/ours_stage1 runs/seeds3/ours_nofilter_stage1 ... [--name seeds3] [--rows N]

For each run and seed: the formation error and goals per episode averaged over the last 10% of the
logged rows, the collisions summed over training, over its first and second halves of logged rows
(the middle row of an odd count goes to the second) and in the first row, and the episodes until the
smoothed formation error first falls below 1.0 m and 0.5 m (None if never). Mean and (population)
standard deviation over the seeds are printed and written to benchmarks/results/NAME.json. `--rows N`
reads only each run's first N logged rows, to compare runs of different lengths over the same steps.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import write_results  # noqa: E402


def summarise(run: str, rows: int = 0) -> dict:
    from jaxform.plot import read_seeds, smooth

    try:
        m = read_seeds(run)
    except FileNotFoundError as e:
        raise SystemExit(f"not a training run: {e}")
    if rows:
        m = {k: v[:, :rows] for k, v in m.items()}
    episodes = np.cumsum(m["episodes"], 1)
    half = m["iteration"].shape[1] // 2
    seeds = []
    for s in range(m["iteration"].shape[0]):
        fe = smooth(m["formation_error"][s], 5)
        tail = slice(-max(1, fe.size // 10), None)

        def first_below(th):
            i = np.flatnonzero(fe < th)
            return int(episodes[s, i[0]]) if i.size else None

        seeds.append({"formation_error_last10": float(np.nanmean(m["formation_error"][s][tail])),
                      "goals_per_episode_last10": float(np.nanmean(m["goals_per_episode"][s][tail])),
                      "collisions": float(m["collisions"][s].sum()),
                      "collisions_first_half": float(m["collisions"][s][:half].sum()),
                      "collisions_second_half": float(m["collisions"][s][half:].sum()),
                      "collisions_first_row": float(m["collisions"][s][0]),
                      "episodes_to_1m": first_below(1.0), "episodes_to_0.5m": first_below(0.5),
                      "episodes": int(episodes[s, -1])})
    stats = {k: (float(np.mean([x[k] for x in seeds])), float(np.std([x[k] for x in seeds])))
             for k in ("formation_error_last10", "goals_per_episode_last10", "collisions", "collisions_first_half",
                       "collisions_second_half", "collisions_first_row")}
    return {"run": run, "rows": int(m["iteration"].shape[1]), "env_steps": float(m["env_steps"][0, -1]),
            "seeds": seeds, "mean_sd": stats}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--name", default="seeds3")
    ap.add_argument("--rows", type=int, default=0, help="only the first N logged rows of each run (0: all)")
    args = ap.parse_args(argv)
    records = [summarise(r, args.rows) for r in args.runs]
    for r in records:
        print(f"{r['run']} ({len(r['seeds'])} seeds, {r['env_steps']:,.0f} env steps per seed)")
        for k, (mu, sd) in r["mean_sd"].items():
            print(f"  {k:26s} {mu:8.2f} +- {sd:.2f}   per seed {[round(s[k], 2) for s in r['seeds']]}")
        print(f"  episodes to 1.0 m {[s['episodes_to_1m'] for s in r['seeds']]}, to 0.5 m "
              f"{[s['episodes_to_0.5m'] for s in r['seeds']]}")
    return write_results(args.name, records)


if __name__ == "__main__":
    main()
