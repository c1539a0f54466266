"""The safety filter's accuracy on the problems it meets in closed loop, against IPOPT.

`benchmarks/filter.py` scores the solvers on drawn instances with all three points (both neighbours
and the obstacle point) 0.2-1.2 m from the robot: a deliberately hard set. This script asks what the
tail costs in use: it runs a trained policy with the filter in its own closed loop (each solver
warm-starts from its own previous solution, as in training), records every robot's filter problem,
and compares the solver's cost with IPOPT's (the better of a cold start and one from the solver's
solution) on a sample of them:
- "all": problems drawn uniformly from the closed-loop steps;
- "engaged": problems where some point is within 0.5 m, the ones where the filter matters;
- "clear": the others (what a solver gated on "a point within 0.5 m" leaves to its cheap stage).

    python benchmarks/filter_closed_loop.py --run runs/repro/ours_q_stage2
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import filter_variant, setup_host_devices, write_results  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", default="runs/repro/ours_q_stage2", help="trained run whose policy proposes the actions")
    ap.add_argument("--solvers", nargs="+", default=["fast:10", "fast:20", "exact:6", "gated:6"],
                    help="SOLVER:K[:KEY=VALUE...], e.g. fast:10:step=0.8 (numeric filter keys)")
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--sample", type=int, default=200, help="problems compared with IPOPT per set")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--name", default="filter_closed_loop")
    ap.add_argument("--save", default="", help="write this many uniformly drawn problems of the first solver "
                    "to tests/data/closed_loop_problems.npz (x0, points, a_rl, warm): the test fixture", type=str)
    args = ap.parse_args()
    setup_host_devices(1)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxform import env
    from jaxform.evaluate import policy_and_sections
    from jaxform.safety import nmpc
    from jaxform.safety.reference import IpoptFilter
    from jaxform.safety.shield import perceived_points

    act, sections, _ = policy_and_sections(args.run)
    p = sections["env"]
    records = []
    for spec in args.solvers:
        fp = filter_variant(spec, sections["filter"].replace(mode="paper"))
        solver, k = fp.solver, fp.iterations
        kw = {e.split("=")[0]: getattr(fp, e.split("=")[0]) for e in spec.split(":")[2:]}  # the spec's own keys

        def episodes(key):
            # All episodes step together, so the gated solver compacts across them as in training.
            e, n = args.episodes, p.n_robots
            k0, k1 = jax.random.split(key)
            obs, s = jax.vmap(env.reset, (0, None))(jax.random.split(k0, e), p)

            def body(c, kk):
                obs, s, warm, active = c
                a_rl = jax.vmap(act)(obs)  # (E, N, 2)
                nbrs, obstacle = jax.vmap(lambda o, x: perceived_points(o, x, p))(obs, s.pose)
                points = jnp.concatenate([nbrs, obstacle[:, :, None]], 2)  # (E, N, 3, 2)
                flat = lambda v: v.reshape((e * n,) + v.shape[2:])  # noqa: E731
                a, j, _, lanes = nmpc.solve_batch(flat(s.pose), flat(a_rl), flat(points), flat(warm), fp)
                a = a.reshape((e, n) + a.shape[1:])
                problem = {"x0": s.pose, "points": points, "a_rl": a_rl, "warm": warm, "a": a,
                           "cost": j.reshape(e, n), "active": jnp.broadcast_to(active[:, None], (e, n)),
                           "exact": lanes["exact"].reshape(e, n), "overflow": lanes["overflow"].reshape(e, n)}
                obs, s, _, term, trunc, _ = jax.vmap(env.step, (0, 0, 0, None, 0))(
                    jax.random.split(kk, e), s, a[:, :, 0], p, a_rl)
                return (obs, s, jax.vmap(jax.vmap(nmpc.shift))(a), active & ~(term | trunc)), problem

            warm = jnp.zeros((e, n, fp.horizon, 2))
            return jax.lax.scan(body, (obs, s, warm, jnp.ones(e, bool)), jax.random.split(k1, args.steps))[1]

        t0 = time.perf_counter()
        rec = jax.jit(episodes)(jax.random.PRNGKey(args.seed))
        rec = {key: np.asarray(v).reshape((-1,) + v.shape[3:]) for key, v in rec.items()}  # (steps * E * N, ...)
        loop_s = time.perf_counter() - t0
        live = rec["active"]
        dmin = np.min(np.linalg.norm(rec["points"] - rec["x0"][:, None, :2], axis=-1), -1)
        near = {f"share_within_{g}": float(np.mean(dmin[live] < g)) for g in (0.5, 0.6, 0.7, 0.8)}
        print(f"{spec}: share of problems with a point within 0.5 / 0.6 / 0.7 / 0.8 m: "
              + " / ".join(f"{v:.1%}" for v in near.values())
              + f"; exact lane {np.mean(rec['exact'][live]):.1%}, overflow {np.mean(rec['overflow'][live]):.2%}", flush=True)
        rng = np.random.default_rng(args.seed)
        if args.save and spec == args.solvers[0]:
            pick = rng.choice(np.flatnonzero(live), int(args.save), replace=False)
            path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "data", "closed_loop_problems.npz")
            os.makedirs(os.path.dirname(path), exist_ok=True)
            np.savez_compressed(path, **{k: rec[k][pick] for k in ("x0", "points", "a_rl", "warm")},
                                solver=spec, run=args.run, seed=args.seed)
            print(f"saved {pick.size} problems of {spec} to {os.path.normpath(path)}")
        ref = IpoptFilter(fp)
        for name, mask in [("all", live), ("engaged", live & (dmin < 0.5)), ("clear", live & (dmin >= 0.5))]:
            idx = np.flatnonzero(mask)
            idx = rng.choice(idx, min(args.sample, idx.size), replace=False)
            out = [ref.compare(rec["x0"][i], rec["a_rl"][i], rec["points"][i], rec["a"][i], rec["cost"][i]) for i in idx]
            gaps, agree = np.array([c.gap for c in out]), [c.agree for c in out]
            r = {"solver": solver, "iterations": int(k), **kw, "horizon": fp.horizon, "set": name,
                 "share_of_problems": float(mask.sum() / live.sum()), "problems": int(idx.size),
                 "median_gap": float(np.median(gaps)), "p95_gap": float(np.percentile(gaps, 95)),
                 "share_above_1e-2": float(np.mean(gaps > 1e-2)), "first_action_agree": float(np.mean(agree)),
                 "closed_loop_problems": int(live.sum()), "closed_loop_s": loop_s,
                 "exact_lane_share": float(np.mean(rec["exact"][live])),
                 "overflow_share": float(np.mean(rec["overflow"][live])), **near}
            records.append(r)
            print(f"{spec:18s} {name:8s} ({r['share_of_problems']:6.1%} of {live.sum()} problems): "
                  f"median gap {r['median_gap']:.1e}  p95 {r['p95_gap']:.1e}  >1e-2 {r['share_above_1e-2']:.1%}  "
                  f"first action within 2% {r['first_action_agree']:.1%}", flush=True)
    write_results(args.name, records, {"run": args.run, "episodes": args.episodes, "steps": args.steps})


if __name__ == "__main__":
    main()
