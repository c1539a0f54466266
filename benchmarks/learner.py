"""Learner speed: gradient updates/s, GFLOP per update (XLA cost analysis) against this machine's
dense-matmul throughput measured in the same run, and end-to-end training env-steps/s.

    python benchmarks/learner.py [--batches 128 256]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import best_time, write_results  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[128, 256])
    ap.add_argument("--train-iterations", type=int, default=200)
    ap.add_argument("--name", default="learner", help="results file benchmarks/results/NAME.json")
    args = ap.parse_args()
    import jax
    import jax.numpy as jnp

    from jaxform import config, train
    from jaxform.agents import masac

    # This machine's dense float32 matmul throughput, measured now.
    a = jnp.ones((1024, 1024), jnp.float32)
    mm = jax.jit(lambda x: x @ x)
    matmul_gflops = 2 * 1024 ** 3 / best_time(mm, (a,), repeats=3, reps=20)[1] / 1e9
    print(f"dense matmul: {matmul_gflops:.1f} GFLOP/s")

    records = []
    bounds = (jnp.array([0.0, -0.75]), jnp.array([0.75, 0.75]))
    for b in args.batches:
        c = masac.AgentConfig(batch_size=b)
        learner = masac.init(jax.random.PRNGKey(0), c, 3, 52)
        k = jax.random.split(jax.random.PRNGKey(1), 4)
        batch = {"obs": jax.random.normal(k[0], (b, 3, 52)), "action": jax.random.uniform(k[1], (b, 3, 2)),
                 "reward": jax.random.normal(k[2], (b, 3)), "next_obs": jax.random.normal(k[3], (b, 3, 52)),
                 "done": jnp.zeros((b,))}
        upd = jax.jit(lambda l, bt, key: masac.update(l, bt, key, c, bounds)[0])
        flops = upd.lower(learner, batch, jax.random.PRNGKey(2)).compile().cost_analysis()
        flops = (flops[0] if isinstance(flops, list) else flops).get("flops", float("nan"))
        dt = best_time(upd, (learner, batch, jax.random.PRNGKey(2)), repeats=3, reps=20)[1]
        r = {"batch": b, "updates_per_s": 1.0 / dt, "gflop_per_update": flops / 1e9, "matmul_gflops": matmul_gflops,
             "fraction_of_peak": flops / dt / 1e9 / matmul_gflops}
        records.append(r)
        print(f"batch {b}: {r['updates_per_s']:.1f} updates/s, {r['gflop_per_update']:.3f} GFLOP/update, "
              f"{r['fraction_of_peak']:.1%} of the measured matmul throughput")

    # End to end: the smoke config's program (env + paper filter + G updates), after compilation.
    s = config.load("configs/smoke.yaml", [f"train.iterations={args.train_iterations}",
                                            f"train.segment={args.train_iterations}", "train.warmup=0"])
    seg = train.make_segment(s)
    ts = train.init_seeds(s)
    ts, _ = seg(ts)  # compile + one segment
    jax.block_until_ready(ts)
    t0 = time.perf_counter()
    ts, _ = seg(ts)
    jax.block_until_ready(ts)
    eps = args.train_iterations * s["train"].envs * s["train"].seeds / (time.perf_counter() - t0)
    print(f"training (configs/smoke.yaml, updates on): {eps:,.0f} env-steps/s")
    for r in records:
        r["train_env_steps_per_s"] = eps
    write_results(args.name, records, {"train_config": "configs/smoke.yaml"})


if __name__ == "__main__":
    main()
