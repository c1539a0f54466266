"""A training run's rate from its own metrics: iterations/s and env-steps/s after its first segment
(which holds the compile), per run and for all its seeds together.

    python benchmarks/train_rate.py RUN [RUN ...] [--name train_rate]

Reads RUN/config.yaml and RUN/metrics_seed0.csv (wall_s counts training time across resumes). A run
resumed in another sitting, or sharing the machine, mixes rates: the figure is what its rows show.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import write_results  # noqa: E402


def rate(run: str) -> dict:
    """{iterations_per_s, env_steps_per_s, ...} from the end of the first segment to the last row of seed 0's metrics."""
    from jaxform.train import load_sections

    tc = load_sections(run)["train"]
    with open(os.path.join(run, "metrics_seed0.csv")) as f:
        rows = [(int(r["iteration"]), float(r["wall_s"])) for r in csv.DictReader(f)]
    if len(rows) < 2:
        raise SystemExit(f"{run}: needs two logged rows of metrics_seed0.csv, has {len(rows)}")
    # Every row of a segment carries the segment's end time, so the clock starts where the first
    # segment (which holds the compile) ended: at its last row, not its first.
    t0 = rows[0][1]
    i0 = max(i for i, t in rows if t == t0)
    i1, t1 = rows[-1]
    if i1 == i0:
        raise SystemExit(f"{run}: needs rows of two segments in metrics_seed0.csv, has one")
    its = (i1 - i0) / max(t1 - t0, 1e-9)
    return {"run": run, "seeds": tc.seeds, "envs": tc.envs, "iterations": [i0, i1], "wall_s": [t0, t1],
            "iterations_per_s": its, "env_steps_per_s": its * tc.envs * tc.seeds,
            "first_row_s": t0, "planned_iterations": tc.iterations}


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--name", default="train_rate")
    args = ap.parse_args(argv)
    records = [rate(r) for r in args.runs]
    for r in records:
        left = max(r["planned_iterations"] - r["iterations"][1], 0) / r["iterations_per_s"]
        print(f"{r['run']}: {r['iterations_per_s']:.2f} it/s ({r['seeds']} seeds x {r['envs']} envs: "
              f"{r['env_steps_per_s']:,.0f} env-steps/s) over iterations {r['iterations'][0]}-{r['iterations'][1]}; "
              f"first segment done at {r['first_row_s']:.0f} s; {left / 3600:.1f} h to its {r['planned_iterations']} at this rate")
    return write_results(args.name, records)


if __name__ == "__main__":
    main()
