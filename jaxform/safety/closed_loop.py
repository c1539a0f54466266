"""Closed-loop runs of the certified check against random and adversarial proposals.

Used by the safety test and benchmark: E environments in one scanned program, every robot's
proposal passed through `certify` (the guarantee does not depend on the NMPC before it), with the dodge
when fp.prediction is set (oracle or scan). `approach_speeds` measures the scan tracker against the
oracle under random actions, `ray_speeds` its velocities of every return (tests/test_tracker.py,
benchmarks/dodge.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import env
from ..env.observation import column, perceived_points
from .certify import certify
from .params import FilterParams
from .tracker import returns as tracker_returns
from .shield import certify_dodge, dodge_threat, holds, init_track, oracle_ray_velocities, oracle_velocities, point_velocities, restart_track


def proposals(kind: str, p: env.EnvParams):
    """obs (N, D), key -> (N, 2): 'random' uniform actions, 'adversarial' full speed at the nearest
    obstacle, 'ram' full speed at the i-1 neighbour, 'still' standing still (a robot waiting)."""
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
    raise ValueError(kind)


def run(key, p: env.EnvParams, fp: FilterParams, kind: str, n_envs: int, n_steps: int, certified: bool = True):
    """Returns per-step (T, E) arrays: collisions by kind, dones, and whether a colliding robot was moving."""
    propose = proposals(kind, p)
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset, (0, None))(jax.random.split(k_reset, n_envs), p)

    def one(obs, state, track, key):
        k_a, k_s = jax.random.split(key)
        a = propose(obs, k_a)
        vel, track = point_velocities(fp, p, state, obs, track)
        if certified and vel is not None:  # with the dodge
            threat = dodge_threat(p, state.pose, obs, vel)
            a, _, hold = certify_dodge(fp, p, a, obs[:, : p.n_rays], threat, track.hold if holds(fp) else None)
            if hold is not None:
                track = track.replace(hold=hold)
        elif certified:
            a, _ = jax.vmap(lambda ai, r: certify(ai, r, fp))(a, obs[:, : p.n_rays])
        obs2, state2, _, term, trunc, info = env.step(k_s, state, a, p)
        done = term | trunc
        track = restart_track(fp, p, track, done, state2, obs2)
        hit = info["collision_wall"] | info["collision_obstacle"] | info["collision_robot"]
        return obs2, state2, track, {"wall": jnp.any(info["collision_wall"]), "obstacle": jnp.any(info["collision_obstacle"]),
                                     "robot": jnp.any(info["collision_robot"]), "done": done,
                                     "hit_while_moving": jnp.any(hit & (a[:, 0] > 0.0))}

    def body(carry, k):
        obs, state, track = carry
        obs, state, track, out = jax.vmap(one)(obs, state, track, jax.random.split(k, n_envs))
        return (obs, state, track), out

    _, out = jax.lax.scan(body, (obs, state, init_track(fp, p, state, obs)), jax.random.split(k_run, n_steps))
    return out


def _random_rollout(key, p: env.EnvParams, fps, n_envs: int, n_steps: int, record, check=None):
    """Uniform random actions in E environments, passed through the certified check with `check`'s
    params (unfiltered without), every tracker of `fps` (FilterParams) updated on the same steps.
    Stacks record(state, obs, vels) over the steps, vels being each tracker's point_velocities."""
    lo, hi = env.action_bounds(p)

    @jax.jit
    def go(key):
        k0, k1 = jax.random.split(key)
        obs, s = jax.vmap(env.reset, (0, None))(jax.random.split(k0, n_envs), p)

        def body(c, k):
            obs, s, tracks = c
            vels, tracks = zip(*(point_velocities(fp, p, s, obs, t) for fp, t in zip(fps, tracks)))
            out = record(s, obs, vels)
            a = jax.random.uniform(k, (n_envs, p.n_robots, 2), minval=lo, maxval=hi)
            if check is not None:
                a, _ = jax.vmap(jax.vmap(lambda ai, r: certify(ai, r, check)))(a, obs[..., : p.n_rays])
            obs2, s2, _, term, trunc, _ = jax.vmap(env.step, (0, 0, 0, None))(jax.random.split(k, n_envs), s, a, p)
            tracks = [restart_track(fp, p, t, term | trunc, s2, obs2) for fp, t in zip(fps, tracks)]
            return (obs2, s2, tracks), out
        return jax.lax.scan(body, (obs, s, [init_track(fp, p, s, obs) for fp in fps]), jax.random.split(k1, n_steps))[1]

    return go(key)


def approach_speeds(key, p: env.EnvParams, fps, n_envs: int, n_steps: int):
    """Random actions, unfiltered, in E environments: each tracker's (one per FilterParams in fps, on
    the same steps) and the oracle's approach speed along the ray to each robot's nearest obstacle
    point, whether the body under it moves, and its distance. Returns numpy (F, M), (M,), (M,), (M,)
    over the M = (T - 1) E N robot-steps after the first (which has nothing to compare with)."""
    import numpy as np

    def record(s, obs, vels):
        orc = jax.vmap(oracle_velocities, (0, 0, None))(s, obs, p)  # (E, N, 3, 2)
        q = jax.vmap(lambda o, x: perceived_points(o, x, p)[1])(obs, s.pose)  # (E, N, 2)
        d = obs[..., column(p, "d_obs")]  # (E, N)
        ray = (q - s.pose[..., :2]) / d[..., None]
        est = jnp.stack([jnp.sum(-v[..., 2, :] * ray, -1) for v in vels])  # (F, E, N)
        return est, jnp.sum(-orc[..., 2, :] * ray, -1), jnp.sum(orc[..., 2, :] ** 2, -1) > 1e-4, d

    est, true, moving, d = (np.asarray(x)[1:] for x in _random_rollout(key, p, fps, n_envs, n_steps, record))
    return np.moveaxis(est, 1, 0).reshape(len(fps), -1), true.ravel(), moving.ravel(), d.ravel()


def ray_speeds(key, p: env.EnvParams, fp: FilterParams, n_envs: int, n_steps: int):
    """Random actions through the certified check (no body is entered, so every return is a surface
    seen from outside), in E environments: the tracker's velocity of the body under each obstacle return
    (fp: prediction scan with dodge_rays), the oracle's, and where the return lies from its robot. Returns
    numpy (M, 2) each, over the returns of the steps after the first k (whose oldest scan is younger);
    no return: an offset of FAR."""
    import numpy as np

    def record(s, obs, vels):
        orc = jax.vmap(oracle_ray_velocities, (0, 0, None))(s, obs, p)  # (E, N, R, 2)
        rel = jax.vmap(lambda o, x: tracker_returns(o, x, p))(obs, s.pose) - s.pose[..., None, :2]
        return vels[0][..., 3:, :], orc, rel

    out = _random_rollout(key, p, [fp], n_envs, n_steps, record, check=fp)
    return tuple(np.asarray(x)[fp.track_steps:].reshape(-1, 2) for x in out)
