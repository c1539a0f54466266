"""The safety filter's generated C (jaxform.safety.codegen, what `python -m jaxform.export` writes)
against the JAX filter, on inputs met in closed loop among three cylinders.

    python benchmarks/c_filter.py [--iterations 10 20] [--cflags -O2] [--envs 24] [--steps 45] [--evade-envs 48]

For each K (the paper configs use 10, the default is 20), certified mode: the C's build time and size,
its time per robot-solve called one robot at a time through ctypes (median, p95, max: a robot's control
loop solves one problem per step), and its distance from the JAX filter in float32 (what trains) on the
same inputs: the applied action's max-abs difference (median, p95, max) and the share of equal fallbacks.

Then the deployed filter as a robot runs it, `safety_filter.SafetyFilter` (jaxform/deploy_filter.py:
the C, the evasion in numpy, the C check), with and without filter.evade, on the heuristic
goal-seeker's closed loop among 4 moving obstacles (60 steps, each robot's memory carried): time per
robot-step (median, p95, max), and against the JAX certified filter with the evasion on the same
sequence, the share of robot-steps whose action differs by > 1e-3 and whose evading flag differs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import write_results  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--iterations", type=int, nargs="+", default=[10, 20])
    ap.add_argument("--cflags", default="-O2")
    ap.add_argument("--envs", type=int, default=24)
    ap.add_argument("--steps", type=int, default=45)
    ap.add_argument("--evade-envs", type=int, default=48, help="episodes among moving obstacles for the deployed filter")
    args = ap.parse_args()
    import jax
    import numpy as np

    from jaxform import env
    from jaxform.safety import FilterParams, codegen
    from jaxform.safety.closed_loop import filter_inputs

    p = env.EnvParams(n_static_min=3, n_static_max=3, max_steps=200)
    records = []
    for k in args.iterations:
        fp = FilterParams(mode="certified", iterations=k, evade=False)  # the check alone: the evasion is below
        d = filter_inputs(jax.random.PRNGKey(7), p, fp, args.envs, args.steps)
        with tempfile.TemporaryDirectory() as out:
            codegen.write_c(fp, p.n_rays, out)
            t0 = time.perf_counter()
            subprocess.run(["make", "-s", "-C", out, f"CFLAGS={args.cflags}"], check=True)
            build_s = time.perf_counter() - t0
            size = os.path.getsize(os.path.join(out, "jaxform_filter_casadi.c"))
            fn = codegen.load_c(os.path.join(out, "libjaxform_filter.so"))
        m = len(d["x0"])
        a, warm, fallback, secs = np.zeros((m, 2)), d["warm"].copy(), np.zeros(m), np.zeros(m)
        for i in range(m):
            ins = [np.ascontiguousarray(d[key][i]) for key in ("x0", "a_rl", "points", "ranges")]
            call = codegen.c_args(*ins, warm[i], a[i])
            t0 = time.perf_counter()  # the call alone, as a robot's loop with its buffers prepared
            fallback[i] = fn(*call)
            secs[i] = time.perf_counter() - t0
        gap = np.abs(a - d["a_safe"]).max(-1)
        us = secs * 1e6
        rec = {"iterations": k, "horizon": fp.horizon, "mode": fp.mode, "instances": m, "cflags": args.cflags,
               "build_s": build_s, "c_bytes": size, "changed_share": float(d["changed"].mean()),
               "us_per_solve_median": float(np.median(us)), "us_per_solve_p95": float(np.percentile(us, 95)),
               "us_per_solve_max": float(us.max()), "gap_median": float(np.median(gap)),
               "gap_p95": float(np.percentile(gap, 95)), "gap_max": float(gap.max()),
               "fallback_agree": float(np.mean(fallback == d["fallback"][:, 0]))}
        records.append(rec)
        print(f"K={k}: build {build_s:.1f} s ({size / 1e3:.0f} kB of C), {rec['us_per_solve_median']:.1f} us per solve "
              f"(p95 {rec['us_per_solve_p95']:.1f}, max {rec['us_per_solve_max']:.0f}); vs float32 JAX on {m} "
              f"robot-steps ({rec['changed_share']:.0%} changed): gap median {rec['gap_median']:.1e}, "
              f"p95 {rec['gap_p95']:.1e}, max {rec['gap_max']:.1e}; same fallback {rec['fallback_agree']:.1%}")
    records += deployed_evasion(args, p)
    print("results:", write_results("c_filter", records))


def deployed_evasion(args, p0) -> list:
    import numpy as np

    from jaxform import deploy_filter
    from jaxform.episodes import episode_keys, robot_steps
    from jaxform.export import filter_json
    from jaxform.protocols import cases
    from jaxform.rollout import heuristic_policy
    from jaxform.safety import FilterParams, codegen

    k, steps = args.iterations[0], 60
    fp = FilterParams(mode="certified", iterations=k)
    case = [c for c in cases("more_obstacles", p0, args.evade_envs, steps) if c.label == "4 dynamic"][0]
    p = case.params
    d = robot_steps(heuristic_policy(p), p, fp, episode_keys(0, 5, args.evade_envs), steps)
    pose, points, a_rl, scan, want, evading = (d[key] for key in ("pose", "points", "a_rl", "scan", "a_safe", "evading"))
    records = []
    for evade in (False, True):
        with tempfile.TemporaryDirectory() as out:
            c_fp = fp.replace(evade=evade)
            codegen.write_c(c_fp, p.n_rays, os.path.join(out, "filter"))
            subprocess.run(["make", "-s", "-C", os.path.join(out, "filter"), f"CFLAGS={args.cflags}"], check=True)
            with open(os.path.join(out, "filter", "filter.json"), "w") as f:
                json.dump(filter_json(c_fp, p), f)
            m = pose.shape[1]
            sf = deploy_filter.SafetyFilter(out, n_robots=m)
            a, ev, us = np.zeros((steps, m, 2)), np.zeros((steps, m), bool), np.zeros((steps, m))
            for t in range(steps):
                for i in range(m):
                    t0 = time.perf_counter()
                    a[t, i] = sf(i, pose[t, i], points[t, i], a_rl[t, i], scan[t, i])[0]
                    us[t, i] = (time.perf_counter() - t0) * 1e6
                    ev[t, i] = sf.evading[i] if evade else False
        rec = {"deployed": "safety_filter.py", "evade": evade, "iterations": k, "robot_steps": int(us.size),
               "us_per_step_median": float(np.median(us)), "us_per_step_p95": float(np.percentile(us, 95)),
               "us_per_step_max": float(us.max()), "evading_share_jax": float(evading.mean())}
        if evade:
            rec |= {"action_differs_share": float(np.mean(np.abs(a - want).max(-1) > 1e-3)),
                    "evading_differs_share": float(np.mean(ev != evading))}
        records.append(rec)
        print(f"deployed filter, evade {evade}: {rec['us_per_step_median']:.0f} us per robot-step (p95 "
              f"{rec['us_per_step_p95']:.0f}, max {rec['us_per_step_max']:.0f}) over {us.size} robot-steps"
              + (f"; against JAX (evading on {evading.mean():.1%}): actions differ on {rec['action_differs_share']:.2%}, "
                 f"evading flags on {rec['evading_differs_share']:.2%}" if evade else ""))
    return records


if __name__ == "__main__":
    main()
