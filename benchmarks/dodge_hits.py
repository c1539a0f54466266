"""Why robots under the certified check's dodge are still hit: every hit of table more_obst's dynamic
cases, classified from a per-step trace.

    python benchmarks/dodge_hits.py RUN [--agent-seed 0] [--episodes 400] [--variants NAME ...] [--name NAME]

For each variant of `dodge_ablation.VARIANTS` (certified), on the same trials as `python -m jaxform.evaluate
RUN --protocol more_obstacles` (the same keys, the first --episodes of them), the dynamic cases are run
again with a per-step trace, and each episode that ends with a robot hit by an obstacle gets the first
class that fits:
  wall          the robot's centre is within WALL_NEAR of the arena's wall; `by_dodge` counts those that a
                dodge (fallback 3, or 4 held on) moved towards the wall at least once within WALL_NEAR + 0.05 m of it;
  bounce        the obstacle that hit it turned back off a wall within the last LOOK steps;
  unseen        over the last LOOK steps its returns got a velocity (the dodge's input) on less than half
                of the steps where the robot saw them;
  caught        the rest: seen, dodged or not, and caught in the open.
Each hit also has vel_err_mps: over its last LOOK steps, the mean error of the velocities the dodge was
given on the hitting body's returns, against the body's own (0 with the oracle's); still_s: how long the
robot's centre had not moved (under the check a robot is only hit standing or turning in place);
dodge_lead_s: how long before the hit its first dodge in those steps came; dodge_share and
back_to_policy: the share of those steps with a dodge sent, and how often a dodge gave way to the
policy's own action; other_m: the nearest other dynamic obstacle's surface from its centre at the hit.
Writes benchmarks/results/dodge_hits.json (or NAME.json): per variant and case, the counts and each hit.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import write_results  # noqa: E402
from dodge_ablation import DYNAMIC_CASES, VARIANTS  # noqa: E402

WALL_NEAR = 0.4  # m from the arena's wall: the bound holds a robot there (docs/safety.md)
LOOK = 40  # steps before the hit that are looked at
ON_BODY = 0.02  # m: a return this close to an obstacle's surface lies on it


def traces(act, case, fp, seed: int, i: int):
    """Per-episode, per-step traces of case i (the evaluation's keys and step), each (E, T, ...)."""
    import jax
    import jax.numpy as jnp

    from jaxform.evaluate import closed_loop_step, episode_keys, episode_start
    from jaxform.safety import tracker

    p = case.params
    step = closed_loop_step(act, p, fp)

    def body(c, kk):
        c, o = step(c, kk)
        s, vel, obstacles = o["state"], o["vel"], o["state"].obstacles
        gap = tracker.returns(o["obs"], s.pose, p)[:, :, None, :] - obstacles.dyn_pos[None, None]  # (N, R, M, 2)
        on = (jnp.sqrt(jnp.sum(gap * gap, -1)) - obstacles.dyn_r < ON_BODY) & obstacles.dyn_mask  # (N, R, M)
        # (N, R, 2) the dodge's velocities of the returns; none without dodge_rays (or any prediction)
        rv = vel[:, 3:] if vel is not None and vel.shape[1] > 3 else jnp.zeros(on.shape[:2] + (2,))
        given = on & (jnp.sum(rv * rv, -1) > 1e-4)[..., None]
        miss = rv[:, :, None, :] - obstacles.dyn_vel[None, None]  # (N, R, M, 2) against the body's true velocity
        err = jnp.sum(jnp.where(given, jnp.sqrt(jnp.sum(miss * miss, -1)), 0.0), 1)  # (N, M)
        return c, {"vel_err": err, "pose": s.pose, "fallback": o["finfo"]["fallback"], "dyn_pos": obstacles.dyn_pos,
                   "dyn_vel": obstacles.dyn_vel, "dyn_r": obstacles.dyn_r, "dyn_mask": obstacles.dyn_mask, "seen": jnp.sum(on, 1),
                   "given": jnp.sum(given, 1), "hit": o["info"]["collision_obstacle"], "done": o["done"]}

    def one(k):
        carry, k_steps = episode_start(k, p, fp)
        return jax.lax.scan(body, carry, jax.random.split(k_steps, case.steps))[1]

    keys = episode_keys(seed, i, case.episodes)
    return jax.tree.map(np.asarray, jax.block_until_ready(jax.jit(jax.vmap(one))(keys)))


def classify(tr: dict, arena_half: float, dt: float = 0.1) -> list:
    """One record per episode that ends with an obstacle hit."""
    out = []
    done = tr["done"]
    ends = np.where(done.any(1), done.argmax(1), done.shape[1] - 1)
    for e, t in enumerate(ends):
        if not tr["hit"][e, t].any():
            continue
        i = int(np.argmax(tr["hit"][e, t]))  # the robot hit
        surface = np.where(tr["dyn_mask"][e, t], np.linalg.norm(tr["pose"][e, t, i, None, :2] - tr["dyn_pos"][e, t], axis=-1)
                           - tr["dyn_r"][e, t], np.inf)  # (M,) from the robot's centre; inactive slots never
        j = int(np.argmin(surface))  # by the obstacle nearest to it
        others = np.delete(surface, j)  # (M - 1,)
        moved = np.linalg.norm(np.diff(tr["pose"][e, : t + 1, i, :2], axis=0), axis=-1) > 1e-3  # (t,) its centre moved
        lo = max(0, t - LOOK)
        window = tr["fallback"][e, lo: t + 1, i]  # its fallbacks over the last LOOK steps
        dodges = np.where(window >= 3)[0]  # 3 a dodge, 4 one held on (filter.dodge_hold)
        wall = arena_half - np.max(np.abs(tr["pose"][e, : t + 1, i, :2]), -1)  # (t + 1,)
        closer = np.where((np.diff(wall) < -1e-3) & (wall[1:] < WALL_NEAR + 0.05))[0]
        vel = tr["dyn_vel"][e, lo: t + 1, j]
        seen = tr["seen"][e, lo: t + 1, i, j] > 0
        given = tr["given"][e, lo: t + 1, i, j] > 0
        rec = {"episode": e, "step": int(t), "robot": i, "obstacle": j, "wall_m": round(float(wall[-1]), 3),
               "by_dodge": bool(np.any(tr["fallback"][e, closer, i] >= 3)),
               "bounce": bool(np.any(np.sign(vel) != np.sign(vel[:1]))),
               "given_share": round(float(given.sum() / max(seen.sum(), 1)), 3),
               # the mean error of the velocities the dodge was given on this body's returns (m/s)
               "vel_err_mps": round(float(tr["vel_err"][e, lo: t + 1, i, j].sum()
                                          / max(tr["given"][e, lo: t + 1, i, j].sum(), 1)), 3),
               "dodged": bool(dodges.size),
               # how long its centre had stood still (stopped, or turning in place) when hit
               "still_s": round(float((np.argmax(moved[::-1]) if moved.any() else t) * dt), 2),
               # how long before the hit its first dodge in the window came; None: no dodge
               "dodge_lead_s": round(float((t - lo - dodges[0]) * dt), 2) if dodges.size else None,
               # in those steps: the share with a dodge sent, and how often a dodge gave way to the policy's
               # own action (fallback 3 or 4, then 0 or 1)
               "dodge_share": round(float(np.mean(window >= 3)), 3),
               "back_to_policy": int(np.sum((window[:-1] >= 3) & (window[1:] <= 1))),
               # the nearest other obstacle's surface from its centre at the hit (m); None: no other
               "other_m": round(float(np.min(others)), 3) if np.isfinite(others).any() else None}
        rec["class"] = ("wall" if rec["wall_m"] < WALL_NEAR else "bounce" if rec["bounce"] else
                        "unseen" if rec["given_share"] < 0.5 else "caught")
        out.append(rec)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run")
    ap.add_argument("--agent-seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0, help="the evaluation seed (evaluate's --seed)")
    ap.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=["rays_3s", "scan_rays_3s"])
    ap.add_argument("--name", default="dodge_hits", help="results file: benchmarks/results/NAME.json")
    args = ap.parse_args(argv)

    from jaxform.evaluate import cases, policy_and_sections

    t_all = time.perf_counter()
    records = []
    for name in args.variants:
        act, sections, _ = policy_and_sections(args.run, overrides=VARIANTS[name], agent_seed=args.agent_seed)
        fp = sections["filter"].replace(mode="certified")
        every = cases("more_obstacles", sections["env"], args.episodes, sections["train"].eval_steps)
        for i, case in enumerate(every):
            if case.label not in DYNAMIC_CASES:
                continue
            t0 = time.perf_counter()
            hits = classify(traces(act, case, fp, args.seed, i), case.params.arena_half, case.params.dt)
            counts = {c: sum(h["class"] == c for h in hits) for c in ("wall", "bounce", "unseen", "caught")}
            counts["wall_by_dodge"] = sum(h["class"] == "wall" and h["by_dodge"] for h in hits)
            errs = [h["vel_err_mps"] for h in hits if h["given_share"] > 0]
            counts["median_vel_err_mps"] = round(float(np.median(errs)), 3) if errs else None
            records.append({"variant": name, "overrides": VARIANTS[name], "case": case.label, "episodes": case.episodes,
                            "hits": len(hits), **counts, "wall_s": round(time.perf_counter() - t0, 1), "each": hits})
            print(f"{name:24s} {case.label}: {len(hits)} hits in {case.episodes}: "
                  + ", ".join(f"{k} {v}" for k, v in counts.items()), flush=True)
    write_results(args.name, records, {"run": args.run, "agent_seed": args.agent_seed, "episodes": args.episodes,
                                       "eval_seed": args.seed, "wall_near_m": WALL_NEAR, "look_steps": LOOK,
                                       "wall_s": round(time.perf_counter() - t_all, 1)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
