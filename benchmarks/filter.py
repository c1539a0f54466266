"""Safety-filter speed and quality, IPOPT in the same run, and env + filter throughput.

    python benchmarks/filter.py [--batches 1 64 1024 4096] [--solvers fast:10 fast:20 exact:6 gated:6 ...]
    python benchmarks/filter.py --env-filter-only --name filter_env   # only the last figure

- for each of --solvers (SOLVER:K[:KEY=VALUE...], `filter.solver` at K iterations), us per robot-solve at each batch and K (T = 20), cold
  (zero start) and warm (shifted previous solution); the batch is sharded over the CPU cores. The
  gated solver's time depends on its slots, not on how many robots it engages; its quality here is on
  the drawn set, where 69% of the robots are engaged and its groups overflow (docs/safety.md).
- quality against IPOPT on --quality instances drawn from the solver's own closed loop in stage 2
  (`closed_loop.filter_inputs`), among the robot-steps with a neighbour or the obstacle point within
  0.5 m, with the warm start the filter had there. --closed-loop: `policy`, the committed trained agent
  (pretrained/, its mean action plus Gaussian noise of 5% of each control's range, so that 64
  environments from one reset do not move in step); `goal`, every robot steered at the centroid's
  target with noise (robots pile up at the target: a harder set). The batch is solved whole, so the
  gated solver's lanes are the closed loop's. IPOPT
  solves the same problem (`box="penalty"`). Median, p95 and max relative cost gap (against the better
  of a cold IPOPT start and one from the JAX solution), the fraction of first actions within 2% of
  the control range, IPOPT's own time per solve.
- interventions of the paper's filter when every clearance exceeds 0.5 m.
- env + filter robot-steps/s at batch 4096 in stage 2 (random actions, all through the filter), for
  the fast solver at K = 10 (the paper configs) and K = 20 (the default), with per-environment
  auto-reset and with `env.vec.optimistic_step`'s shared resets (1 per 16 environments, docs/env.md),
  for the exact solver at K = 10 with shared resets, and for the gated solver at K = 6 with both; the
  gated rows give the share of robots it engaged and the share left to the fast lane by overflow.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import best_time, filter_variant, setup_host_devices, write_results  # noqa: E402


def instances(n, seed, min_dist=0.2):
    import numpy as np

    rng = np.random.default_rng(seed)
    x0 = np.stack([rng.uniform(-4, 4, n), rng.uniform(-4, 4, n), rng.uniform(-np.pi, np.pi, n)], 1)
    ang = rng.uniform(-np.pi, np.pi, (n, 3))
    dist = rng.uniform(min_dist, min_dist + 1.0, (n, 3))
    pts = x0[:, None, :2] + dist[..., None] * np.stack([np.cos(ang), np.sin(ang)], -1)
    a_rl = np.stack([rng.uniform(0, 0.75, n), rng.uniform(-0.75, 0.75, n)], 1)
    return x0.astype("float32"), pts.astype("float32"), a_rl.astype("float32")


def trained_proposals(noise: float = 0.05):
    """obs (N, D), key -> (N, 2): the committed agent's mean action plus Gaussian noise (a share of each
    control's range), clipped to the box."""
    import jax
    import jax.numpy as jnp

    from jaxform import env
    from jaxform.evaluate import policy_and_sections
    from jaxform.showcase import PRETRAINED

    act, sections, _ = policy_and_sections(PRETRAINED)  # its one saved iteration
    lo, hi = env.action_bounds(sections["env"])
    return lambda obs, key: jnp.clip(act(obs) + noise * (hi - lo) * jax.random.normal(key, (obs.shape[0], 2)), lo, hi)


def closed_loop_quality(fp, n: int, near_m: float = 0.5, closed_loop: str = "policy") -> dict:
    """The solver `fp` against IPOPT on n robot-steps of its own closed loop with a point within near_m."""
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxform import env
    from jaxform.safety import solve_batch
    from jaxform.safety.closed_loop import filter_inputs
    from jaxform.safety.reference import IpoptFilter

    p = env.check_env_params(env.EnvParams(n_robots=3, n_static_min=3, n_static_max=3))
    fp = fp.replace(mode="paper")  # the NMPC alone: the certified check is not a solver
    kind = trained_proposals() if closed_loop == "policy" else closed_loop
    d = filter_inputs(jax.random.PRNGKey(0), p, fp, 64, 200, kind=kind)
    x0, a_rl, pts, warm = d["x0"], d["a_rl"], d["points"].reshape(-1, 3, 2), d["warm"].reshape(-1, fp.horizon, 2)
    near = np.flatnonzero(np.min(np.linalg.norm(pts - x0[:, None, :2], axis=-1), 1) < near_m)
    pick = np.random.default_rng(0).choice(near, min(n, len(near)), replace=False)
    f = jax.jit(lambda *v: solve_batch(*v, fp))
    a, j, _, lanes = f(*(jnp.asarray(v, jnp.float32) for v in (x0, a_rl, pts, warm)))
    a, j = np.asarray(a), np.asarray(j)
    ref = IpoptFilter(fp, box="penalty")
    out = []
    for i in pick:
        t0 = time.perf_counter()
        cold = ref.solve(x0[i], a_rl[i], pts[i])
        out.append(ref.compare(x0[i], a_rl[i], pts[i], a[i], j[i], cold=cold + (time.perf_counter() - t0,)))
    gaps = np.array([c.gap for c in out])
    return {"closed_loop": closed_loop, "instances": len(pick), "near_share": len(near) / len(x0), "median_gap": float(np.median(gaps)),
            "p95_gap": float(np.percentile(gaps, 95)), "max_gap": float(gaps.max()),
            "first_action_agree": float(np.mean([c.agree for c in out])),
            "exact_lane_share": float(np.mean(np.asarray(lanes["exact"]))),
            "overflow_share": float(np.mean(np.asarray(lanes["overflow"]))),
            "ipopt_us_per_solve": 1e6 * float(np.median([c.cold_s for c in out]))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 4096])
    ap.add_argument("--solvers", nargs="+", default=["fast:10", "fast:20", "fast:50", "exact:6", "exact:10", "gated:6"],
                    help="SOLVER:K[:KEY=VALUE...] for the solve and IPOPT figures")
    ap.add_argument("--env-filter", nargs="+", default=["fast:10", "fast:20", "exact:10", "gated:6"],
                    help="SOLVER:K[:KEY=VALUE...] for the env + filter figure (exact with shared resets only)")
    ap.add_argument("--quality", type=int, default=1000, help="closed-loop instances compared with IPOPT per solver")
    ap.add_argument("--closed-loop", choices=("policy", "goal"), default="policy",
                    help="what drives the closed loop the instances come from (default: the committed agent)")
    ap.add_argument("--devices", type=int, default=os.cpu_count())
    ap.add_argument("--env-filter-only", action="store_true", help="skip the solver and IPOPT figures")
    ap.add_argument("--env-filter-batch", type=int, default=4096, help="environments in the env + filter figure")
    ap.add_argument("--name", default="filter", help="results file benchmarks/results/NAME.json")
    args = ap.parse_args()
    setup_host_devices(args.devices)
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from jaxform import env
    from jaxform.env.vec import optimistic_step
    from jaxform.safety import FilterParams, shift, solve, solve_batch
    from jaxform.safety.shield import filter_actions

    shard = NamedSharding(Mesh(jax.devices(), ("b",)), PartitionSpec("b"))
    records = []
    for spec in ([] if args.env_filter_only else args.solvers):
        fp = filter_variant(spec)
        solver, k = fp.solver, fp.iterations
        f = jax.jit(lambda x, a, q, w, fp=fp: solve_batch(x, a, q, w, fp)[:3])  # vmap(solve) but for gated
        quality = closed_loop_quality(fp, args.quality, closed_loop=args.closed_loop)
        ipopt_us = quality.pop("ipopt_us_per_solve")
        print(f"{spec}: median gap {quality['median_gap']:.2e}  p95 {quality['p95_gap']:.2e}  "
              f"max {quality['max_gap']:.2e}  first action within 2%: {quality['first_action_agree']:.1%}  "
              f"on {quality['instances']} closed-loop robot-steps near a point  (IPOPT {ipopt_us / 1e3:.1f} ms/solve)")
        for b in args.batches:
            xb, pb, ab = instances(b, seed=b)
            for warm in (False, True):
                w = jax.vmap(shift)(f(xb, ab, pb, jnp.zeros((b, fp.horizon, 2)))[0]) if warm else jnp.zeros((b, fp.horizon, 2))
                inputs = (xb, ab, pb, w)
                ndev = len(jax.devices())
                # The gated solver compacts within groups of gate_group robots: shard only where each
                # core holds whole groups (a group split across cores needs an all-gather, which can
                # deadlock XLA's CPU collectives).
                sharded = b % ndev == 0 and (solver != "gated" or b % (ndev * fp.gate_group) == 0)
                if sharded:
                    inputs = jax.device_put(inputs, shard)
                _, best = best_time(f, tuple(inputs), repeats=5, reps=max(3, int(4000 / b)))
                us = best / b * 1e6
                records.append({"variant": spec, "solver": solver, "batch": b, "horizon": fp.horizon, "iterations": k, "warm": warm,
                                "us_per_solve": us, "sharded": sharded,
                                "ipopt_us_per_solve": ipopt_us, **quality})
                print(f"  batch {b:5d} {'warm' if warm else 'cold'}: {us:8.2f} us per robot-solve"
                      + ("" if sharded else " (one core)"))

    # Interventions far from everything: all three points beyond 0.5 m.
    far = None
    if not args.env_filter_only:
        fp = FilterParams()
        x0, pts, a_rl = instances(4096, seed=5, min_dist=0.5)
        f = jax.jit(jax.vmap(lambda x, a, q, w: solve(x, a, q, w, fp)))
        a, _, _ = f(x0, a_rl, pts, jnp.zeros((4096, fp.horizon, 2)))
        delta = np.abs(np.asarray(a[:, 0]) - a_rl).max(1)
        far = {"clearance_m": 0.5, "intervention_rate": float(np.mean(delta > fp.changed_tol)),
               "mean_abs_change": float(delta.mean()), "max_abs_change": float(delta.max())}
        print(f"clearances > 0.5 m: the filter changes {far['intervention_rate']:.1%} of actions, "
              f"by {far['mean_abs_change']:.2e} on average, at most {far['max_abs_change']:.2e}")

    # Env + filter, stage 2, batch 4096 (--env-filter-batch).
    p = env.check_env_params(env.EnvParams(n_robots=3, n_static_min=3, n_static_max=3))
    b, ratio = args.env_filter_batch, 16
    obs, state = jax.jit(jax.vmap(env.reset, (0, None)), static_argnums=1)(jax.random.split(jax.random.PRNGKey(0), b), p)
    lo, hi = jnp.array([0.0, -0.75]), jnp.array([0.75, 0.75])

    def env_filter(fp, optimistic, steps):
        def body(c, key):
            obs, state, warm = c
            k_a, k_s = jax.random.split(key)
            a_rl = jax.random.uniform(k_a, (b, 3, 2), minval=lo, maxval=hi)
            a_safe, warm, info = filter_actions(fp, p, state.pose, obs, a_rl, warm)  # all b x 3 robots at once
            if optimistic:
                obs, state, r, term, trunc, _ = optimistic_step(k_s, state, a_safe, p, ratio, a_rl)
            else:
                obs, state, r, term, trunc, _ = jax.vmap(env.step, (0, 0, 0, None, 0))(
                    jax.random.split(k_s, b), state, a_safe, p, a_rl)
            done = term | trunc
            warm = jnp.where(done[:, None, None, None], 0.0, warm)
            return (obs, state, warm), (jnp.mean(info["exact"]), jnp.mean(info["overflow"]))

        carry = jax.device_put((obs, state, jnp.zeros((b, 3, fp.horizon, 2))), shard)
        run = jax.jit(lambda c, key: jax.lax.scan(body, c, jax.random.split(key, steps)))
        lanes = run(carry, jax.random.PRNGKey(1))[1]
        _, best = best_time(run, *[(carry, jax.random.PRNGKey(2 + r)) for r in range(4)], repeats=3)
        return b * steps * 3 / best, float(jnp.mean(lanes[0])), float(jnp.mean(lanes[1]))

    cases = [(spec, opt) for spec in args.env_filter for opt in ((True,) if spec.startswith("exact") else (False, True))]
    for spec, optimistic in cases:
        fp = filter_variant(spec)
        solver, k = fp.solver, fp.iterations
        rs, engaged, overflow = env_filter(fp, optimistic, 50 if solver != "exact" else 10)
        reset = f"optimistic 1/{ratio}" if optimistic else "per-env"
        lanes = f" (exact lane {engaged:.1%} of robots, overflow {overflow:.2%})" if solver == "gated" else ""
        print(f"env + filter ({spec}, {reset} reset), stage 2, batch {b}: {rs:,.0f} robot-steps/s{lanes}")
        records.append({"env_filter_robot_steps_per_s": rs, "variant": spec, "solver": solver, "batch": b, "iterations": k,
                        "horizon": fp.horizon, "reset": reset,
                        **({"exact_lane_share": engaged, "overflow_share": overflow} if solver == "gated" else {})})
    write_results(args.name, records, {} if far is None else {"interventions_far": far})


if __name__ == "__main__":
    main()
