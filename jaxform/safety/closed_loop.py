"""Closed-loop runs of the certified check against random and adversarial proposals.

Used by the safety test and benchmark: E environments in one scanned program, every robot's
proposal passed through `certify` (the guarantee does not depend on the NMPC before it). And
`filter_inputs`, what the whole filter meets in closed loop, for checking its C (jaxform.safety.codegen).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import env
from ..env.observation import column, perceived_points
from ..rollout import heuristic_policy
from .certify import certify
from .params import FilterParams
from .shield import filter_actions, init_memory


def proposals(kind: str, p: env.EnvParams):
    """obs (N, D), key -> (N, 2): 'random' uniform actions, 'adversarial' full speed at the nearest
    obstacle, 'ram' full speed at the i-1 neighbour, 'still' standing still (a robot waiting), 'goal'
    every robot steered at the centroid's target (rollout.heuristic_policy) with Gaussian noise of a
    quarter of each control's range: robots that meet the obstacles placed around the target and pile
    up there, a harder set than a trained policy's (random actions sit pinned against the walls)."""
    lo, hi = env.action_bounds(p)

    def steer(obs, col):
        return jnp.stack([jnp.full(obs.shape[:1], p.v_max), jnp.clip(3.0 * obs[:, column(p, col)], -p.w_max, p.w_max)], -1)

    if kind == "random":
        return lambda obs, key: jax.random.uniform(key, (p.n_robots, 2), minval=lo, maxval=hi)
    if kind == "adversarial":
        return lambda obs, key: steer(obs, "a_obs")
    if kind == "ram":
        return lambda obs, key: steer(obs, "a_nbr_prev")
    if kind == "still":
        return lambda obs, key: jnp.zeros((p.n_robots, 2))
    if kind == "goal":
        act = heuristic_policy(p)
        return lambda obs, key: jnp.clip(act(obs) + 0.25 * (hi - lo) * jax.random.normal(key, (p.n_robots, 2)), lo, hi)
    raise ValueError(kind)


def run(key, p: env.EnvParams, fp: FilterParams, kind: str, n_envs: int, n_steps: int, certified: bool = True):
    """Returns per-step (T, E) arrays: collisions by kind, dones, and whether a colliding robot was moving."""
    propose = proposals(kind, p)
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset, (0, None))(jax.random.split(k_reset, n_envs), p)

    def one(obs, state, key):
        k_a, k_s = jax.random.split(key)
        a = propose(obs, k_a)
        if certified:
            a, _ = jax.vmap(lambda ai, r: certify(ai, r, fp))(a, obs[:, : p.n_rays])
        obs2, state2, _, term, trunc, info = env.step(k_s, state, a, p)
        done = term | trunc
        hit = info["collision_wall"] | info["collision_obstacle"] | info["collision_robot"]
        return obs2, state2, {"wall": jnp.any(info["collision_wall"]), "obstacle": jnp.any(info["collision_obstacle"]),
                                     "robot": jnp.any(info["collision_robot"]), "done": done,
                                     "hit_while_moving": jnp.any(hit & (a[:, 0] > 0.0))}

    def body(carry, k):
        obs, state, out = jax.vmap(one)(*carry, jax.random.split(k, n_envs))
        return (obs, state), out

    _, out = jax.lax.scan(body, (obs, state), jax.random.split(k_run, n_steps))
    return out


def filter_inputs(key, p: env.EnvParams, fp: FilterParams, n_envs: int, n_steps: int, kind="random"):
    """Every robot-step's filter inputs, and the filter's outputs, driving `proposals(kind)` (or kind
    itself, a function obs (N, D), key -> (N, 2), e.g. a trained policy) through
    `shield.filter_actions` (in JAX's default dtype: float64 under jax.enable_x64). Returns flat
    (E * N * n_steps, k) numpy arrays: x0, a_rl, points (neighbours i-1, i+1, obstacle point; x, y each),
    warm, ranges, and a_safe, warm_next, fallback, changed. An ended environment keeps stepping: its
    states are valid inputs all the same."""
    k_reset, k_run = jax.random.split(key)
    keys = jax.random.split(k_reset, n_envs)
    obs, s = jax.vmap(env.reset, (0, None))(keys, p)
    mem = init_memory(fp, p, (n_envs,), obs.dtype)
    propose = jax.jit(jax.vmap(proposals(kind, p) if isinstance(kind, str) else kind))
    filt = jax.jit(lambda pose, o, a, w: filter_actions(fp, p, pose, o, a, w))
    step = jax.jit(jax.vmap(env.step_env, (0, 0, 0, None)), static_argnums=3)
    rows = []
    for k in jax.random.split(k_run, n_steps):
        a_rl = propose(obs, jax.random.split(k, n_envs)).astype(obs.dtype)
        nbrs, obstacle = jax.vmap(lambda o, x: perceived_points(o, x, p))(obs, s.pose)
        warm = mem["warm"]
        a_safe, mem, info = filt(s.pose, obs, a_rl, mem)
        rows.append({"x0": s.pose, "a_rl": a_rl, "points": jnp.concatenate([nbrs, obstacle[:, :, None]], 2),
                     "warm": warm, "ranges": obs[..., : p.n_rays], "a_safe": a_safe, "warm_next": mem["warm"],
                     "fallback": info.get("fallback", jnp.zeros(a_safe.shape[:2], jnp.int32)),
                     "changed": info["changed"]})
        obs, s, *_ = step(keys, s, a_safe, p)
    flat = lambda v: np.asarray(v, np.float64).reshape((n_envs * p.n_robots * n_steps, -1))  # noqa: E731
    return {k: flat(jnp.stack([r[k] for r in rows])) for k in rows[0]}
