"""filter.prediction oracle and scan against the paper's fixed points: closed-loop hits and the filter's cost.

    python benchmarks/dodge.py [--part closed_loop cost tracker tracker_rays] [--envs 128] [--steps 300] [--batch 1024]
                               [--predictions NAME ...] [--robots 3 5 8] [--proposals still random adversarial]
                               [--suffix S]

Writes benchmarks/results/dodge_closed_loop.json, dodge_cost.json, dodge_tracker.json and dodge_tracker_rays.json
(dodge_PART_S.json with --suffix S). --predictions: the columns of closed_loop and cost (PREDICTIONS; the
first is the one the ratios divide by).

- Closed loop among 3-4 dynamic obstacles (0.3 m/s, they do not yield), N = 3, 5, 8, proposals
  still (every robot waits), random and adversarial (full speed at the nearest obstacle), each through
  the certified check without the dodge and with it, on the oracle's and on the tracker's velocities,
  and on every moving return's (filter.dodge_rays, held 3 s), the oracle's and the tracker's (over
  k = 10 steps) (docs/safety.md), on the same episodes (same keys).
  Counts collisions by kind and those of a moving robot (passive safety: expected 0 in both).
- The env + filter step's time per robot (stage 2 with 3-4 dynamic obstacles, random actions, the
  paper's filter and the certified one, the paper configs' fast K = 10 and the gated K = 6), without and
  with each prediction: all compiled first, then timed in turn (--rounds times, best of each), so the
  ratios, the predictions' overheads, do not depend on which ran first.
- The tracker (prediction: scan) against the oracle, over its settings (track_steps k, track_deadband):
  random actions in random scenes, 32 environments x 150 steps each; among static obstacles (8
  cylinders; 8 mixing cylinders, boxes and walls) the share of near returns (< 1 m) read as
  approaching, and among 4 dynamic obstacles the share of approaching ones (> 0.1 m/s along the ray,
  < 1 m) detected, and the median error of the approach speed.
- The tracker's velocity of every return (dodge_rays, `tracker.ray_velocities`) against the oracle's, for
  k = 5, 10, 15: random actions through the certified check among 8 static obstacles of every kind and 4
  dynamic ones, 32 environments x 150 steps; the share of returns within 1.5 m on bodies coming closer
  (> 0.1 m/s towards the robot) that get a velocity, the median error of those velocities, and the share
  of returns on still bodies that get one, in all and within 1.5 m.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import (BOUNCE, BOX, HOLD, ORACLE_RAYS_3S, SCAN_RAYS_3S, TURNS, TURNS_ALL, filter_variant,  # noqa: E402
                    write_results)

DYNAMIC = dict(n_dynamic_min=3, n_dynamic_max=4, dynamic_speed_max=0.3)
# The filter's prediction settings compared; *_rays: the dodge on every moving return, over 3 s
WALLS = {**BOX, **TURNS}  # kept off the walls, with turns in place before driving away
PREDICTIONS = {"none": {}, "oracle": dict(prediction="oracle"), "scan": dict(prediction="scan"),
               "oracle_rays": ORACLE_RAYS_3S, "scan_rays": SCAN_RAYS_3S,
               "oracle_rays_box_turns": {**ORACLE_RAYS_3S, **WALLS},
               "scan_rays_box_turns": {**SCAN_RAYS_3S, **WALLS},
               # each flag alone, and turns of every length
               "oracle_rays_box": {**ORACLE_RAYS_3S, **BOX},
               "oracle_rays_turns": {**ORACLE_RAYS_3S, **TURNS},
               "oracle_rays_box_turns_all": {**ORACLE_RAYS_3S, **BOX, **TURNS_ALL},
               "scan_rays_box_turns_all": {**SCAN_RAYS_3S, **BOX, **TURNS_ALL},
               # and the moving points predicted turning back off the arena's walls (filter.dodge_bounce)
               "oracle_rays_box_turns_bounce": {**ORACLE_RAYS_3S, **WALLS, **BOUNCE},
               "scan_rays_box_turns_bounce": {**SCAN_RAYS_3S, **WALLS, **BOUNCE},
               # and each dodge held on for 0.5 s after its trigger (filter.dodge_hold)
               "oracle_rays_box_turns_hold": {**ORACLE_RAYS_3S, **WALLS, **HOLD},
               "scan_rays_box_turns_hold": {**SCAN_RAYS_3S, **WALLS, **HOLD}}
PROPOSALS = ("still", "random", "adversarial")  # closed_loop's (jaxform.safety.closed_loop.proposals)
DEFAULT_PREDICTIONS = ("none", "oracle", "scan", "oracle_rays", "scan_rays")


def closed_loop(args):
    import jax
    import numpy as np

    from jaxform import env
    from jaxform.safety import FilterParams
    from jaxform.safety.closed_loop import run

    records = []
    go = jax.jit(run, static_argnums=(1, 2, 3, 4, 5))
    for n in args.robots:
        # stuck_ends off: a waiting robot is not taken out of the world before something reaches it
        p = env.check_env_params(env.EnvParams(n_robots=n, max_steps=args.steps, stuck_ends=False, **DYNAMIC))
        for kind in args.proposals:
            row = {"robots": n, "proposals": kind}
            for pred in args.predictions:
                out = go(jax.random.PRNGKey(n), p, FilterParams(mode="certified", **PREDICTIONS[pred]), kind, args.envs, args.steps)
                out = {k: np.asarray(v) for k, v in out.items()}
                row[pred] = {"episodes": int(out["done"].sum() + args.envs), "collisions_obstacle": int(out["obstacle"].sum()),
                             "collisions_wall": int(out["wall"].sum()), "collisions_robot": int(out["robot"].sum()),
                             "collisions_while_moving": int(out["hit_while_moving"].sum())}
            a = row[args.predictions[0]]
            for pred in args.predictions[1:]:
                row[f"hits_ratio_{pred}"] = row[pred]["collisions_obstacle"] / max(a["collisions_obstacle"], 1)
            records.append(row)
            col = lambda k: "/".join(str(row[v][k]) for v in args.predictions)  # noqa: E731
            print(f"N={n} {kind:11s}: obstacle hits {col('collisions_obstacle')} ({' / '.join(args.predictions)}); "
                  f"episodes {col('episodes')}; wall {col('collisions_wall')}; robot {col('collisions_robot')}; "
                  f"while moving {col('collisions_while_moving')}")
    return records


def step_cost(args):
    import jax
    import jax.numpy as jnp

    from jaxform import env
    from jaxform.safety import FilterParams
    from jaxform.safety.shield import filter_actions, init_track, point_velocities

    p = env.check_env_params(env.EnvParams(n_static_min=3, n_static_max=3, **DYNAMIC))
    lo, hi = env.action_bounds(p)
    b = args.batch
    records = []
    for mode in ("paper", "certified"):
        for spec in ("fast:10", "gated:6"):
            row = {"mode": mode, "solver": spec, "batch": b}
            runs = {}
            for pred in args.predictions:
                fp = filter_variant(spec, FilterParams(mode=mode, **PREDICTIONS[pred]))

                def body(c, k, fp=fp):
                    obs, s, warm, track = c
                    k_a, k_s = jax.random.split(k)
                    a_rl = jax.random.uniform(k_a, (b, p.n_robots, 2), minval=lo, maxval=hi)
                    vel, track = point_velocities(fp, p, s, obs, track)
                    a, warm, finfo = filter_actions(fp, p, s.pose, obs, a_rl, warm, vel, track)
                    track = finfo.pop("track", track)
                    obs, s, *_ = jax.vmap(env.step, (0, 0, 0, None))(jax.random.split(k_s, b), s, a, p)
                    return (obs, s, warm, track), None  # (auto-resets not re-tracked: a cost figure only)

                steps = jax.jit(lambda c, key, body=body: jax.lax.scan(body, c, jax.random.split(key, args.timed_steps))[0])
                obs, s = jax.vmap(env.reset, (0, None))(jax.random.split(jax.random.PRNGKey(0), b), p)
                c = (obs, s, jnp.zeros((b, p.n_robots, fp.horizon, 2)), init_track(fp, p, s, obs))
                t0 = time.perf_counter()
                c = jax.block_until_ready(steps(c, jax.random.PRNGKey(1)))
                runs[pred] = [steps, c, float("inf")]
                row[pred] = {"first_call_s": time.perf_counter() - t0}
            for r in range(args.rounds):
                for pred, run_ in runs.items():
                    t0 = time.perf_counter()
                    run_[1] = jax.block_until_ready(run_[0](run_[1], jax.random.PRNGKey(2 + r)))
                    run_[2] = min(run_[2], time.perf_counter() - t0)
            for pred, run_ in runs.items():
                row[pred]["us_per_robot_step"] = 1e6 * run_[2] / (args.timed_steps * b * p.n_robots)
            base = args.predictions[0]
            for pred in args.predictions[1:]:
                row[f"overhead_ratio_{pred}"] = row[pred]["us_per_robot_step"] / row[base]["us_per_robot_step"]
            records.append(row)
            us = " / ".join(f"{row[k]['us_per_robot_step']:.2f}" for k in args.predictions)
            ratios = ", ".join(f"x{row[f'overhead_ratio_{k}']:.2f}" for k in args.predictions[1:])
            print(f"{mode:9s} {spec:8s}: {us} us per robot-step (env + filter), {' / '.join(args.predictions)}; {ratios}")
    return records


def tracker(args):
    import jax
    import numpy as np

    from jaxform import env
    from jaxform.safety import FilterParams
    from jaxform.safety.closed_loop import approach_speeds

    settings = [(k, db) for k in (1, 3, 5, 8) for db in (0.05, 0.1)]
    fps = [FilterParams(mode="certified", prediction="scan", track_steps=k, track_deadband=db) for k, db in settings]
    scenes = {"8 cylinders": dict(n_static_min=8, n_static_max=8),
              "8 mixed static": dict(n_static_min=8, n_static_max=8, static_kinds=("cylinder", "box", "wall")),
              "4 dynamic": dict(n_dynamic_min=4, n_dynamic_max=4, dynamic_speed_max=0.3)}
    out = {}
    for name, kw in scenes.items():
        p = env.check_env_params(env.EnvParams(mode="single", max_steps=200, **kw))
        est, true, moving, d = approach_speeds(jax.random.PRNGKey(0), p, fps, 32, 150)
        still, coming = ~moving & (d < 1.0), moving & (d < 1.0) & (true > 0.1)
        for j, (k, db) in enumerate(settings):
            row = out.setdefault((k, db), {"track_steps": k, "track_deadband": db})
            row[name] = ({"returns": int(coming.sum()), "detected": float(np.mean(est[j][coming] > 0)),
                          "median_abs_error_mps": float(np.median(np.abs(est[j][coming] - true[coming])))}
                         if moving.any() else {"returns": int(still.sum()), "read_as_approaching": float(np.mean(est[j][still] > 0))})
    records = list(out.values())
    for r in records:
        dyn = r["4 dynamic"]
        print(f"k={r['track_steps']} deadband {r['track_deadband']:.2f} m/s: static near returns read as approaching "
              f"{100 * r['8 cylinders']['read_as_approaching']:.1f}% (cylinders), "
              f"{100 * r['8 mixed static']['read_as_approaching']:.1f}% (mixed); approaching dynamic ones detected "
              f"{100 * dyn['detected']:.1f}%, median error {dyn['median_abs_error_mps']:.3f} m/s")
    return records


def tracker_rays(args):
    import jax
    import numpy as np

    from jaxform import env
    from jaxform.safety import FilterParams
    from jaxform.safety.closed_loop import ray_speeds

    p = env.check_env_params(env.EnvParams(mode="single", max_steps=200, n_static_min=8, n_static_max=8,
                                           static_kinds=("cylinder", "box", "wall"), n_dynamic_min=4, n_dynamic_max=4))
    records = []
    for k in (5, 10, 15):
        fp = FilterParams(mode="certified", prediction="scan", dodge_rays=True, track_steps=k)
        est, true, rel = ray_speeds(jax.random.PRNGKey(0), p, fp, 32, 150)
        d = np.linalg.norm(rel, axis=-1)
        seen = np.linalg.norm(est, axis=-1) > 0
        coming = (np.sum(-true * rel, -1) / d > 0.1) & (d < 1.5)
        still = (np.linalg.norm(true, axis=-1) == 0) & (d < p.lidar_max)
        row = {"track_steps": k, "coming_returns": int(coming.sum()), "detected": float(seen[coming].mean()),
               "median_error_mps": float(np.median(np.linalg.norm(est - true, axis=-1)[coming & seen])),
               "still_returns": int(still.sum()), "still_read_as_moving": float(seen[still].mean()),
               "still_read_as_moving_within_1_5m": float(seen[still & (d < 1.5)].mean())}
        records.append(row)
        print(f"k={k}: returns coming closer detected {100 * row['detected']:.1f}% of {row['coming_returns']}, median "
              f"error {row['median_error_mps']:.3f} m/s; still returns read as moving {100 * row['still_read_as_moving']:.2f}% "
              f"({100 * row['still_read_as_moving_within_1_5m']:.2f}% within 1.5 m) of {row['still_returns']}")
    return records


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parts = ["closed_loop", "cost", "tracker", "tracker_rays"]
    ap.add_argument("--part", nargs="+", choices=parts, default=parts)
    ap.add_argument("--envs", type=int, default=128)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--batch", type=int, default=1024, help="environments in the step-cost figure")
    ap.add_argument("--timed-steps", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--predictions", nargs="+", choices=list(PREDICTIONS), default=list(DEFAULT_PREDICTIONS))
    ap.add_argument("--robots", nargs="+", type=int, default=[3, 5, 8], help="closed_loop: the robot counts N")
    ap.add_argument("--proposals", nargs="+", choices=PROPOSALS, default=list(PROPOSALS), help="closed_loop: the proposals")
    ap.add_argument("--suffix", default="", help="results file: dodge_PART_SUFFIX.json")
    args = ap.parse_args()
    for part, fn in (("closed_loop", closed_loop), ("cost", step_cost), ("tracker", tracker), ("tracker_rays", tracker_rays)):
        if part in args.part:
            t0 = time.perf_counter()
            records = fn(args)
            write_results(f"dodge_{part}" + (f"_{args.suffix}" if args.suffix else ""), records, {"wall_s": time.perf_counter() - t0})


if __name__ == "__main__":
    main()
