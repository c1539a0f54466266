"""Cost of one training iteration of configs/paper_stage1.yaml for a few (E, G, K): where the time goes.

    python benchmarks/iteration_cost.py

G = 0 leaves the environments and the filter alone; the difference to G = 1 is the update. Each row
times one compiled segment of 200 iterations after a warm-up segment. Writes
benchmarks/results/iteration_cost.json.
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from common import write_results  # noqa: E402

CASES = ((32, 1, 10), (64, 1, 10), (64, 0, 10), (64, 1, 1), (64, 0, 1), (128, 0, 10))  # (E, G, K)


def main() -> int:
    import jax

    from jaxform import config, train

    records = []
    for envs, g, k in CASES:
        s = config.load("configs/paper_stage1.yaml", [f"train.envs={envs}", f"train.updates_per_iteration={g}",
                                                       f"filter.iterations={k}", "train.segment=200",
                                                       "train.iterations=200"])
        ts = train.init_seeds(s)
        seg = train.make_segment(s)
        ts, _ = seg(ts)
        jax.block_until_ready(ts)
        t = time.perf_counter()
        ts, _ = seg(ts)
        jax.block_until_ready(ts)
        dt = time.perf_counter() - t
        rec = {"envs": envs, "updates_per_iteration": g, "filter_iterations": k, "iterations_per_s": 200 / dt,
               "env_steps_per_s": 200 * envs / dt}
        records.append(rec)
        print(f"E {envs:4d}  G {g}  K {k:2d}: {rec['iterations_per_s']:7.1f} it/s  {rec['env_steps_per_s']:9,.0f} env-steps/s",
              flush=True)
    write_results("iteration_cost", records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
