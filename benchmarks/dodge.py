"""filter.prediction = oracle against the paper's fixed points: closed-loop hits and the filter's cost.

    python benchmarks/dodge.py [--part closed_loop cost] [--envs 128] [--steps 300] [--batch 1024]

Writes benchmarks/results/dodge_closed_loop.json and dodge_cost.json.

- Closed loop among 3-4 dynamic obstacles (0.3 m/s, they do not yield), N = 3, 5, 8, proposals
  still (every robot waits), random and adversarial (full speed at the nearest obstacle), each through
  the certified check without and with the dodge (docs/safety.md), on the same episodes (same keys).
  Counts collisions by kind and those of a moving robot (passive safety: expected 0 in both).
- The env + filter step's time per robot (stage 2 with 3-4 dynamic obstacles, random actions, the
  paper's filter and the certified one, the paper configs' fast K = 10 and the gated K = 6), without and
  with the prediction: both compiled first, then timed in turn (--rounds times, best of each), so the
  ratio, the prediction's overhead, does not depend on which ran first.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import filter_variant, write_results  # noqa: E402

DYNAMIC = dict(n_dynamic_min=3, n_dynamic_max=4, dynamic_speed_max=0.3)


def closed_loop(args):
    import jax
    import numpy as np

    from jaxform import env
    from jaxform.safety import FilterParams
    from jaxform.safety.closed_loop import run

    records = []
    go = jax.jit(run, static_argnums=(1, 2, 3, 4, 5))
    for n in (3, 5, 8):
        # stuck_ends off: a waiting robot is not taken out of the world before something reaches it
        p = env.check_env_params(env.EnvParams(n_robots=n, max_steps=args.steps, stuck_ends=False, **DYNAMIC))
        for kind in ("still", "random", "adversarial"):
            row = {"robots": n, "proposals": kind}
            for pred in ("none", "oracle"):
                out = go(jax.random.PRNGKey(n), p, FilterParams(mode="certified", prediction=pred), kind, args.envs, args.steps)
                out = {k: np.asarray(v) for k, v in out.items()}
                row[pred] = {"episodes": int(out["done"].sum() + args.envs), "collisions_obstacle": int(out["obstacle"].sum()),
                             "collisions_wall": int(out["wall"].sum()), "collisions_robot": int(out["robot"].sum()),
                             "collisions_while_moving": int(out["hit_while_moving"].sum())}
            a, b = row["none"], row["oracle"]
            row["hits_ratio"] = b["collisions_obstacle"] / max(a["collisions_obstacle"], 1)
            records.append(row)
            print(f"N={n} {kind:11s}: obstacle hits {a['collisions_obstacle']:4d} -> {b['collisions_obstacle']:4d} with the "
                  f"dodge ({a['episodes']} / {b['episodes']} episodes); wall/robot {a['collisions_wall']}/"
                  f"{a['collisions_robot']} -> {b['collisions_wall']}/{b['collisions_robot']}; while moving "
                  f"{a['collisions_while_moving']} -> {b['collisions_while_moving']}")
    return records


def step_cost(args):
    import jax
    import jax.numpy as jnp

    from jaxform import env
    from jaxform.safety import FilterParams
    from jaxform.safety.shield import filter_actions, point_velocities

    p = env.check_env_params(env.EnvParams(n_static_min=3, n_static_max=3, **DYNAMIC))
    lo, hi = env.action_bounds(p)
    b = args.batch
    records = []
    for mode in ("paper", "certified"):
        for spec in ("fast:10", "gated:6"):
            row = {"mode": mode, "solver": spec, "batch": b}
            runs = {}
            for pred in ("none", "oracle"):
                fp = filter_variant(spec, FilterParams(mode=mode, prediction=pred))

                def body(c, k, fp=fp):
                    obs, s, warm = c
                    k_a, k_s = jax.random.split(k)
                    a_rl = jax.random.uniform(k_a, (b, p.n_robots, 2), minval=lo, maxval=hi)
                    a, warm, _ = filter_actions(fp, p, s.pose, obs, a_rl, warm, point_velocities(fp, p, s, obs))
                    obs, s, *_ = jax.vmap(env.step, (0, 0, 0, None))(jax.random.split(k_s, b), s, a, p)
                    return (obs, s, warm), None

                steps = jax.jit(lambda c, key, body=body: jax.lax.scan(body, c, jax.random.split(key, args.timed_steps))[0])
                obs, s = jax.vmap(env.reset, (0, None))(jax.random.split(jax.random.PRNGKey(0), b), p)
                c = (obs, s, jnp.zeros((b, p.n_robots, fp.horizon, 2)))
                t0 = time.perf_counter()
                c = jax.block_until_ready(steps(c, jax.random.PRNGKey(1)))
                runs[pred] = [steps, c, float("inf")]
                row[pred] = {"first_call_s": time.perf_counter() - t0}
            for r in range(args.rounds):
                for pred, run_ in runs.items():
                    t0 = time.perf_counter()
                    run_[1] = jax.block_until_ready(run_[0](run_[1], jax.random.PRNGKey(2 + r)))
                    run_[2] = min(run_[2], time.perf_counter() - t0)
            for pred, run_ in runs.items():
                row[pred]["us_per_robot_step"] = 1e6 * run_[2] / (args.timed_steps * b * p.n_robots)
            row["overhead_ratio"] = row["oracle"]["us_per_robot_step"] / row["none"]["us_per_robot_step"]
            records.append(row)
            print(f"{mode:9s} {spec:8s}: {row['none']['us_per_robot_step']:.2f} -> {row['oracle']['us_per_robot_step']:.2f} "
                  f"us per robot-step (env + filter) with the prediction, x{row['overhead_ratio']:.2f}")
    return records


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", nargs="+", choices=["closed_loop", "cost"], default=["closed_loop", "cost"])
    ap.add_argument("--envs", type=int, default=128)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--batch", type=int, default=1024, help="environments in the step-cost figure")
    ap.add_argument("--timed-steps", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    for part, fn in (("closed_loop", closed_loop), ("cost", step_cost)):
        if part in args.part:
            t0 = time.perf_counter()
            records = fn(args)
            write_results(f"dodge_{part}", records, {"wall_s": time.perf_counter() - t0})


if __name__ == "__main__":
    main()
