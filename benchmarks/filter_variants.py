"""Solver variants side by side: quality against IPOPT on fresh instances, and time at batch 4096.

    python benchmarks/filter_variants.py [--variants fast:20 exact:6 exact:6:screened=3 ...] [--parts exact:6]

The design experiments of docs/safety.md (how many escape starts to screen, how many Newton steps)
compare settings that differ little, so both figures are taken on the same footing:
- quality: every variant solves the same problems from the same warm start. Each problem is a drawn
  instance of `benchmarks/filter.py` (`instances`, one set per --seeds) one step on: the default
  exact solver solves it cold, the robot applies a_0, and the shifted solution is the warm start at
  the next state. The gap is taken against the better of a cold IPOPT start (solved once per problem)
  and one from the variant's solution; first actions within 2% of the control range.
- time: us per robot-solve at --batch, warm, sharded over the cores, the variants' repetitions
  interleaved so that the machine's drifts hit them all alike; best and median of --reps.
- --parts SPEC: the same timing for each stage of one exact variant alone (ranking the escape starts,
  screening, the remaining steps, Newton-CG, the final cost and gradient), against the whole solve.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import filter_variant, setup_host_devices, write_results  # noqa: E402
from filter import instances  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", nargs="+", default=["fast:10", "fast:20", "exact:6", "exact:6:screened=13", "exact:6:screened=3",
                             "exact:6:newton=1", "exact:5", "exact:3:screened=2:screen=2",
                             "exact:4:screened=2:screen=2:cg_iterations=3", "gated:6", "gated:6:clear_iterations=5",
                             "gated:6:gate_share=1.0", "gated:6:gate=0.7:gate_share=1.0", "gated:6:gate=0.7:gate_share=0.375"],
                    help="SOLVER:K[:KEY=VALUE...] (filter keys)")
    ap.add_argument("--instances", type=int, default=200, help="problems per seed")
    ap.add_argument("--seeds", type=int, nargs="+", default=[22, 23, 24])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--devices", type=int, default=os.cpu_count())
    ap.add_argument("--parts", default="exact:6", help="exact variant whose stages are timed ('' to skip)")
    ap.add_argument("--name", default="filter_variants")
    args = ap.parse_args()
    setup_host_devices(args.devices)
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from jaxform import env
    from jaxform.safety import FilterParams, nmpc, shift, solve
    from jaxform.safety.reference import IpoptFilter

    def batched(fp):  # the gated solver compacts its exact solves across the batch
        return jax.jit(lambda x, a, q, w: nmpc.solve_batch(x, a, q, w, fp)[:3])

    # The shared problems: (x1, points, a_rl, warm), one step on from the drawn instances.
    base = FilterParams(solver="exact", iterations=6)
    ref = IpoptFilter(base)
    x0, pts, a_rl = (np.concatenate(z) for z in zip(*[instances(args.instances, seed=s) for s in args.seeds]))
    n = x0.shape[0]
    a_cold = batched(base)(x0, a_rl, pts, jnp.zeros((n, base.horizon, 2)))[0]
    x1 = np.asarray(jax.vmap(env.unicycle, (0, 0, None))(jnp.asarray(x0), a_cold[:, 0], base.dt))
    warm = jax.vmap(shift)(a_cold)
    t0 = time.perf_counter()
    colds = []
    for i in range(n):
        t1 = time.perf_counter()
        colds.append(ref.solve(x1[i], a_rl[i], pts[i]) + (time.perf_counter() - t1,))
    print(f"{n} problems, cold IPOPT {time.perf_counter() - t0:.0f} s", flush=True)

    shard = NamedSharding(Mesh(jax.devices(), ("b",)), PartitionSpec("b"))
    xb, pb, ab = instances(args.batch, seed=args.batch)
    records, timed = [], []
    for spec in args.variants:
        fp = filter_variant(spec)
        f = batched(fp)
        a, j, _ = f(x1, a_rl, pts, warm)
        out = [ref.compare(x1[i], a_rl[i], pts[i], a[i], j[i], cold=colds[i]) for i in range(n)]
        gaps = np.array([c.gap for c in out])
        r = {"variant": spec, "solver": fp.solver, "iterations": fp.iterations, "horizon": fp.horizon,
             "problems": n, "median_gap": float(np.median(gaps)), "p95_gap": float(np.percentile(gaps, 95)),
             "share_above_1e-2": float(np.mean(gaps > 1e-2)),
             "first_action_agree": float(np.mean([c.agree for c in out]))}
        if fp.solver == "exact":
            r.update(screened=fp.screened, screen=fp.screen, starts=fp.starts, newton=fp.newton,
                     cg_iterations=fp.cg_iterations)
        records.append(r)
        print(f"{spec:32s} median gap {r['median_gap']:8.1e}  p95 {r['p95_gap']:.1e}  "
              f">1e-2 {r['share_above_1e-2']:5.1%}  first action within 2% {r['first_action_agree']:.1%}", flush=True)
        wb = jax.vmap(shift)(f(xb, ab, pb, jnp.zeros((args.batch, fp.horizon, 2)))[0])
        inputs = jax.device_put((xb, ab, pb, wb), shard)
        jax.block_until_ready(f(*inputs))
        timed.append((r, f, inputs, []))
    if args.parts:
        fp = filter_variant(args.parts)
        assert fp.solver == "exact", "--parts times the exact solver's stages"

        stages = {
            "rank escape starts": lambda x, a, q, w: nmpc.screened_starts(w, a, x, q, fp),
            "screen": lambda x, a, q, w: jax.vmap(lambda z: nmpc.iterate(z, x, a, q, fp, fp.screen))(
                jnp.broadcast_to(w, (fp.screened,) + w.shape)),
            "remaining steps": lambda x, a, q, w: nmpc.iterate(w, x, a, q, fp, fp.iterations - fp.screen),
            "newton-cg": lambda x, a, q, w: nmpc.newton_cg(w, x, a, q, fp),
            "final cost and gradient": lambda x, a, q, w: jax.value_and_grad(nmpc.cost)(w, x, a, q, fp),
            "whole solve": lambda x, a, q, w: solve(x, a, q, w, fp)}
        wb = jax.vmap(shift)(batched(fp)(xb, ab, pb, jnp.zeros((args.batch, fp.horizon, 2)))[0])
        inputs = jax.device_put((xb, ab, pb, wb), shard)
        for part, g in stages.items():
            f = jax.jit(jax.vmap(g))
            jax.block_until_ready(f(*inputs))
            timed.append(({"variant": args.parts, "part": part}, f, inputs, []))
    for _ in range(args.reps):
        for r, f, inputs, ts in timed:
            t0 = time.perf_counter()
            jax.block_until_ready(f(*inputs))
            ts.append(time.perf_counter() - t0)
    for r, f, inputs, ts in timed:
        r.update(batch=args.batch, warm=True, us_per_solve=min(ts) / args.batch * 1e6,
                 us_per_solve_median=float(np.median(ts)) / args.batch * 1e6)
        print(f"{r['variant']:32s} {r.get('part', ''):24s} {r['us_per_solve']:6.1f} us per robot-solve "
              f"(median {r['us_per_solve_median']:.1f})")
    records += [r for r, *_ in timed if "part" in r]
    write_results(args.name, records, {"seeds": args.seeds, "instances_per_seed": args.instances})


if __name__ == "__main__":
    main()
