"""Evaluation results on disk: RUN/eval/<stem>.json (written last: it marks a finished evaluation) and
<stem>.md. `jaxform.evaluate` and the end-of-training check write them; `jaxform.report` reads them.

The stem names what was evaluated: <protocol>_<filter>[_it<checkpoint>][_seed<S>][_<overlay>...][_<override>...]
[_episodesN][_stepsS][_evalseedS], so that results under one filter, checkpoint, trained seed, override, count,
step limit or trial seed do not replace another's.
"""

from __future__ import annotations

import json
import os
import re
from typing import Optional

import numpy as np

from .episodes import HIT_KINDS


def seed_tag(agent_seed: int) -> str:
    """The part of an evaluation's file names that names the trained seed: none for seed 0, so that a
    one-seed run's files keep their names; `_seedS` otherwise."""
    return f"_seed{agent_seed}" if agent_seed else ""


def overrides_tag(overrides) -> str:
    """The part of an evaluation's file names that names its `--set` overrides, so that results with
    overrides do not replace the plain ones: `_KEY=VALUE` each, characters unsafe in a file name as `-`."""
    return "".join("_" + re.sub(r"[^A-Za-z0-9._=-]", "-", o) for o in overrides)


def budget_tags(episodes, default_episodes: int, steps: int, default_steps: int) -> list:
    """`episodesN` / `stepsS` when an evaluation's count or step limit is not the default, so that a
    2-episode check never replaces a 1,000-episode result."""
    return ([f"episodes{episodes}"] if episodes is not None and episodes != default_episodes else []) + \
        ([f"steps{steps}"] if steps != default_steps else [])


def trials_tag(seed: int) -> list:
    """`evalseedS` for an evaluation whose episodes were drawn with `--seed` S > 0: its trials are others
    than seed 0's, so its file must not replace theirs."""
    return [f"evalseed{seed}"] if seed else []


def eval_stem(run_dir: str, protocol: str, filter_mode: str, checkpoint: Optional[int] = None, agent_seed: int = 0,
              tags=()) -> str:
    """RUN/eval/<stem>, without the extension."""
    return os.path.join(run_dir, "eval", f"{protocol}_{filter_mode}" + ("" if checkpoint is None else f"_it{checkpoint}")
                        + seed_tag(agent_seed) + overrides_tag(tags))


def read(stem: str) -> Optional[dict]:
    """The JSON at stem.json with its path, or None if absent."""
    if not os.path.exists(stem + ".json"):
        return None
    with open(stem + ".json") as f:
        res = json.load(f)
    res["path"] = stem + ".json"
    return res


def write(stem: str, res: dict) -> list:
    """stem.md, then stem.json (without the per-episode records); returns the two paths."""
    os.makedirs(os.path.dirname(stem), exist_ok=True)
    with open(stem + ".md", "w") as f:
        f.write(markdown(res))
    with open(stem + ".json", "w") as f:  # last: its presence marks the evaluation finished
        json.dump({k: v for k, v in res.items() if k not in ("records", "paths")}, f, indent=2)
    return [stem + ".json", stem + ".md"]


def markdown(result: dict) -> str:
    """A markdown table of the rows, in the paper's units (percent, seconds, metres)."""
    path = result["protocol"] == "spath"
    head = (["case", "goals reached", "time (s)", "collisions", "formation error (m)", "target timeouts"] if path else
            ["case", "success", "collision", "timeout", "time (s)", "formation error (m)",
             "final formation error (m)", "min clearance (m)", "collided with: wall / obstacle / robot",
             "collisions at rest"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in result["rows"]:
        pct = lambda x: f"{100 * x:.1f}%"  # noqa: E731
        pm = lambda m, s: f"{m:.2f} ± {s:.2f}"  # noqa: E731
        # A case where no episode reached its goal has no completion time (NaN in the JSON).
        time_s = "-" if np.isnan(r["time_s"]) else pm(r["time_s"], r["time_std_s"])
        cells = ([r["case"], pct(r["goals_reached"]), time_s, f"{r['collisions_per_test']:.2f}",
                  pm(r["formation_error_m"], r["formation_error_std_m"]), str(r["target_timeouts"])] if path else
                 [r["case"], pct(r["success"]), pct(r["collision"]), pct(r["timeout"]), time_s,
                  pm(r["formation_error_m"], r["formation_error_std_m"]),
                  pm(r.get("final_formation_error_m", np.nan), r.get("final_formation_error_std_m", np.nan)), f"{r['min_clearance_m']:.3f}",
                  " / ".join(pct(r.get(f"collision_{k}", float("nan"))) for k in HIT_KINDS),
                  pct(r.get("collision_passive", float("nan")))])
        lines.append("| " + " | ".join(cells) + " |")
    for r in (r for r in result["rows"] if r.get("formation_error_by_start_m")):
        lines.append(f"\n{r['case']}, formation error by start configuration (m): " +
                     ", ".join(f"{k} {v:.2f}" for k, v in r["formation_error_by_start_m"].items()))
    return "\n".join(lines) + "\n"
