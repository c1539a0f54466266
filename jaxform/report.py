"""`python -m jaxform.report --root runs/repro --out docs/reproduction.md`: our numbers beside the paper's.

Reads what `benchmarks/reproduce.sh` leaves under ROOT:
  ROOT/<agent>_stage1/, _stage2/, _stage3/       training runs (metrics_seed*.csv, config.yaml, eval/)
  ROOT/dmpc/eval/                              the DMPC controller's evaluations
  ROOT/<dir>/eval/<protocol>_<filter>.json     written by `python -m jaxform.evaluate`
and writes one markdown page: the paper's tables with our numbers beside them, the training-curve
figures, the GIFs, and for every number its command, budget, wall-clock time and machine. Missing
pieces are reported as "not run", never filled in.
"""

from __future__ import annotations

import glob
import math
import os
import shutil
import sys
from typing import Optional

import numpy as np

from . import records
from .config import ArgumentParser
from .provenance import header, machine, machine_line
from .records import agent_dir, load_evals, training_summary

# Table sims rows: (label, agent, filter at evaluation). Agents trained without the filter are
# evaluated without it, as in the paper.
SIMS_ROWS = (("Ours", "ours", "paper"), ("Ours, certified filter", "ours", "certified"),
             ("MASAC", "masac", "off"), ("MADDPG", "maddpg", "off"),
             ("DMPC", "dmpc", "off"), ("Ours without filter", "ours", "off"),
             ("MASAC + filter", "masac_filter", "paper"), ("MADDPG + filter", "maddpg_filter", "paper"),
             ("MADDPG, without agent.preact_reg", "nopreact_maddpg", "off"),
             ("Ours, formation shaping from stage 1", "ours_fp", "paper"),
             ("Ours, formation shaping from stage 1, certified filter", "ours_fp", "certified"))
# Rows shown only when their agent was trained: MADDPG without the reference code's pre-tanh penalty (an
# ablation), our agent with the formation's shaping term from stage 1 (env.w_formation_progress).
OPTIONAL_AGENTS = ("nopreact_maddpg", "ours_fp")

# ../shared/spec.md (paper table sims): no obstacles (success, collisions, timeout) %, with obstacles,
# S-path (goals reached %, time s, collisions, formation error m).
PAPER_SIMS = {
    "Ours": ((99.5, 0, 0.5), (96.2, 0, 3.8), (100, 108.9, 0, 0.39)),
    "MASAC": ((58, 8.9, 33.1), (51.8, 26.3, 21.9), (75.8, 134.6, 2.8, 1.25)),
    "MADDPG": ((9.5, 57.7, 32.8), (6.6, 81.5, 11.9), (12.4, 118.9, 4.16, 4.05)),
    "DMPC": ((13.9, 0, 86.1), (6.9, 0, 93.1), (13.4, 162.7, 0, 0.13)),
    "Ours without filter": ((98.6, 1.4, 0), (96, 2.5, 1.5), (93.7, 112.4, 0.45, 0.42)),
    "MASAC + filter": ((67.7, 0, 32.3), (60.3, 0, 39.7), (79.9, 129.5, 0, 0.98)),
    "MADDPG + filter": ((10.4, 0, 89.6), (7.6, 0, 92.4), (13.1, 164.9, 0, 3.56)),
}
PAPER_MORE_OBST = {"4 static": 90.3, "5 static": 86.7, "6 static": 83.8, "7 static": 82.3, "8 static": 71.4,
                   "3 dynamic": 81.4, "4 dynamic": 71.3}  # success %, zero collisions
PAPER_GENER = {3: 99, 4: 97, 5: 91, 6: 79, 7: 76, 8: 70}  # success %, zero collisions
PAPER_CONFIGS = "100% goals reached, 0 collisions in every configuration (real robots, 2 runs each)"
PAPER_CONFIG_OBST = "obstacle tests 100% success, 0 collisions; S-path 100% goals, 143.2 ± 5.7 s, 0 collisions, 0.34 m"

NOT_RUN = "not run"


def pct(x) -> str:
    return f"{100 * x:.1f}%"


def sims_cells(res_goal, res_obst, res_path):
    """Table-sims cells of one evaluation per protocol (None: not run)."""
    return seed_cells(*([r] if r else [] for r in (res_goal, res_obst, res_path)))


def seed_cells(goals: list, obsts: list, paths: list) -> list:
    """Table-sims cells from each protocol's evaluations, one per trained seed. With one, as evaluated
    (the S-path's ± is the sd over its tests); with several, the mean ± (population) sd over the seeds."""
    def spread(xs, fmt, scale=1.0, unit=""):
        xs = [scale * x for x in xs]
        if len(xs) == 1:
            return f"{xs[0]:{fmt}}{unit}"
        return f"{np.mean(xs):{fmt}} ± {np.std(xs):{fmt}}{unit}"

    cells = []
    for rs in (goals, obsts):
        rows = [r["rows"][0] for r in rs]
        cells += [spread([row[k] for row in rows], ".1f", 100.0, "%") if rows else NOT_RUN
                  for k in ("success", "collision", "timeout")]
    if not paths:
        return cells + [NOT_RUN] * 4
    rows = [r["rows"][0] for r in paths]
    if len(rows) == 1:
        row = rows[0]
        time_s = "-" if math.isnan(row["time_s"]) else f"{row['time_s']:.1f} ± {row['time_std_s']:.1f}"  # no goal
        err = f"{row['formation_error_m']:.2f} ± {row['formation_error_std_m']:.2f}"
    else:
        times = [row["time_s"] for row in rows if not math.isnan(row["time_s"])]
        time_s = spread(times, ".1f") if times else "-"
        err = spread([row["formation_error_m"] for row in rows], ".2f")
    return cells + [spread([row["goals_reached"] for row in rows], ".1f", 100.0, "%"), time_s,
                    spread([row["collisions_per_test"] for row in rows], ".2f"), err]


def budget(root: str, agent: str) -> str:
    """'iterations of each stage, training wall-clock' of an agent, '-' for DMPC (no training)."""
    if agent == "dmpc":
        return "-"
    runs = records.stage_summaries(root, agent)  # None: a stage without its log
    if not any(runs):  # a copy without its metrics (pretrained/, checkpoint.slim) was trained, but not here
        return "no training log" if agent_dir(root, agent) else NOT_RUN
    its = " + ".join("?" if r is None else f"{r['iteration'] / 1000:g}k" if r["iteration"] >= 1000 else str(r["iteration"])
                     for r in runs)
    wall = f"{sum(r['wall_s'] for r in runs if r) / 60:.0f} min"
    return f"{its} it, {wall}" + (" + ?" if None in runs else "")  # ?: a stage without its log


def sims_table(root: str) -> list:
    head = ["agent", "no obst: success", "colls", "timeout", "with obst: success", "colls", "timeout",
            "S-path: goals", "time (s)", "colls / test", "form. err (m)", "final form. (m)", "training"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    several = False
    for label, agent, filt in SIMS_ROWS:
        if agent in OPTIONAL_AGENTS and agent_dir(root, agent) is None:
            continue
        evals = [load_evals(root, agent, p, filt) for p in ("goal", "goal_obstacles", "spath")]
        ours = seed_cells(*evals)
        paper = PAPER_SIMS[label.split(",")[0]]
        ref = [f"{v}%" for v in paper[0]] + [f"{v}%" for v in paper[1]] + [f"{paper[2][0]}%", str(paper[2][1]),
                                                                          str(paper[2][2]), str(paper[2][3])]
        n = max(len(e) for e in evals)
        several |= n > 1
        cells = [f"**{label}**" + (f" ({n} seeds)" if n > 1 else "")] + [f"{o} ({r})" for o, r in zip(ours, ref)]
        lines.append("| " + " | ".join(cells + [final_cell(evals[0], evals[1]), budget(root, agent)]) + " |")
    lines += ["", "`final form.`: the formation error over the last quarter of each single-goal episode, without / "
                  "with obstacles (mean over seeds; the paper does not report it)."]
    if several:
        lines += ["In a row marked (n seeds), each cell is the mean ± sd over the trained seeds' evaluations "
                  "(`jaxform.evaluate --agent-seed S`); elsewhere the S-path's ± is the sd over its 120 tests."]
    return lines


def final_cell(goals: list, obsts: list) -> str:
    """'goal / obstacles' final formation error (m), each the mean over the seeds evaluated."""
    def one(evals):
        xs = [e["rows"][0].get("final_formation_error_m", float("nan")) for e in evals]
        return "-" if not xs or any(math.isnan(x) for x in xs) else f"{np.mean(xs):.2f}"
    return f"{one(goals)} / {one(obsts)}" if goals or obsts else NOT_RUN


def filter_tables(root: str, protocol: str, paper: Optional[dict] = None, key=lambda r: r["case"]) -> list:
    """Our rows of one protocol, with the certified filter and with the paper's, each where evaluated."""
    found = [e for e in (load_evals(root, "ours", protocol, f) for f in ("certified", "paper")) if e]
    lines = []
    for evals in found:
        lines += rows_table(evals, paper, key) + [""]
    return lines[:-1] if found else [f"_{NOT_RUN}_"]


def solver_note(evals: list) -> str:
    """` (solver fast, K = 10, evasion on)` from the files' `filter_settings`, when every file has the same
    ones (files from before jaxform recorded them have none: nothing is claimed for them)."""
    got = [e.get("filter_settings") for e in evals]
    if not got[0] or any(g != got[0] for g in got):
        return ""
    f = got[0]
    newton = f", newton {f['newton']}" if f["solver"] != "fast" else ""
    evade = f", evasion {'on' if f['evade'] else 'off'}" if f["mode"] == "certified" else ""
    return f" (solver {f['solver']}, K = {f['iterations']}{newton}{evade})"


def rows_table(evals: list, paper: Optional[dict] = None, key=lambda r: r["case"]) -> list:
    """One row per case of a protocol's evaluations (one per trained seed): as evaluated with one seed, the
    mean (± sd for success) over the seeds with several. `final form.` is the last quarter's formation
    error; `at rest` the collisions where every robot that collided stood still (docs/evaluation.md)."""
    if not evals:
        return [f"_{NOT_RUN}_"]
    n = len(evals)
    names = f"`{os.path.basename(evals[0]['path'])}`" + (" and its `_seedS` files" if n > 1 else "")
    lines = [f"Filter at execution: `{evals[0]['filter']}`{solver_note(evals)}; "
             + (f"{n} seeds, mean ± sd over seeds; " if n > 1 else "") + f"{names}.", ""]
    head = ["case", "success", "collision", "at rest", "timeout", "time (s)", "formation error (m)",
            "final form. (m)"] + (["paper success"] if paper else [])
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def mean(rows, k):
        xs = [r.get(k, float("nan")) for r in rows]
        xs = [x for x in xs if not math.isnan(x)]
        return float(np.mean(xs)) if xs else float("nan")

    for case, rows in records.rows_by_case(evals):
        success = pct(mean(rows, "success")) if n == 1 else \
            f"{100 * mean(rows, 'success'):.1f} ± {100 * np.std([r['success'] for r in rows]):.1f}%"
        time_s, final = mean(rows, "time_s"), mean(rows, "final_formation_error_m")
        cells = [case, success, pct(mean(rows, "collision")), pct(mean(rows, "collision_passive")),
                 pct(mean(rows, "timeout")), "-" if math.isnan(time_s) else f"{time_s:.1f}",  # no goal reached
                 f"{mean(rows, 'formation_error_m'):.2f}", "-" if math.isnan(final) else f"{final:.2f}"]
        if paper:
            ref = paper.get(key(rows[0]))
            cells.append(f"{ref}%" if ref is not None else "")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def provenance(root: str) -> list:
    """The evaluation files' count (each JSON names its inputs and wall-clock) and every training run's budget."""
    n = len(glob.glob(os.path.join(root, "*", "eval", "*.json")))
    lines = [f"{n} evaluation files under `{root}/*/eval/` (each JSON keeps its protocol, filter, episodes, seed and "
             "wall-clock).", "", "| training run | seeds | env steps | iterations | wall (s) |", "|---|---|---|---|---|"]
    for run in sorted(glob.glob(os.path.join(root, "*_stage*"))):
        t = training_summary(run)
        if t:
            lines.append(f"| {os.path.basename(run)} | {t['seeds']} | {t['env_steps']:,} | {t['iteration']:,} | "
                         f"{t['wall_s']:.0f} |")
    return lines


def curve_table(runs: list, fractions=(1 / 8, 1 / 4, 1 / 2, 3 / 4, 1.0), window: int = 5) -> list:
    """Fig. filter in numbers: each run's formation error and goals per episode at fractions of the
    shortest run's steps, the curve as plotted (moving average over `window` log rows, mean ± sd over
    seeds), and its training collisions per 100 episodes that ended since the row before (all seeds)."""
    from . import plot

    tables = {os.path.basename(os.path.normpath(r)): plot.read_seeds(r) for r in runs}
    steps = min((m["env_steps"][0] for m in tables.values()), key=len)  # the shortest run's log rows
    picks = sorted({max(0, math.ceil(f * len(steps)) - 1) for f in fractions})
    lines = ["| run | env steps (M) | form. err (m) | goals / episode | colls / 100 ep. |", "|---|---|---|---|---|"]
    for name, m in tables.items():
        curves = {col: np.stack([plot.smooth(y, window) for y in m[col]]) for col in ("formation_error",
                                                                                      "goals_per_episode")}
        prev = 0
        for i in picks:
            j = int(np.searchsorted(m["env_steps"][0], steps[i], side="right")) - 1  # its last row by then
            cells = [name, f"{steps[i] / 1e6:.2f}"]
            for ys in (c[:, j] for c in curves.values()):
                cells.append(f"{np.nanmean(ys):.2f} ± {np.nanstd(ys):.2f}" if np.isfinite(ys).any() else "-")
            ep = m["episodes"][:, prev:j + 1].sum()
            cells.append(f"{100 * m['collisions'][:, prev:j + 1].sum() / ep:.1f}" if ep else "-")
            prev = j + 1
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def figures(root: str, fig_dir: str) -> list:
    """Training curves with vs without the filter (paper fig. filter, mpc_rews) and the GIFs."""
    from . import plot

    os.makedirs(fig_dir, exist_ok=True)
    lines, numbers = [], []
    for stage in records.STAGES:
        runs = [os.path.join(root, f"{a}_{stage}") for a in ("ours", "ours_nofilter")]
        runs = [r for r in runs if glob.glob(os.path.join(r, "metrics_seed*.csv"))]
        if not runs:
            trained = os.path.isdir(os.path.join(root, f"ours_{stage}"))  # a copy without metrics (pretrained/)
            lines.append(f"- training curves, {stage}: _{'no training log' if trained else NOT_RUN}_")
            continue
        out = plot.plot(runs, os.path.join(fig_dir, f"repro_curves_{stage}.png"))
        lines.append(f"- training curves, {stage} (" + ", ".join(os.path.basename(r) for r in runs) +
                     f"): ![{stage}](figures/{os.path.basename(out)})")
        table = curve_table(runs, fractions=(1 / 4, 1 / 2, 1.0))  # each stage at fractions of its own steps
        numbers += table if not numbers else table[2:]
    if numbers:
        lines += ["", "The curves in numbers, each stage at a quarter, half and all of its steps:", "", *numbers, ""]
    d = agent_dir(root, "ours")
    gifs = sorted(glob.glob(os.path.join(d, "eval", "*.gif"))) if d else []
    shown = []
    for g in gifs:
        dst = os.path.join(fig_dir, "repro_" + os.path.basename(g))
        shutil.copyfile(g, dst)
        shown.append(f"![{os.path.splitext(os.path.basename(g))[0]}](figures/{os.path.basename(dst)})")
    if shown:
        lines.append("- GIFs (the last frame names the outcome): " + " ".join(shown))
    else:
        lines.append(f"- GIFs of the five configurations and an S-path: _{NOT_RUN}_")
    return lines


# The hand-written part of the page starts at this heading; regenerating the page keeps it as it is.
HAND_WRITTEN = "## Where we differ from the paper, and why"


def report(root: str, out: str) -> str:
    fig_dir = os.path.join(os.path.dirname(os.path.abspath(out)), "figures")
    ours = agent_dir(root, "ours")
    parts = [
        "# Reproduction of Dawood et al. (RA-L 2025), generated by `python -m jaxform.report`",
        "",
        f"Generated from `{root}` on {machine_line(machine())}. Every cell is `ours (paper)`; \"{NOT_RUN}\" means the run or",
        "evaluation that fills it is missing from the root. Regenerate everything with `benchmarks/reproduce.sh`.",
        "",
        "## Table sims (1,000 single-goal trials without and with obstacles; 120 S-path tests)",
        "",
        *sims_table(root),
        "",
        "## Table configs: the five start configurations (ours, empty arena)",
        "",
        f"Paper: {PAPER_CONFIGS}.",
        "",
        *filter_tables(root, "configs"),
        "",
        "## Table config_obst: the five start configurations among obstacles, and the S-path",
        "",
        f"Paper: {PAPER_CONFIG_OBST}.",
        "",
        *filter_tables(root, "configs_obstacles"),
        "",
        "## Table more_obst: 4-8 mixed static obstacles, 3 and 4 dynamic ones",
        "",
        *filter_tables(root, "more_obstacles", PAPER_MORE_OBST),
        "",
        "## Table gener: 3-8 robots (100 episodes each)",
        "",
        *filter_tables(root, "generalisation", PAPER_GENER, key=lambda r: r["n_robots"]),
        "",
        "## Figures",
        "",
        *figures(root, fig_dir),
        "",
        "## Provenance: every evaluation and training run in the root",
        "",
        *provenance(root),
        "",
        f"Final agent used for \"Ours\": `{ours or NOT_RUN}`.",
        "",
    ]
    if os.path.exists(out):
        with open(out) as f:
            old = f.read()
        if HAND_WRITTEN in old:
            parts += [old[old.index(HAND_WRITTEN):].rstrip("\n"), ""]
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as f:
        f.write("\n".join(parts))
    return out


def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m jaxform.report", description=__doc__)
    ap.add_argument("--root", default="runs/repro",
                    help="the runs of benchmarks/reproduce.sh, one directory per agent and stage (default %(default)s)")
    ap.add_argument("--out", default="docs/reproduction.md",
                    help="the page to write; its hand-written part is kept (default %(default)s)")
    ap.add_argument("--json", default="benchmarks/results/reproduction.json",
                    help="the same numbers as records, one per table row (jaxform/records.py; default %(default)s)")
    args = ap.parse_args(argv)
    if not os.path.isdir(args.root):
        print(f"error: --root: no directory {args.root}", file=sys.stderr)
        return 2
    meta = header(argv, module="jaxform.report")
    print(f"results: {os.path.abspath(report(args.root, args.out))}, "
          f"{os.path.abspath(records.write(args.root, args.json, meta))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
