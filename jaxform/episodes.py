"""Closed-loop episodes: the policy proposes, the safety filter corrects, the env steps; one compiled,
vmapped scan per case, and the paper's metrics of its episodes.

Each episode is scored up to its first end (the env auto-resets afterwards and the rest is ignored).
Outcomes: success (the goal in single-goal cases; the last target handled in S-paths), collision,
timeout (step limit or a stuck robot). The formation error is reported over the whole episode and over
its last quarter (`final_formation_error_m`: the formation the robots arrive in, not the one they start
from).
"""

from __future__ import annotations

import time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import env
from .env.observation import perceived_points
from .env.scenarios import CONFIGS, path_start_config
from .protocols import Case, cases
from .safety.shield import filter_actions, init_memory

SUCCESS, COLLISION, TIMEOUT = 1, 2, 3
# 0: the evaluation's steps ran out before the episode ended, which the tables count as a timeout
OUTCOME_NAMES = {0: "timeout", SUCCESS: "success", COLLISION: "collision", TIMEOUT: "timeout"}
HIT_KINDS = ("wall", "obstacle", "robot")  # bit i of a record's "hit": what the ending collision touched


def episode_keys(seed: int, i: int, episodes: int) -> jax.Array:
    """The episode keys (episodes,) of case i of a protocol: the evaluation seed folded with the case's
    index, so case i's trials do not depend on the other cases, and the first n of its episodes are the
    same whatever --episodes (>= n) is."""
    return jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), i), episodes)


def episode_params(p: env.EnvParams, path_tests: bool, i):
    """Episode i's env params: in the S-path test it runs path i // 15 from start configuration i % 15."""
    return p.replace(path_id=i // 15 % 8, start_id=i % 15) if path_tests else p


def episode_start(key, p: env.EnvParams, fp):
    """An episode's first closed-loop carry (obs, state, filter memory) and its steps' key."""
    k0, k1 = jax.random.split(key)
    obs, s = env.reset(k0, p)
    return (obs, s, init_memory(fp, p)), k1


def closed_loop_step(act: Callable, p: env.EnvParams, fp) -> Callable:
    """The one step every evaluation takes, (carry, key) -> (carry, out): the policy proposes, the
    safety filter corrects, the env steps. `out` has the step's inputs (obs, state) and what came of them."""
    def step(c, key):
        obs, s, mem = c
        a_rl = act(obs)  # (N, 2)
        a, mem, finfo = filter_actions(fp, p, s.pose, obs, a_rl, mem)
        obs2, s2, reward, term, trunc, info = env.step(key, s, a, p, a_rl)
        out = {"obs": obs, "state": s, "a_rl": a_rl, "action": a, "finfo": finfo, "reward": reward, "term": term,
               "done": term | trunc, "info": info, "next_state": s2}
        return (obs2, s2, mem), out

    return step


def ending(pp: env.EnvParams, o: dict):
    """The outcome of a step (SUCCESS, COLLISION, TIMEOUT; 0 if the episode goes on), from closed_loop_step's
    out; elementwise over a scanned (T,) out too."""
    info = o["info"]
    stuck_end = info["stuck"] & pp.stuck_ends
    reached = info["goal_reached"] if pp.mode == "single" else o["term"] & ~info["collision"] & ~stuck_end
    return jnp.select([info["collision"], reached, o["done"]], [COLLISION, SUCCESS, TIMEOUT], 0)


def final_quarter_mean(x: jax.Array, length: jax.Array) -> jax.Array:
    """Mean of x (T,) over the last quarter of an episode of `length` steps: steps t with
    floor(3 length / 4) <= t < length (at least the last step)."""
    t = jnp.arange(x.shape[0])
    last = (t >= (3 * length) // 4) & (t < length)
    return jnp.sum(jnp.where(last, x, 0.0)) / jnp.maximum(jnp.sum(last), 1)


def passive_collision(info: dict, action: jax.Array, p: env.EnvParams) -> jax.Array:
    """A collision in which every robot that collided was at rest (v = 0: a robot turning in place does not
    move its disc), i.e. something else moved into it: passive safety does not rule these out."""
    hit = info["collision_wall"] | info["collision_obstacle"] | info["collision_robot"]  # (N,)
    at_rest = jnp.clip(action[:, 0], p.v_min, p.v_max) <= 0.0  # (N,), as the env applies it
    return jnp.any(hit) & jnp.all(at_rest | ~hit)


def run_episodes(keys, act: Callable, p: env.EnvParams, fp, steps: int, path_tests: bool = False):
    """Per-episode records (each (E,)) of `act` under filter `fp`, one episode per key of keys (E,), up to
    each episode's first end."""
    def one(k, i):
        pp = episode_params(p, path_tests, i)
        carry, k_steps = episode_start(k, pp, fp)
        step = closed_loop_step(act, pp, fp)
        rec = {"outcome": jnp.int32(0), "length": jnp.int32(0), "goals": jnp.int32(0), "target_timeouts": jnp.int32(0),
               "hit": jnp.int32(0), "passive": False, "stuck": False, "formation_error": 0.0, "interventions": 0.0, "min_clearance": jnp.inf, "return": 0.0}

        def body(c, kk):
            carry, active, rec = c
            carry, o = step(carry, kk)
            info, done = o["info"], o["done"]
            this = ending(pp, o)
            end = active & done
            new = {"outcome": jnp.where(end, this, rec["outcome"]),
                   "length": rec["length"] + active,
                   "goals": jnp.where(end, info["goals"], rec["goals"]),
                   "hit": jnp.where(end, sum(jnp.any(info[f"collision_{k}"]).astype(jnp.int32) << i
                                             for i, k in enumerate(HIT_KINDS)), rec["hit"]),
                   "passive": jnp.where(end, passive_collision(info, o["action"], pp), rec["passive"]),
                   "target_timeouts": jnp.where(end, info["path_timeouts"], rec["target_timeouts"]),
                   "stuck": rec["stuck"] | (active & info["stuck"]),  # at some point, ended by it or not
                   "formation_error": rec["formation_error"] + active * info["formation_error"],
                   "interventions": rec["interventions"] + active * jnp.mean(o["finfo"]["changed"]),
                   "return": rec["return"] + active * jnp.mean(o["reward"]),
                   "min_clearance": jnp.where(active, jnp.minimum(rec["min_clearance"], jnp.min(info["min_clearance"])),
                                              rec["min_clearance"])}
            return (carry, active & ~done, new), info["formation_error"]

        # an ended episode's rows are not recorded, so the filter's memory needs no reset
        (_, _, rec), form = jax.lax.scan(body, (carry, jnp.bool_(True), rec), jax.random.split(k_steps, steps))
        n = jnp.maximum(rec["length"], 1)
        return {**rec, "formation_error": rec["formation_error"] / n, "interventions": rec["interventions"] / n,
                "final_formation_error": final_quarter_mean(form, rec["length"])}

    return jax.vmap(one)(keys, jnp.arange(keys.shape[0]))


def case_records(act: Callable, case: Case, fp, seed: int, i: int) -> dict:
    """The per-episode records of case i of a protocol, on its own trials (`episode_keys`)."""
    fn = jax.jit(lambda keys: run_episodes(keys, act, case.params, fp, case.steps, case.path_tests))
    return jax.block_until_ready(fn(episode_keys(seed, i, case.episodes)))


def summarise(case: Case, rec: dict) -> dict:
    """The paper's metrics of one case, from its per-episode records."""
    r = {k: np.asarray(v) for k, v in rec.items()}
    out, n = r["outcome"], len(r["outcome"])
    ok = out == SUCCESS
    row = {"case": case.label, "episodes": n, "n_robots": case.params.n_robots,
           "success": float(np.mean(ok)), "collision": float(np.mean(out == COLLISION)),
           "timeout": float(np.mean((out == TIMEOUT) | (out == 0))), "stuck": float(np.mean(r["stuck"])),
           # What the collisions touched, as fractions of all episodes (one collision can touch two kinds).
           **{f"collision_{k}": float(np.mean((out == COLLISION) & (r["hit"] >> i & 1 == 1)))
              for i, k in enumerate(HIT_KINDS)},
           # Collisions in which the robots that collided were at rest (hit by a moving obstacle) and the rest.
           "collision_passive": float(np.mean((out == COLLISION) & r["passive"])),
           "collision_active": float(np.mean((out == COLLISION) & ~r["passive"])),
           "formation_error_m": float(np.mean(r["formation_error"])),
           "formation_error_std_m": float(np.std(r["formation_error"])),
           "final_formation_error_m": float(np.mean(r["final_formation_error"])),
           "final_formation_error_std_m": float(np.std(r["final_formation_error"])),
           "interventions": float(np.mean(r["interventions"])),
           "return": float(np.mean(r["return"])),  # per robot, undiscounted, in the run's reward scale
           "min_clearance_m": float(np.min(r["min_clearance"]))}
    t = r["length"] * case.params.dt
    row["time_s"] = float(np.mean(t[ok])) if ok.any() else float("nan")
    row["time_std_s"] = float(np.std(t[ok])) if ok.any() else float("nan")
    if case.params.mode == "path":
        # Goals reached = targets reached over all targets of all tests; collisions per test.
        row["goals_reached"] = float(np.sum(r["goals"]) / (n * case.params.path_len))
        row["target_timeouts"] = int(np.sum(r["target_timeouts"]))
        row["collisions_per_test"] = float(np.mean(out == COLLISION))
        if case.path_tests:
            # The whole-path mean carries each start's assembly: from three corners the robots begin
            # ~6.7 m from their distances (docs/reproduction.md), from in_formation at them.
            start = np.asarray([path_start_config(episode_params(case.params, True, i).start_id) for i in range(n)])
            row["formation_error_by_start_m"] = {name: float(np.mean(r["formation_error"][start == k]))
                                                 for k, name in enumerate(CONFIGS) if np.any(start == k)}
    return row


def evaluate(act: Callable, protocol: str, p: env.EnvParams, fp, episodes: Optional[int] = None, seed: int = 0,
             steps: int = 500, stuck_ends: bool = False) -> dict:
    """Every case of `protocol`; returns {"protocol", "filter", "seed", "steps", "stuck_ends", "rows": [...],
    "records": [...]}. stuck_ends: see protocols.cases."""
    rows, records = [], []
    for i, case in enumerate(cases(protocol, p, episodes, steps, stuck_ends)):
        env.check_env_params(case.params)
        t0 = time.perf_counter()
        rec = case_records(act, case, fp, seed, i)
        row = summarise(case, rec)
        row["wall_s"] = round(time.perf_counter() - t0, 2)
        rows.append(row)
        records.append(jax.tree.map(np.asarray, rec))
    return {"protocol": protocol, "filter": fp.mode, "seed": seed, "steps": steps, "stuck_ends": stuck_ends,
            "rows": rows, "records": records}


def replay(key, act, case: Case, fp, i: int):
    """One evaluation episode, unbatched: its states (T+1, ...), filter horizons, the index n of its last
    state before the end, and its outcome (as run_episodes records it; 0 if it did not end in the steps)."""
    pp = episode_params(case.params, case.path_tests, i)

    @jax.jit
    def go(key):
        carry, k_steps = episode_start(key, pp, fp)
        _, o = jax.lax.scan(closed_loop_step(act, pp, fp), carry, jax.random.split(k_steps, case.steps))
        s = carry[1]
        states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), s, o["next_state"])
        horizons = o["finfo"]["horizon"]
        return states, jnp.concatenate([horizons[:1], horizons]), o["done"], ending(pp, o)

    states, horizons, dones, outcomes = go(key)
    dones = np.asarray(dones)
    n = int(np.argmax(dones)) + 1 if dones.any() else case.steps
    outcome = int(np.asarray(outcomes)[n - 1]) if dones.any() else 0
    # The last state of an ended episode is the auto-reset one: show the one before it.
    return jax.tree.map(lambda x: np.asarray(x), states), np.asarray(horizons), n - 1 if dones.any() else n, outcome


def robot_steps(act: Callable, p: env.EnvParams, fp, keys, steps: int) -> dict:
    """What each robot had and what the filter sent, at every step of one episode per key (E,), robots
    flattened in order (M = E x N) for replaying the filter outside JAX (the deployed one): pose (T, M, 3),
    points (T, M, 3, 2) (the two neighbours and the nearest obstacle point, as perceived), a_rl (T, M, 2),
    scan (T, M, R), a_safe (T, M, 2) and evading (T, M) (False without the evasion). Episodes that end
    go on after the env's auto-reset, as closed_loop_step does, with the filter's memory carried."""
    def one(key):
        carry, k = episode_start(key, p, fp)
        o = jax.lax.scan(closed_loop_step(act, p, fp), carry, jax.random.split(k, steps))[1]
        obs, pose = o["obs"], o["state"].pose  # (T, N, D), (T, N, 3)
        nbrs, obstacle = jax.vmap(lambda ob, x: perceived_points(ob, x, p))(obs, pose)
        return {"pose": pose, "points": jnp.concatenate([nbrs, obstacle[..., None, :]], -2), "a_rl": o["a_rl"],
                "scan": obs[..., : p.n_rays], "a_safe": o["action"],
                "evading": o["finfo"].get("evading", jnp.zeros(pose.shape[:2], bool))}

    o = jax.jit(jax.vmap(one))(keys)  # (E, T, N, ...) each
    return {k: np.swapaxes(np.asarray(v), 0, 1).reshape((steps, -1) + v.shape[3:]) for k, v in o.items()}
