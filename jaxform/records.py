"""What the runs under a root hold, read back (each agent's final run, its evaluations per seed, each
training run's budget), and the report's numbers as data: one record per table row (agent, filter, protocol, case), the mean and
sd over the trained seeds that were each evaluated, written to benchmarks/results/reproduction.json by
`python -m jaxform.report`.

    {"records": [{"agent", "filter", "protocol", "case", "seeds", "success", "success_sd", "collision",
                  "timeout", "formation_error_m", "formation_error_sd_m", "final_formation_error_m",
                  "time_s", "train_wall_s"}, ...]}

For the S-path, `success` is the share of targets reached (the paper's "goals"). The sd is the
population sd over seeds (0 with one seed); `time_s` is the mean over seeds of the successful episodes'
mean time (NaN, written null, where a seed had none). `train_wall_s` sums the agent's training stages
(their metrics' last wall-clock, which counts across resumes).
"""

from __future__ import annotations

import csv
import glob
import json
import math
import os
from typing import Optional

import numpy as np

from .protocols import PROTOCOLS
from . import results

FILTERS = ("paper", "certified", "off")
# The curriculum's runs, ROOT/<agent>_<stage>: the paper's two stages, then ours raising the formation's
# weight (configs/stage3_formation.yaml; docs/reproduction.md).
STAGES = ("stage1", "stage2", "stage3")


def agent_dir(root: str, agent: str) -> Optional[str]:
    """The agent's final run: its last stage that exists (dmpc: its own directory)."""
    for name in ((agent,) if agent == "dmpc" else [f"{agent}_{s}" for s in reversed(STAGES)]):
        d = os.path.join(root, name)
        if os.path.isdir(d):
            return d
    return None


def read_eval(run: str, protocol: str, filt: str, agent_seed: int = 0, overrides=()) -> Optional[dict]:
    """`run/eval/<protocol>_<filt>[_seed<agent_seed>][_<override>...].json` as written by `jaxform.evaluate`,
    with its path; None if absent. Without the protocol's full count, the evaluation of the most episodes
    (`_episodesN`, `--episodes N`) stands in; one with another step limit (`_stepsS`) never does."""
    stem = results.eval_stem(run, protocol, filt, None, agent_seed, overrides)
    found = results.read(stem)
    if found is None:
        prefix = stem + "_episodes"
        tails = [m[len(prefix):-len(".json")] for m in glob.glob(glob.escape(prefix) + "*.json")]
        counts = [int(t) for t in tails if t.isdigit()]  # "300", not "300_steps100"
        found = results.read(f"{prefix}{max(counts)}") if counts else None
    return found


def load_eval(root: str, agent: str, protocol: str, filt: str) -> Optional[dict]:
    d = agent_dir(root, agent)
    return read_eval(d, protocol, filt) if d else None


def load_evals(root: str, agent: str, protocol: str, filt: str) -> list:
    """Seed 0's evaluation, then those of seeds 1, 2, ... (`_seedS`, `jaxform.evaluate --agent-seed S`)
    up to the first one missing; [] without seed 0's."""
    d = agent_dir(root, agent)
    out = []
    while d and (r := read_eval(d, protocol, filt, len(out))) is not None:
        out.append(r)
    return out


def training_summary(run: str) -> Optional[dict]:
    """Budget and wall-clock of a training run, from its config and metrics."""
    files = sorted(glob.glob(os.path.join(run, "metrics_seed*.csv")))
    if not files:
        return None
    with open(files[0]) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    last = rows[-1]
    return {"run": run, "seeds": len(files), "env_steps": int(float(last["env_steps"])),
            "wall_s": float(last["wall_s"]), "iteration": int(float(last["iteration"]))}


def _mean_sd(xs):
    xs = [float(x) for x in xs]
    if not xs or any(math.isnan(x) for x in xs):
        return float("nan"), float("nan")
    return float(np.mean(xs)), float(np.std(xs))


def rows_by_case(evals: list) -> list:
    """[(case, [the row of each seed's evaluation])] in the first evaluation's case order; ValueError if the
    seeds' evaluations do not have the same cases."""
    out = []
    for i, row in enumerate(evals[0]["rows"]):
        rows = [e["rows"][i] for e in evals if i < len(e["rows"]) and e["rows"][i]["case"] == row["case"]]
        if len(rows) < len(evals) or any(len(e["rows"]) != len(evals[0]["rows"]) for e in evals):
            raise ValueError("the seeds' evaluations have different cases")
        out.append((row["case"], rows))
    return out


def stage_summaries(root: str, agent: str) -> list:
    """training_summary of each of the agent's stages under root, in order; None for a stage whose
    directory holds no log (a pretrained copy)."""
    return [training_summary(d) for stage in STAGES if os.path.isdir(d := os.path.join(root, f"{agent}_{stage}"))]


def train_wall_s(root: str, agent: str):
    """Seconds of training over the agent's stages (None for controllers, agents not trained, and agents
    with a stage whose log is missing, such as a pretrained copy: a partial sum would understate it)."""
    walls = stage_summaries(root, agent)
    return float(sum(t["wall_s"] for t in walls)) if walls and all(walls) else None


def agent_records(root: str, agent: str) -> list:
    """Every (protocol, filter) the agent's final run was evaluated on, a record per case."""
    out = []
    for protocol in PROTOCOLS:
        for filt in FILTERS:
            evals = load_evals(root, agent, protocol, filt)
            if not evals:
                continue
            try:
                per_case = rows_by_case(evals)
            except ValueError as e:
                raise ValueError(f"{agent}, {protocol}_{filt}: {e}") from None
            for case, rows in per_case:
                key = "goals_reached" if protocol == "spath" else "success"
                success, success_sd = _mean_sd(r[key] for r in rows)
                form, form_sd = _mean_sd(r["formation_error_m"] for r in rows)
                final = _mean_sd(r.get("final_formation_error_m", float("nan")) for r in rows)[0]
                out.append({"agent": agent, "filter": filt, "protocol": protocol, "case": case,
                            "seeds": len(rows), "success": success, "success_sd": success_sd,
                            "collision": _mean_sd(r["collision"] for r in rows)[0],
                            "timeout": _mean_sd(r["timeout"] for r in rows)[0],
                            "formation_error_m": form, "formation_error_sd_m": form_sd,
                            "final_formation_error_m": final,
                            "time_s": _mean_sd(r["time_s"] for r in rows)[0],
                            "train_wall_s": train_wall_s(root, agent)})
    return out


def agents(root: str) -> list:
    """The agents under root: every <agent>_stage{1,2} directory's agent, and dmpc."""
    names = sorted({d.rsplit("_stage", 1)[0] for d in os.listdir(root) if "_stage" in d})
    return [a for a in names + ["dmpc"] if agent_dir(root, a)]


def write(root: str, path: str, meta: Optional[dict] = None) -> str:
    """Every agent's records under ROOT to `path`, with `meta` (the command, date and machine) beside them."""
    recs = [r for a in agents(root) for r in agent_records(root, a)]
    # JSON has no NaN: a cell with no value is null
    clean = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} for r in recs]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump({**(meta or {}), "root": root, "records": clean}, f, indent=2)
    return path
