"""The safety filter's generated C (jaxform.safety.codegen, what `python -m jaxform.export` writes)
against the JAX filter, on inputs met in closed loop among three cylinders.

    python benchmarks/c_filter.py [--iterations 10 20] [--cflags -O2] [--envs 24] [--steps 45]

For each K (the paper configs use 10, the default is 20), certified mode: the C's build time and size,
its time per robot-solve called one robot at a time through ctypes (median, p95, max: a robot's control
loop solves one problem per step), and its distance from the JAX filter in float32 (what trains) on the
same inputs: the applied action's max-abs difference (median, p95, max) and the share of equal fallbacks.
"""

from __future__ import annotations

import argparse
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
    args = ap.parse_args()
    import jax
    import numpy as np

    from jaxform import env
    from jaxform.safety import FilterParams, codegen
    from jaxform.safety.closed_loop import filter_inputs

    p = env.EnvParams(n_static_min=3, n_static_max=3, max_steps=200)
    records = []
    for k in args.iterations:
        fp = FilterParams(mode="certified", iterations=k, evade=False)  # the C filter has no evasion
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
    print("results:", write_results("c_filter", records))


if __name__ == "__main__":
    main()
