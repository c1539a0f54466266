"""Time to the first training iteration: the initial state and the segment's compile, each in a fresh
process (nothing cached), with the initial state built as one compiled program (train.init_seeds)
against op by op (its peer, as before commit 2c845c7).

    python benchmarks/startup.py [--config configs/smoke.yaml] [--repeats 2]

Writes benchmarks/results/startup.json.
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
train.make_segment(s).lower(ts).compile()
print(json.dumps({"init_s": init_s, "segment_compile_s": time.perf_counter() - t}))
"""


def measure(cfg: str, way: str) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, cfg, way], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/smoke.yaml")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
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


if __name__ == "__main__":
    sys.exit(main())
