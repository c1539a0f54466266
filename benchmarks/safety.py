"""Closed-loop safety of the certified check alone (filter.evade off): collisions over >= 10,000 episodes.

    python benchmarks/safety.py [--envs 192] [--steps 300]

Every scenario x N = 3..8 x proposal kind (random, adversarial = full speed at the nearest
obstacle, ram = full speed at a neighbour), every robot's proposal through the certified check.
Counts episodes and collisions by kind; for dynamic obstacles, collisions while the robot moves
(passive safety: expected 0) and collisions of a stopped robot (possible: the obstacles do not yield).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import write_results  # noqa: E402

MIXED = dict(n_static_min=4, n_static_max=8, static_kinds=("cylinder", "box", "wall"))
SCENES = {"stage1": {}, "stage2": dict(n_static_min=3, n_static_max=3), "mixed": MIXED,
          "dynamic": dict(n_dynamic_min=3, n_dynamic_max=4)}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=192)
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args()
    import jax
    import numpy as np

    from jaxform import env
    from jaxform.safety import FilterParams
    from jaxform.safety.closed_loop import run

    fp = FilterParams(mode="certified", evade=False)  # the check alone
    records = []
    total = {"episodes": 0, "collisions_static_or_robot": 0}
    t0 = time.perf_counter()
    for scene, kw in SCENES.items():
        for n in (3, 5, 8):
            for kind in ("random", "adversarial", "ram"):
                p = env.check_env_params(env.EnvParams(n_robots=n, max_steps=args.steps, **kw))
                out = jax.jit(run, static_argnums=(1, 2, 3, 4, 5))(jax.random.PRNGKey(n), p, fp, kind, args.envs, args.steps)
                out = {k: np.asarray(v) for k, v in out.items()}
                r = {"scenario": scene, "robots": n, "proposals": kind,
                     "episodes": int(out["done"].sum() + args.envs),  # finished plus the ones still running
                     "collisions_wall": int(out["wall"].sum()), "collisions_obstacle": int(out["obstacle"].sum()),
                     "collisions_robot": int(out["robot"].sum()), "collisions_while_moving": int(out["hit_while_moving"].sum())}
                records.append(r)
                total["episodes"] += r["episodes"]
                if scene != "dynamic":
                    total["collisions_static_or_robot"] += r["collisions_wall"] + r["collisions_obstacle"] + r["collisions_robot"]
                print(f"{scene:8s} N={n} {kind:11s}: {r['episodes']:6d} episodes, collisions wall/obstacle/robot "
                      f"{r['collisions_wall']}/{r['collisions_obstacle']}/{r['collisions_robot']}, "
                      f"while moving {r['collisions_while_moving']}")
    total["wall_s"] = time.perf_counter() - t0
    print(f"total: {total['episodes']} episodes, {total['collisions_static_or_robot']} collisions outside the "
          f"dynamic scenario ({total['wall_s']:.0f} s)")
    write_results("safety", records, {"total": total})


if __name__ == "__main__":
    main()
