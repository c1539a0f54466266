"""Training throughput over a device mesh: env-steps/s and updates/s at 1, 2, 4 devices (jaxform/parallel.py).

    python benchmarks/scaling.py [--devices 1 2 4] [--config configs/smoke.yaml] [--envs 64] [--iterations 200]

Each device count runs in its own process (the CPU device count is fixed when JAX starts; on CPU they are
XLA's forced host devices, --xla_force_host_platform_device_count). The program is the trainer's compiled
segment, `train.mesh=auto`: the environments and each update's minibatch split over the devices, the
learner replicated. On a 2-core CPU this measures the sharding's overhead, not a speedup: 2 devices
share 2 cores that 1 device already uses, 4 devices oversubscribe them. On an accelerator node
(benchmarks/gpu_checks.sh) the devices are real.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import setup_host_devices, write_results  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def worker(args) -> dict:
    """One device count, in this process: compile, one warm segment, then the best of `repeats` timed ones."""
    import jax

    from jaxform import config, train

    s = config.load(args.config, [f"train.envs={args.envs}", f"train.iterations={args.iterations}",
                                  f"train.segment={args.iterations}", "train.warmup=0", "train.mesh=auto"])
    tc = s["train"]
    mesh, shardings = train.state_layout(s)
    seg = train.make_segment(s, mesh, shardings)
    t0 = time.perf_counter()
    ts = train.init_seeds(s, shardings)
    ts, _ = seg(ts)
    jax.block_until_ready(ts)
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        ts, _ = seg(ts)
        jax.block_until_ready(ts)
        times.append(time.perf_counter() - t0)
    best = min(times)
    its = tc.iterations * tc.seeds
    return {"devices": jax.device_count(), "mesh": "x".join(map(str, mesh.devices.shape)), "envs": tc.envs,
            "seeds": tc.seeds, "batch_size": s["agent"].batch_size, "iterations": tc.iterations,
            "env_steps_per_s": its * tc.envs / best, "updates_per_s": its * tc.updates_per_iteration / best,
            "median_segment_s": sorted(times)[len(times) // 2], "best_segment_s": best,
            "first_segment_s_with_compile": compile_s, "platform": jax.devices()[0].platform,
            "device_kind": jax.devices()[0].device_kind}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4], help="device counts (default 1 2 4)")
    ap.add_argument("--config", default=os.path.join(ROOT, "configs", "smoke.yaml"), help="default configs/smoke.yaml")
    ap.add_argument("--envs", type=int, default=64, help="environments per seed (default 64)")
    ap.add_argument("--iterations", type=int, default=200, help="iterations per timed segment (default 200)")
    ap.add_argument("--repeats", type=int, default=3, help="timed segments per device count (default 3)")
    ap.add_argument("--name", default="scaling", help="results file benchmarks/results/NAME.json (default scaling)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print("RESULT " + json.dumps(worker(args)))
        return
    records = []
    accel = subprocess.run([sys.executable, "-c", "import jax; print(jax.default_backend())"],
                           capture_output=True, text=True).stdout.strip()
    for d in args.devices:
        env = dict(os.environ)
        cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--config", args.config, "--envs", str(args.envs),
               "--iterations", str(args.iterations), "--repeats", str(args.repeats)]
        if accel == "cpu":
            os.environ.pop("XLA_FLAGS", None)
            setup_host_devices(d)
            env["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "")
        else:  # an accelerator node: the first d of its devices
            env["CUDA_VISIBLE_DEVICES"] = ",".join(map(str, range(d)))
        out = subprocess.run(cmd, env=env, capture_output=True, text=True)
        line = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")]
        if out.returncode or not line:
            print(f"{d} devices: failed\n{out.stderr[-2000:]}")
            continue
        r = json.loads(line[0][7:])
        if r["devices"] != d:
            print(f"{d} devices asked, {r['devices']} found: skipped")
            continue
        records.append(r)
    base = next((r for r in records if r["devices"] == 1), None)
    for r in records:
        if base:
            r["env_steps_ratio_vs_1"] = r["env_steps_per_s"] / base["env_steps_per_s"]
        print(f"{r['devices']} devices ({r['mesh']}, {r['device_kind']}): {r['env_steps_per_s']:,.0f} env-steps/s, "
              f"{r['updates_per_s']:,.1f} updates/s, x{r.get('env_steps_ratio_vs_1', float('nan')):.2f} vs 1 device; "
              f"first segment with compile {r['first_segment_s_with_compile']:.1f} s")
    write_results(args.name, records, {"config": os.path.relpath(args.config, ROOT),
                                       "note": "forced host devices share the machine's cores on CPU: overhead, not speedup"})


if __name__ == "__main__":
    main()
