"""The evasion layer (safety/evade.py) on a trained agent: moving obstacles, static ones, and obstacles
faster than the layer assumes.

    python benchmarks/evade.py [--run pretrained/recipe] [--checkpoint ITER] [--episodes 1000]
                               [--agent-seeds 0 1 2] [--cases dynamic static fast chase] [--name evade]
                               [--set filter.KEY=VALUE ...]

Each case runs the agent through the certified filter without and with `filter.evade`, on the same
trials (more_obstacles' 3 and 4 dynamic rows; goal_obstacles' static cylinders, where a moving-return
false alarm would cost success; the 4 dynamic row with obstacles at up to 1.2 m/s, beyond the assumed
0.3 m/s and faster than the robots; the same row with obstacles that chase the nearest robot (env.dynamic_chase)
at up to 0.3 m/s, within the assumed speed, and at 1.2 m/s, beyond it). Collisions are counted at rest (the robots that collided stood:
passive) and moving; `finite` says every applied action was finite and within the robot's bounds.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import write_results  # noqa: E402

KEYS = ("success", "collision", "collision_passive", "collision_active", "timeout", "stuck",
        "final_formation_error_m", "time_s")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", default="pretrained/recipe")
    ap.add_argument("--checkpoint", type=int, default=None, help="default: as evaluate's (the latest full checkpoint, else the one saved)")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--agent-seeds", type=int, nargs="+", default=[0], help="trained seeds to evaluate (mean and sd over them)")
    ap.add_argument("--cases", nargs="+", default=["dynamic", "static", "fast", "chase"],
                    choices=["dynamic", "static", "fast", "chase"])
    ap.add_argument("--name", default="evade", help="benchmarks/results/NAME.json")
    ap.add_argument("--set", action="append", default=[], metavar="filter.KEY=VALUE",
                    help="an override of the run's filter section (the evasion's constants), recorded in the file")
    args = ap.parse_args()
    from jaxform import config as cfg_mod

    try:
        for text in args.set:
            if cfg_mod.parse_override(text)[0] != "filter":
                raise cfg_mod.ConfigError(text.split("=")[0], "only the filter section may be set here")
        from jaxform.checkpoint import load_sections
        sections = cfg_mod.load_dict(cfg_mod.to_dict(load_sections(args.run)), args.set)
    except (FileNotFoundError, cfg_mod.ConfigError) as e:
        sys.exit(f"error: {e}")
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxform.episodes import case_records, closed_loop_step, episode_keys, episode_start, summarise
    from jaxform.evaluate import policy_and_sections
    from jaxform.protocols import cases

    p, base = sections["env"], sections["filter"].replace(mode="certified")
    stuck_ends = sections["train"].eval_stuck_ends  # tests end as the paper's (protocols.cases)
    more = cases("more_obstacles", p, args.episodes, 500, stuck_ends)
    # (case index for the trials' keys, case, label, check every action): each adversary is the 4-dynamic
    # case (more[-1]: the same trials) with its obstacles' motion changed
    picks = [(i, c, c.label, False) for i, c in enumerate(more) if "dynamic" in c.label] if "dynamic" in args.cases else []
    if "static" in args.cases:
        picks.append((0, cases("goal_obstacles", p, args.episodes, 500, stuck_ends)[0], "static cylinders", False))

    def adversary(label, **obstacles):
        case = dataclasses.replace(more[-1], params=more[-1].params.replace(**obstacles))
        return len(more) - 1, case, label, True

    if "fast" in args.cases:
        picks.append(adversary("4 dynamic at 1.2 m/s", dynamic_speed_max=1.2))
    if "chase" in args.cases:
        picks += [adversary(f"4 dynamic chasing at {s} m/s", dynamic_speed_max=s, dynamic_chase=True) for s in (0.3, 1.2)]

    def actions_ok(case, fp, n=64):  # every applied action finite and within bounds, over n episodes
        step = closed_loop_step(act, case.params, fp)

        def one(key):
            carry, k = episode_start(key, case.params, fp)
            return jax.lax.scan(step, carry, jax.random.split(k, 300))[1]["action"]

        a = jax.jit(jax.vmap(one))(episode_keys(0, 99, n))
        return bool(jnp.all(jnp.isfinite(a)) & jnp.all(a[..., 0] >= fp.v_min - 1e-6) & jnp.all(a[..., 0] <= fp.v_max + 1e-6)
                    & jnp.all(jnp.abs(a[..., 1]) <= fp.w_max + 1e-6))

    records = []
    for seed in args.agent_seeds:
        act, _, _ = policy_and_sections(args.run, None, args.set, args.checkpoint, seed)
        for i, case, label, adversarial in picks:
            for evade in (False, True):
                fp = base.replace(evade=evade)
                t0 = time.perf_counter()
                row = summarise(case, case_records(act, case, fp, 0, i))
                rec = {"case": label, "agent_seed": seed, "evade": evade, "episodes": case.episodes,
                       **{k: round(row[k], 4) for k in KEYS}, "finite": actions_ok(case, fp) if adversarial else None,
                       "wall_s": round(time.perf_counter() - t0, 1)}
                records.append(rec)
                print(rec, flush=True)
    summary = []
    for _, _, label, _ in picks:
        for evade in (False, True):
            rs = [r for r in records if r["case"] == label and r["evade"] == evade]
            summary.append({"case": label, "evade": evade, "seeds": len(rs),
                            **{f"{k}_mean": round(float(np.mean([r[k] for r in rs])), 4) for k in ("success", "collision", "stuck")},
                            **{f"{k}_sd": round(float(np.std([r[k] for r in rs])), 4) for k in ("success", "collision")}})
            print(summary[-1])
    path = write_results(args.name, records, {"summary": summary, "agent": args.run, "checkpoint": args.checkpoint, "overrides": args.set,
                                            "filter": {k: getattr(base, k) for k in ("solver", "iterations", "newton",
                                                       "horizon", "track_steps", "track_threshold", "obstacle_speed",
                                                       "evade_horizon", "evade_turn_speed")}})
    print("wrote", path)


if __name__ == "__main__":
    main()
