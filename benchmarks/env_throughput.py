"""Environment steps/s and robot-steps/s with random actions (no safety filter).

    python benchmarks/env_throughput.py [--steps 100] [--batches 1 64 1024 4096] [--devices 2] [--compare]
                                        [--reset-ratio 16]

Each measurement scans `--steps` vmapped env steps inside one jitted call; compile time is
reported separately. Each scenario runs twice: with `env.step`'s per-environment auto-reset
(`reset: "per-env"`: every environment computes a reset at every step, a select under vmap) and
with `jaxform.env.vec.optimistic_step` (`reset: "optimistic 1/R"`: B/R resets per step, shared by
the environments that ended). With --devices K the environment batch is sharded over K CPU devices
(one per core): the same program, only its inputs placed differently. --compare also runs
JaxMARL's MPE simple_spread (no lidar) in the same process, if installed, and prints the ratio;
use it with --devices 1 so that both sides run unsharded:

    python benchmarks/env_throughput.py --compare --devices 1 --batches 1024 4096 --name env_throughput_vs_mpe
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import best_time, setup_host_devices, write_results  # noqa: E402

SCENARIOS = {
    "stage1": dict(n_robots=3),
    "stage2": dict(n_robots=3, n_static_min=3, n_static_max=3),  # walls + 3 cylinders, 40 rays
}


def measure(step_batch, init, batch, steps, repeats):
    import jax
    import jax.numpy as jnp

    def run(key, carry):
        def body(carry, k):
            carry, out = step_batch(k, carry)
            return carry, out
        carry, outs = jax.lax.scan(body, carry, jax.random.split(key, steps))
        return carry, jnp.sum(outs)

    calls = [(jax.random.PRNGKey(1 + r), init) for r in range(repeats + 1)]
    compile_s, best = best_time(jax.jit(run), *calls, repeats=repeats)
    return compile_s, batch * steps / best


def bench_jaxform(name, batch, steps, repeats, sharding, reset_ratio=None, scenario=None):
    """Random actions in `batch` environments of SCENARIOS[name] (or of the EnvParams keys `scenario`)."""
    import jax
    import jax.numpy as jnp
    from jaxform import env
    from jaxform.env.vec import optimistic_step

    p = env.check_env_params(env.EnvParams(**(SCENARIOS[name] if scenario is None else scenario)))
    n = p.n_robots
    lo, hi = env.action_bounds(p)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    obs, state = jax.jit(jax.vmap(env.reset, (0, None)), static_argnums=1)(keys, p)
    if sharding is not None and batch % len(jax.devices()) == 0:
        obs, state = jax.device_put((obs, state), sharding)

    def step_batch(key, carry):
        obs, state = carry
        k_a, k_s = jax.random.split(key)
        action = jax.random.uniform(k_a, (batch, n, 2), minval=lo, maxval=hi)
        if reset_ratio is None:
            obs, state, reward, term, trunc, info = jax.vmap(env.step, (0, 0, 0, None))(
                jax.random.split(k_s, batch), state, action, p)
        else:
            obs, state, reward, term, trunc, info = optimistic_step(k_s, state, action, p, reset_ratio)
        # Consume obs and reward so nothing is dead code.
        return (obs, state), jnp.sum(reward) + jnp.sum(obs[..., 0])

    compile_s, eps = measure(step_batch, (obs, state), batch, steps, repeats)
    return {"scenario": name, "batch": batch, "robots": n, "env_steps_per_s": eps, "robot_steps_per_s": eps * n,
            "reset": "per-env" if reset_ratio is None else f"optimistic 1/{reset_ratio}",
            "compile_s": compile_s, "steps": steps, "devices": len(jax.devices()) if sharding else 1}


def bench_mpe(batch, steps, repeats):
    import jax
    import jax.numpy as jnp
    from jaxmarl import make  # optional peer

    e = make("MPE_simple_spread_v3")
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    obs, state = jax.vmap(e.reset)(keys)
    n = e.num_agents

    def step_batch(key, carry):
        obs, state = carry
        k_a, k_s = jax.random.split(key)
        acts = {a: jax.vmap(e.action_space(a).sample)(jax.random.split(jax.random.fold_in(k_a, i), batch))
                for i, a in enumerate(e.agents)}
        obs, state, rew, dones, info = jax.vmap(e.step)(jax.random.split(k_s, batch), state, acts)
        return (obs, state), sum(jnp.sum(r) for r in rew.values())

    compile_s, eps = measure(step_batch, (obs, state), batch, steps, repeats)
    return {"scenario": "jaxmarl_mpe_simple_spread", "batch": batch, "robots": n, "env_steps_per_s": eps,
            "robot_steps_per_s": eps * n, "compile_s": compile_s, "steps": steps, "devices": 1}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 4096])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--devices", type=int, default=os.cpu_count(), help="CPU devices to shard the batch over")
    ap.add_argument("--compare", action="store_true", help="also run JaxMARL MPE simple_spread, if installed")
    ap.add_argument("--reset-ratio", type=int, default=16, help="environments per shared reset (optimistic rows)")
    ap.add_argument("--name", default="env_throughput", help="results file benchmarks/results/NAME.json")
    args = ap.parse_args()
    setup_host_devices(args.devices)
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    sharding = NamedSharding(Mesh(jax.devices(), ("batch",)), PartitionSpec("batch")) if args.devices > 1 else None
    records, extra = [], {}
    for name in SCENARIOS:
        for ratio in (None, args.reset_ratio):
            for b in args.batches:
                if ratio is not None and b % (ratio * (args.devices if sharding else 1)):
                    continue  # the shared resets need B/R whole (per device)
                r = bench_jaxform(name, b, args.steps, args.repeats, sharding, ratio)
                records.append(r)
                print(f"{name:8s} batch {b:5d} {r['reset']:>15s}: {r['env_steps_per_s']:12,.0f} env-steps/s "
                      f"{r['robot_steps_per_s']:12,.0f} robot-steps/s  (compile {r['compile_s']:.1f} s, "
                      f"{r['devices']} device(s))")
    if args.compare:
        try:
            import jaxmarl  # noqa: F401
        except ImportError:
            print("--compare: jaxmarl is not installed; skipping the MPE peer")
        else:
            extra["jaxmarl"] = getattr(jaxmarl, "__version__", "unknown")
            for b in args.batches:
                r = bench_mpe(b, args.steps, args.repeats)
                records.append(r)
                # MPE auto-resets every environment at every step too, so the like-for-like ratio is
                # against the per-env rows; the optimistic one is given beside it.
                for reset, field in (("per-env", "ratio_stage2_over_mpe"), (f"optimistic 1/{args.reset_ratio}",
                                                                            "ratio_stage2_optimistic_over_mpe")):
                    ours = [x for x in records if x["scenario"] == "stage2" and x["batch"] == b and x["reset"] == reset]
                    if ours:
                        r[field] = ours[0]["robot_steps_per_s"] / r["robot_steps_per_s"]
                print(f"MPE simple_spread batch {b:5d}: {r['robot_steps_per_s']:12,.0f} robot-steps/s; "
                      f"jaxform stage 2 / MPE = {r.get('ratio_stage2_over_mpe', float('nan')):.2f} (per-env reset), "
                      f"{r.get('ratio_stage2_optimistic_over_mpe', float('nan')):.2f} (optimistic)")
    write_results(args.name, records, extra)


if __name__ == "__main__":
    main()
