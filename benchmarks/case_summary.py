"""Each case of one evaluation protocol over a run's trained seeds: success / collision / timeout per seed
and their mean ± (population) sd, from the evaluation JSONs.

    python benchmarks/case_summary.py RUN [RUN ...] --protocol more_obstacles [--filter certified]
        [--agent-seeds 0,1,2] [--overlay configs/dodge_scan.yaml] [--set filter.prediction=oracle ...] [--name NAME]

For protocols with several cases (configs, more_obstacles, generalisation), where
benchmarks/eval_summary.py covers the table sims only. Reads `RUN/eval/<protocol>_<filter>[_seedS][_<override>...].json`
(`python -m jaxform.evaluate RUN --protocol P --filter F --agent-seed S --set ...`); every listed seed must
have been evaluated. Prints a markdown table and writes the records to benchmarks/results/NAME.json.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import parse_seeds, write_results  # noqa: E402

KEYS = ("success", "collision", "timeout")


def summarise(run: str, protocol: str, filt: str, seeds: list, overrides=()) -> dict:
    """{case: {key: per-seed values, key_mean_sd: (mean, sd)}} for one run, in the protocol's case order."""
    from jaxform.report import read_eval

    evals = [read_eval(run, protocol, filt, s, overrides) for s in seeds]
    missing = [s for s, e in zip(seeds, evals) if e is None]
    if missing:
        raise SystemExit(f"{run}: no {protocol} evaluation (filter {filt}, overrides {list(overrides)}) for seed(s) "
                         f"{missing}; run `python -m jaxform.evaluate {run} --protocol {protocol} --filter {filt} "
                         f"--agent-seed S` first")
    cases = {}
    for i, row in enumerate(evals[0]["rows"]):
        rows = [e["rows"][i] for e in evals]
        if any(r["case"] != row["case"] for r in rows):
            raise SystemExit(f"{run}: the seeds' {protocol} evaluations have different cases")
        per_seed = {k: [float(r[k]) for r in rows] for k in KEYS}
        cases[row["case"]] = {**per_seed, **{f"{k}_mean_sd": (float(np.mean(v)), float(np.std(v))) for k, v in per_seed.items()}}
    return {"run": run, "protocol": protocol, "filter": filt, "agent_seeds": seeds, "overrides": list(overrides),
            "cases": cases}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--protocol", required=True)
    ap.add_argument("--filter", default="certified", choices=("paper", "certified", "off"))
    ap.add_argument("--agent-seeds", default="0", metavar="S,S,...")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="read the evaluations run with these --set overrides")
    ap.add_argument("--overlay", action="append", default=[], metavar="FILE",
                    help="read the evaluations run with these --overlay files (before the --set overrides)")
    ap.add_argument("--name", default="case_summary")
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.agent_seeds)
    from jaxform.config import eval_tags

    tags = eval_tags(args.overlay, args.set)  # as jaxform.evaluate names its files
    records = [summarise(r, args.protocol, args.filter, seeds, tags) for r in args.runs]
    print("| run | case | " + " | ".join(f"{k}, seeds {args.agent_seeds}" for k in KEYS) + " |\n|---|---|" + "---|" * len(KEYS))
    for rec in records:
        for case, c in rec["cases"].items():
            cells = [f"{100 * c[f'{k}_mean_sd'][0]:.1f} ± {100 * c[f'{k}_mean_sd'][1]:.1f}% "
                     f"({', '.join(f'{100 * v:.1f}' for v in c[k])})" for k in KEYS]
            print(f"| {rec['run']} | {case} | " + " | ".join(cells) + " |")
    return write_results(args.name, records)


if __name__ == "__main__":
    main()
