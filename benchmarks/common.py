"""Shared by the benchmark scripts: machine facts and result files."""

from __future__ import annotations

import json
import os
import platform
import sys
import time


def setup_host_devices(n: int) -> None:
    """Expose n CPU devices to XLA (one per core) before jax is imported."""
    if n > 1:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n}").strip()


def machine() -> dict:
    import jax

    from jaxform.report import cpu_name

    cpu = cpu_name()
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "jax": jax.__version__, "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()]}


def filter_variant(spec: str, base=None):
    """FilterParams for SOLVER:K[:KEY=VALUE...] (e.g. exact:6:screened=2), each value cast to its
    field's type, over `base` (default FilterParams())."""
    from jaxform.safety import FilterParams
    from jaxform.safety.params import check_filter_params

    base = FilterParams() if base is None else base
    solver, k, *extra = spec.split(":")
    kw = {}
    for e in extra:
        key, _, v = e.partition("=")
        if not hasattr(base, key):
            raise SystemExit(f"{spec}: filter has no key {key!r}")
        kw[key] = type(getattr(base, key))(v)
    return check_filter_params(base.replace(solver=solver, iterations=int(k), **kw))


# The dodge settings that dodge.py (as FilterParams fields) and dodge_ablation.py (as --set overrides,
# `filter_overrides`) compare (docs/safety.md): every moving return over 3 s, on the oracle's velocities
# or on the robot's own scans (k = 10); kept off the walls, turns before driving away (of 4 lengths or
# every length up to 2 s), the points predicted turning back off the arena's walls, and the dodge held on
# (for a time, or until the chosen action passes clear).
ORACLE_RAYS_3S = dict(prediction="oracle", dodge_rays=True, dodge_steps=30)
SCAN_RAYS_3S = dict(prediction="scan", dodge_rays=True, dodge_steps=30, track_steps=10)
BOX = dict(dodge_box=True)
TURNS = dict(dodge_turns=(5, 10, 15, 20))
TURNS_ALL = dict(dodge_turns=tuple(range(1, 21)))
BOUNCE = dict(dodge_bounce=True)
HOLD = dict(dodge_hold=5)  # a dodge held on for 0.5 s after its trigger
RELEASE = dict(dodge_release=0.25)  # held only while the chosen action passes within 0.5 m of a moving point


def filter_overrides(settings: dict) -> list:
    """FilterParams fields as `--set filter.KEY=VALUE` overrides, in YAML: true, [5,10,15,20]."""
    def yaml(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, tuple):
            return "[" + ",".join(map(str, v)) + "]"
        return str(v)
    return [f"filter.{k}={yaml(v)}" for k, v in settings.items()]


def parse_seeds(text: str) -> list:
    """The trained seeds of `--agent-seeds S,S,...`: distinct integers >= 0, or SystemExit saying why."""
    try:
        seeds = [int(x) for x in text.split(",")]
    except ValueError:
        raise SystemExit(f"--agent-seeds: expected comma-separated integers, got {text!r}")
    if min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise SystemExit(f"--agent-seeds: expected distinct seeds >= 0, got {text!r}")
    return seeds


def write_results(name: str, records: list, extra: dict | None = None) -> str:
    out_dir = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, f"{name}.json")
    doc = {"command": " ".join(["python"] + sys.argv), "date": time.strftime("%Y-%m-%d %H:%M:%S"),
           "machine": machine(), "records": records}
    doc.update(extra or {})
    with open(path, "w") as f:
        json.dump(doc, f, indent=2)
    print(f"wrote {path}")
    return path
