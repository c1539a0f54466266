"""The lidar's two ways over shapes, in one process: unrolled (a Python loop, every op elementwise on the
(R,) ranges) against vectorised (vmap over the shapes, then a min), and the default switch between them
(`jaxform.env.geometry.UNROLL_MAX`). Environment steps/s with random actions and compile time, per
scenario.

    python benchmarks/lidar_unroll.py [--batch 256] [--steps 50]

Writes benchmarks/results/lidar_unroll.json.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from common import write_results  # noqa: E402
from env_throughput import bench_jaxform  # noqa: E402

MIXED = ("cylinder", "box", "wall")
SCENARIOS = {  # (circle slots, segment slots) in the comments
    "stage2": dict(n_static_min=3, n_static_max=3),  # (3, 0)
    "walls2": dict(n_static_min=2, n_static_max=2, static_kinds=("wall",)),  # (0, 8)
    "mixed4": dict(n_static_min=4, n_static_max=4, static_kinds=MIXED),  # (4, 32)
    "mixed8": dict(n_static_min=8, n_static_max=8, static_kinds=MIXED),  # (8, 64): more_obstacles' largest
}
WAYS = {"unrolled": 10**9, "vectorised": 0, "default": None}  # UNROLL_MAX for each


def bench(name, way, batch, steps, repeats):
    import jax

    from jaxform import env
    from jaxform.env import geometry

    default = geometry.UNROLL_MAX
    unroll_max = default if WAYS[way] is None else WAYS[way]
    geometry.UNROLL_MAX = unroll_max
    try:  # env_throughput's measurement, unsharded; its program is traced anew, so it reads UNROLL_MAX
        r = bench_jaxform(name, batch, steps, repeats, None, scenario=SCENARIOS[name])
    finally:
        geometry.UNROLL_MAX = default
    o = jax.eval_shape(lambda: env.reset(jax.random.PRNGKey(0), env.EnvParams(**SCENARIOS[name]))[1]).obstacles
    return {"scenario": name, "way": way, "unroll_max": unroll_max, "circle_slots": o.circle_pos.shape[0],
            "segment_slots": o.seg_a.shape[0], "batch": batch, "env_steps_per_s": r["env_steps_per_s"],
            "compile_s": r["compile_s"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    records = []
    for name in SCENARIOS:
        rows = {w: bench(name, w, args.batch, args.steps, args.repeats) for w in WAYS}
        for w, r in rows.items():
            r["over_unrolled"] = r["env_steps_per_s"] / rows["unrolled"]["env_steps_per_s"]
            records.append(r)
            print(f"{name:7s} ({r['circle_slots']} circles, {r['segment_slots']:2d} segments) {w:10s}: "
                  f"{r['env_steps_per_s']:9,.0f} env-steps/s ({r['over_unrolled']:.2f}x unrolled), "
                  f"compile {r['compile_s']:5.1f} s")
    write_results("lidar_unroll", records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
