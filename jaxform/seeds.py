"""Summaries of trained runs over their seeds, from what training and evaluation wrote: mean ± (population)
sd over seeds, written with the machine and the command to benchmarks/results/NAME.json.

    python -m jaxform.seeds training RUN [RUN ...] [--rows N]          metrics: formation error, goals, collisions
    python -m jaxform.seeds sims RUN [RUN ...] [--filter F] [--agent-seeds 0,1,2]   table sims cells per seed
    python -m jaxform.seeds cases RUN [RUN ...] --protocol P[,P...] [--filter F] [--agent-seeds 0,1,2]   per case
    python -m jaxform.seeds rate RUN [RUN ...]                        iterations/s after the first segment
    (each with [--name NAME] [--set SECTION.KEY=VALUE ...] [--eval-seed S]; sims and cases read the
    evaluations run with those overrides and trials, `python -m jaxform.evaluate RUN --agent-seed S --set ... --seed S`)
"""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import yaml

from .checkpoint import load_sections
from .config import ArgumentParser, eval_tags
from .env import EnvParams
from .protocols import PROTOCOLS
from . import provenance, results
from .records import read_eval, rows_by_case, training_summary
from .report import sims_cells

KEYS = ("success", "collision", "timeout")
# The repository's results folder, found from the package (an editable install), as train finds configs/.
RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "results")


def write_results(name: str, records: list, extra: dict | None = None) -> str:
    """RESULTS/NAME.json (NAME may be a path) with the command, date and machine."""
    path = os.path.join(RESULTS, f"{name}.json")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump({**provenance.header(), "records": records, **(extra or {})}, f, indent=2)
    print(f"wrote {path}")
    return path


def parse_seeds(text: str):
    """The trained seeds of `--agent-seeds S,S,...`: distinct integers >= 0 (None for `all`: every seed each
    run trained), or SystemExit saying why."""
    if text == "all":
        return None
    try:
        seeds = [int(x) for x in text.split(",")]
    except ValueError:
        raise SystemExit(f"--agent-seeds: expected comma-separated integers or all, got {text!r}")
    if min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise SystemExit(f"--agent-seeds: expected distinct seeds >= 0, got {text!r}")
    return seeds


def training(run: str, rows: int = 0) -> dict:
    """Per seed of a run, from its metrics: formation error and goals per episode over the last 10% of the
    logged rows, collisions (all, first and second half of the rows, first row), and the episodes until the
    smoothed formation error first falls below 1.0 m and 0.5 m (None if never); mean and sd over seeds.
    rows: only the first `rows` logged rows (0: all), to compare runs of different lengths."""
    from .plot import read_seeds, smooth  # matplotlib, only here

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


SIMS = ("goal", "goal_obstacles", "spath")
# The columns averaged over seeds, per protocol.
SPREAD = {"goal": ("success", "collision", "timeout", "stuck", "final_formation_error_m"),
          "goal_obstacles": ("success", "collision", "timeout", "stuck", "final_formation_error_m"),
          "spath": ("goals_reached", "time_s", "collisions_per_test", "formation_error_m")}


def sims(run: str, filt: str, agent_seed: int = 0, overrides=()) -> dict:
    """One trained seed's cells of the paper's table sims, its budget and its shaping weights."""
    res = {p: read_eval(run, p, filt, agent_seed, overrides) for p in SIMS}
    cfg = os.path.join(run, "config.yaml")
    trained = os.path.exists(cfg)  # a controller's directory (ROOT/dmpc) has evaluations only
    env = {}
    if trained:
        with open(cfg) as f:
            env = yaml.safe_load(f).get("env", {})
    shaping = ("w_progress", "w_formation_progress", "w_formation")  # a key the config omits has its default
    return {"run": run, "agent_seed": agent_seed, "filter": filt, "overrides": list(overrides),
            "training": training_summary(run) if trained else None,
            "shaping": {k: env.get(k, getattr(EnvParams(), k)) for k in shaping} if trained else None,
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


def run_seeds(run: str, seeds):
    """`seeds`, or for None every seed the run trained (train.seeds; a controller has seed 0 only)."""
    if seeds is not None:
        return seeds
    return list(range(load_sections(run)["train"].seeds)) if os.path.exists(os.path.join(run, "config.yaml")) else [0]


def cases(run: str, protocol: str, filt: str, seeds, overrides=()) -> dict:
    """{case: {key: per-seed values, key_mean_sd: (mean, sd)}} for one run, in the protocol's case order;
    seeds None: every seed the run trained."""
    seeds = run_seeds(run, seeds)
    evals = [read_eval(run, protocol, filt, s, overrides) for s in seeds]
    missing = [s for s, e in zip(seeds, evals) if e is None]
    if missing:
        raise SystemExit(f"{run}: no {protocol} evaluation (filter {filt}, overrides {list(overrides)}) for seed(s) "
                         f"{missing}; run `python -m jaxform.evaluate {run} --protocol {protocol} --filter {filt} "
                         f"--agent-seed S` first")
    try:
        per_case = rows_by_case(evals)
    except ValueError as e:
        raise SystemExit(f"{run}, {protocol}: {e}") from None
    cases = {}
    for case, rows in per_case:
        per_seed = {k: [float(r[k]) for r in rows] for k in KEYS + ("formation_error_m", "final_formation_error_m")
                    if k in rows[0]}
        cases[case] = {**per_seed, **{f"{k}_mean_sd": (float(np.mean(v)), float(np.std(v))) for k, v in per_seed.items()}}
        if all("formation_error_by_start_m" in r for r in rows):  # S-paths: each start configuration's mean
            by = {k: [r["formation_error_by_start_m"][k] for r in rows] for k in rows[0]["formation_error_by_start_m"]}
            cases[case]["formation_error_by_start_m_mean_sd"] = {k: (float(np.mean(v)), float(np.std(v)))
                                                                 for k, v in by.items()}
    return {"run": run, "protocol": protocol, "filter": filt, "agent_seeds": seeds, "overrides": list(overrides),
            "cases": cases}


def rate(run: str) -> dict:
    """{iterations_per_s, env_steps_per_s, ...} from the end of the first segment to the last row of seed 0's metrics."""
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
    ap = ArgumentParser(prog="python -m jaxform.seeds", description=__doc__)
    ap.add_argument("what", choices=("training", "sims", "cases", "rate"))
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--name", default=None, help="benchmarks/results/NAME.json (default: seeds_WHAT)")
    ap.add_argument("--rows", type=int, default=0, help="training: only the first N logged rows of each run (0: all)")
    ap.add_argument("--protocol", default=None, help="cases: the protocol, or several as P,P,... (a record each)")
    ap.add_argument("--filter", default=None, choices=("paper", "certified", "off"),
                    help="sims, cases: the evaluations' filter (default: paper for sims, certified for cases)")
    ap.add_argument("--agent-seeds", default="0", metavar="S,S,...",
                    help="sims, cases: the trained seeds to read, or all: every seed each run trained")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="sims, cases: read the evaluations run with these --set overrides")
    ap.add_argument("--eval-seed", type=int, default=0, metavar="S",
                    help="sims, cases: read the evaluations whose trials `jaxform.evaluate --seed S` drew (default 0)")
    args = ap.parse_args(argv)
    # sims also reads a controller's evaluations (ROOT/dmpc: evaluated, not trained)
    missing = [r for r in args.runs if not os.path.exists(os.path.join(r, "config.yaml"))
               and not (args.what == "sims" and os.path.isdir(os.path.join(r, "eval")))]
    if missing:
        raise SystemExit(f"not a training run (no config.yaml): {', '.join(missing)}")
    name = args.name or f"seeds_{args.what}"
    if args.what == "training":
        records = [training(r, args.rows) for r in args.runs]
        for r in records:
            print(f"{r['run']} ({len(r['seeds'])} seeds, {r['env_steps']:,.0f} env steps per seed)")
            for k, (mu, sd) in r["mean_sd"].items():
                print(f"  {k:26s} {mu:8.2f} +- {sd:.2f}   per seed {[round(s[k], 2) for s in r['seeds']]}")
        return write_results(name, records)
    if args.what == "rate":
        records = [rate(r) for r in args.runs]
        for r in records:
            print(f"{r['run']}: {r['iterations_per_s']:.2f} it/s ({r['seeds']} seeds x {r['envs']} envs: "
                  f"{r['env_steps_per_s']:,.0f} env-steps/s) over iterations {r['iterations'][0]}-{r['iterations'][1]}")
        return write_results(name, records)
    seeds = parse_seeds(args.agent_seeds)
    tags = eval_tags((), args.set) + results.trials_tag(args.eval_seed)  # as jaxform.evaluate names its files
    if args.what == "cases":
        protocols = [x for x in (args.protocol or "").split(",") if x]
        if not protocols:
            raise SystemExit("--protocol: required for cases")
        bad = [x for x in protocols if x not in PROTOCOLS]
        if bad:
            raise SystemExit(f"--protocol: {bad[0]!r} is not one of {', '.join(PROTOCOLS)}")
        records = [cases(r, p, args.filter or "certified", seeds, tags) for r in args.runs for p in protocols]
        for rec in records:
            for case, c in rec["cases"].items():
                form = c.get("final_formation_error_m_mean_sd")
                print(f"{rec['run']} | {rec['protocol']} | {case} | " + " | ".join(
                    f"{k} {100 * c[f'{k}_mean_sd'][0]:.1f} ± {100 * c[f'{k}_mean_sd'][1]:.1f}%" for k in KEYS)
                      + (f" | final formation {form[0]:.2f} ± {form[1]:.2f} m" if form else ""))
        return write_results(name, records)
    records, spreads = [], []
    for run in args.runs:
        recs = [sims(run, args.filter or "paper", s, tags) for s in run_seeds(run, seeds)]
        for rec in recs:
            print(f"{rec['run']}, seed {rec['agent_seed']}: " + " | ".join(rec["cells"]))
        if len(recs) > 1:
            spreads.append(spread(recs))
        records += recs
    return write_results(name, records, {"spread": spreads} if spreads else None)


if __name__ == "__main__":
    main()
