"""Time to the first training iteration: the initial state and the segment's compile, each in a fresh
process (nothing cached), with the initial state built as one compiled program (train.init_seeds)
against op by op (its peer, as before commit 2c845c7).

    python benchmarks/startup.py [--config configs/smoke.yaml] [--repeats 2]
    python benchmarks/startup.py --xla-quick [--config ...]   # the test suite's XLA settings against the default

Writes benchmarks/results/startup.json (startup_xla.json with --xla-quick: the compiled initial state, the
segment's compile and one segment's run, under XLA's default settings and under tests/conftest.py's quick ones).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from common import write_results  # noqa: E402

# Run in a child process: one measurement per interpreter, so that neither JAX's in-memory caches nor
# the op-by-op dispatch cache carry over from one way to the other.
CHILD = r"""
import json, sys, time
import jax
from jaxform import config, train
s = config.load(sys.argv[1])
t = time.perf_counter()
if sys.argv[2] == "compiled":
    ts = train.init_seeds(s)
else:
    keys = jax.random.split(jax.random.PRNGKey(s["train"].seed), s["train"].seeds)
    ts = jax.vmap(lambda k: train.init_state(k, s))(keys)
jax.block_until_ready(ts)
init_s = time.perf_counter() - t
t = time.perf_counter()
segment = train.make_segment(s).lower(ts).compile()
compile_s = time.perf_counter() - t
t = time.perf_counter()
jax.block_until_ready(segment(ts))
print(json.dumps({"init_s": init_s, "segment_compile_s": compile_s, "segment_run_s": time.perf_counter() - t}))
"""

# tests/conftest.py compiles the suite with these (LLVM unoptimised, the classic CPU emitters).
QUICK_XLA = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"


def measure(cfg: str, way: str, xla_flags: str = "") -> dict:
    env = {**os.environ, "XLA_FLAGS": " ".join([os.environ.get("XLA_FLAGS", ""), xla_flags]).strip()}
    out = subprocess.run([sys.executable, "-c", CHILD, cfg, way], capture_output=True, text=True, check=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/smoke.yaml")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--xla-quick", action="store_true", help="compare the test suite's XLA settings with the default")
    args = ap.parse_args()
    if args.xla_quick:
        return xla_quick(args)
    records = []
    for r in range(args.repeats):
        for way in ("compiled", "op_by_op"):
            m = measure(args.config, way)
            records.append({"config": args.config, "init": way, "repeat": r, **m})
            print(f"{way:9s} repeat {r}: initial state {m['init_s']:6.1f} s, segment compile {m['segment_compile_s']:6.1f} s")
    best = {w: min(x["init_s"] for x in records if x["init"] == w) for w in ("compiled", "op_by_op")}
    ratio = best["op_by_op"] / best["compiled"]
    print(f"initial state, best of {args.repeats}: compiled {best['compiled']:.1f} s, op by op {best['op_by_op']:.1f} s "
          f"({ratio:.1f}x)")
    write_results("startup", records, {"init_best_s": best, "op_by_op_over_compiled": ratio})
    return 0


def xla_quick(args) -> int:
    records = []
    for r in range(args.repeats):
        for name, flags in (("default", ""), ("quick", QUICK_XLA)):
            m = measure(args.config, "compiled", flags)
            records.append({"config": args.config, "xla": name, "xla_flags": flags, "repeat": r, **m})
            print(f"{name:7s} repeat {r}: initial state {m['init_s']:5.1f} s, segment compile {m['segment_compile_s']:5.1f} s, "
                  f"segment run {m['segment_run_s']:5.1f} s")
    best = {n: {k: min(x[k] for x in records if x["xla"] == n) for k in ("init_s", "segment_compile_s", "segment_run_s")}
            for n in ("default", "quick")}
    ratios = {k: best["default"][k] / best["quick"][k] for k in best["default"]}
    print(f"best of {args.repeats}, default / quick: initial state {ratios['init_s']:.1f}x, segment compile "
          f"{ratios['segment_compile_s']:.1f}x, segment run {ratios['segment_run_s']:.2f}x")
    write_results("startup_xla", records, {"best_s": best, "default_over_quick": ratios})
    return 0


if __name__ == "__main__":
    sys.exit(main())
