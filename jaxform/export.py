"""`python -m jaxform.export RUN --out DIR`: a trained actor for a robot without JAX (docs/deploy.md).

Writes DIR/actor.npz (the actor MLP's kernels and biases, the action box), DIR/params.json (what the
observation needs: rays, lidar range, the neighbour rule) and DIR/policy.py (jaxform/deploy.py: numpy
only, `Policy(DIR).observe(...)` and `.act(obs)`); and the run's safety filter as C in DIR/filter/
(jaxform/safety/codegen.py; `make -C DIR/filter` builds it) with DIR/safety_filter.py, its numpy and
ctypes caller (jaxform/deploy_filter.py), which in the certified mode also runs the evasion of moving
obstacles in numpy.
"""

from __future__ import annotations

import json
import os
import shutil
import sys

import numpy as np

from .config import ArgumentParser


C_ITERATIONS = 10  # the C's K when the run executes another solver: the trainer's K in configs/, c_filter.json's row
EVADE_KEYS = ("track_steps", "track_threshold", "obstacle_speed", "evade_horizon", "evade_turn_speed", "dt", "v_max",
              "w_max", "body_radius", "collision_dist", "corner_margin", "other_speed")  # deploy_filter.evade's


def filter_json(c_fp, p, run_fp=None) -> dict:
    """DIR/filter/filter.json: what the C filter is (c_fp, env params p) and what deploy_filter.py's
    evasion needs; run_fp, the run's own filter, beside it."""
    run_fp = c_fp if run_fp is None else run_fp
    evade = c_fp.mode == "certified" and c_fp.evade
    q = {k: getattr(c_fp, k) for k in EVADE_KEYS} | {"lidar_max": p.lidar_max, "neighbour_skip": p.neighbour_skip}
    return {"mode": c_fp.mode, "solver": c_fp.solver, "horizon": c_fp.horizon, "iterations": c_fp.iterations,
            "n_rays": p.n_rays, "run_solver": run_fp.solver, "run_iterations": run_fp.iterations,
            "evade": evade, **({"evade_params": q} if evade else {})}


def export(run_dir: str, out: str, seed: int = 0, checkpoint: int | None = None,
           filter_mode: str | None = None, c_iterations: int | None = None) -> list[str]:
    from . import checkpoint as ck
    from . import env
    from .config import ConfigError
    from .env import action_bounds

    if c_iterations is not None and c_iterations < 1:  # before anything is written
        raise ConfigError("--c-iterations", f"must be at least 1, got {c_iterations}")

    params, sections = ck.load_actor(run_dir, seed, checkpoint)
    p = sections["env"]
    mlp = params["params"]["MLP_0"]
    layers = sorted(mlp, key=lambda k: int(k.split("_")[1]))  # Dense_0, Dense_1, ...
    lo, hi = action_bounds(p)
    arrays = {f"{kind}_{i}": np.asarray(mlp[name][kind], np.float32)
              for i, name in enumerate(layers) for kind in ("kernel", "bias")}
    os.makedirs(out, exist_ok=True)
    paths = [os.path.join(out, n) for n in ("actor.npz", "params.json", "policy.py")]
    np.savez(paths[0], action_low=np.asarray(lo, np.float32), action_high=np.asarray(hi, np.float32), **arrays)
    with open(paths[1], "w") as f:
        json.dump({"n_rays": p.n_rays, "lidar_min": p.lidar_min, "lidar_max": p.lidar_max,
                   "neighbour_skip": p.neighbour_skip, "obs_dim": env.obs_dim(p), "dt": p.dt,
                   "observe_stuck": p.observe_stuck, "stuck_dist": p.stuck_dist, "stuck_steps": p.stuck_steps,
                   "run": os.path.abspath(run_dir), "seed": seed, "checkpoint": checkpoint}, f, indent=1)
    here = os.path.dirname(os.path.abspath(__file__))
    shutil.copyfile(os.path.join(here, "deploy.py"), paths[2])
    fp = sections["filter"] if filter_mode is None else sections["filter"].replace(mode=filter_mode)
    if fp.mode == "off":
        return paths
    from .safety import codegen

    # The C is always the fast solver (the one training runs) at the run's horizon; a run that executes the
    # gated or exact solver keeps the trainer's K in C, not the exact lane's few steps. The evasion of
    # moving obstacles runs in safety_filter.py (numpy) between the C filter and the C check, with the
    # constants below. filter.json records what the run had beside what the C has.
    if c_iterations is None:
        c_iterations = fp.iterations if fp.solver == "fast" else C_ITERATIONS
    c_fp = fp.replace(solver="fast", iterations=c_iterations)
    paths += codegen.write_c(c_fp, p.n_rays, os.path.join(out, "filter"))
    with open(os.path.join(out, "filter", "filter.json"), "w") as f:
        json.dump(filter_json(c_fp, p, fp), f, indent=1)
    paths += [os.path.join(out, "filter", "filter.json"), os.path.join(out, "safety_filter.py")]
    shutil.copyfile(os.path.join(here, "deploy_filter.py"), paths[-1])
    return paths


def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m jaxform.export", description=__doc__)
    ap.add_argument("run", help="a run directory (python -m jaxform.train wrote it)")
    ap.add_argument("--out", required=True, help="the directory to write (created if missing)")
    ap.add_argument("--seed", type=int, default=0, help="which trained seed (default 0)")
    ap.add_argument("--checkpoint", type=int, default=None,
                    help="the actors saved at this iteration (default: the latest full checkpoint)")
    ap.add_argument("--filter", choices=("paper", "certified", "off"), default=None,
                    help="the safety filter to write as C (default: the run's filter.mode; off writes none)")
    ap.add_argument("--c-iterations", type=int, default=None,
                    help=f"the C solver's K (default: the run's filter.iterations if its solver is fast, else {C_ITERATIONS})")
    args = ap.parse_args(argv)
    from .config import ConfigError

    try:
        paths = export(args.run, args.out, args.seed, args.checkpoint, args.filter, args.c_iterations)
    except (ConfigError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("exported: " + ", ".join(paths))
    if any(p.endswith("Makefile") for p in paths):
        print(f"build the safety filter with: make -C {os.path.join(args.out, 'filter')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
