"""The safety filter between the policy and a batch of environments: what each robot has, in, safe
actions out.

The filter reads no privileged information: the robot's own pose, its two neighbours' positions
(from the observation's relative distances and bearings) and the nearest obstacle point of its own
lidar scan (the observation's d_obs, a_obs), held fixed over the horizon as in the paper. In the certified
mode it also keeps each robot's last scans and poses (evade.py tells moving returns from static ones).

What the filter carries from step to step is its memory, a dict of arrays with leading dims (*B, N):
"warm" (*B, N, T, 2), the shifted NMPC solution; in the certified mode with evade also "ranges"
(*B, N, K, R) and "poses" (*B, N, K, 3), the last K = track_steps scans (oldest first), and "age" (*B, N),
how many of them are real, "escape" (*B, N) the world heading of the last escape and "evading" (*B, N)
whether the robot was evading. `init_memory` makes it, `reset_memory` clears ended episodes' rows.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..env.observation import perceived_points
from ..env.params import EnvParams
from .certify import certify
from .evade import evade, near_neighbours
from .nmpc import nmpc_filter_batch
from .params import FilterParams


def tracks(fp: FilterParams) -> bool:
    return fp.mode == "certified" and fp.evade


def init_memory(fp: FilterParams, p: EnvParams, lead=(), dtype=jnp.float32) -> dict:
    """The filter's memory at an episode's start, for leading dims `lead` (e.g. (E,) environments)."""
    n = tuple(lead) + (p.n_robots,)
    mem = {"warm": jnp.zeros(n + (fp.horizon, 2), dtype)}
    if tracks(fp):
        mem.update(ranges=jnp.zeros(n + (fp.track_steps, p.n_rays), dtype),
                   poses=jnp.zeros(n + (fp.track_steps, 3), dtype), age=jnp.zeros(n, jnp.int32),
                   escape=jnp.zeros(n, dtype), evading=jnp.zeros(n, bool))
    return mem


def reset_memory(mem: dict, done: jax.Array) -> dict:
    """Zeroes the rows of environments whose episode ended; done (*B,)."""
    return jax.tree.map(lambda m: jnp.where(done.reshape(done.shape + (1,) * (m.ndim - done.ndim)), 0, m), mem)


def filter_actions(fp: FilterParams, p: EnvParams, pose, obs, a_rl, mem: dict):
    """The filter for a batch of environments: pose (*B, N, 3), obs (*B, N, D), a_rl (*B, N, 2),
    mem (init_memory's), with any leading batch dims B (none for one environment). All B x N robots
    are solved as one batch, so the gated solver can compact its exact solves across environments.
    Returns (a_safe (*B, N, 2), mem, info)."""
    lead = pose.shape[:-1]  # (*B, N)
    flat = lambda v: v.reshape((-1,) + v.shape[len(lead):])  # noqa: E731
    mem = jax.tree.map(flat, mem)
    pose, obs, a_rl, warm = flat(pose), flat(obs), flat(a_rl), mem["warm"]
    if fp.mode == "off":
        zero = jnp.zeros(a_rl.shape[:1])
        a_safe, info = a_rl, {"changed": zero > 0, "delta": jnp.zeros_like(a_rl), "cost": zero, "residual": zero,
                              "horizon": jnp.broadcast_to(pose[:, None, :2], (pose.shape[0], fp.horizon + 1, 2)),
                              "exact": zero > 0, "overflow": zero > 0}
    else:
        n = lead[-1]  # perceived_points works per environment; robots in one env are consecutive rows
        nbrs, obstacle = jax.vmap(lambda o, x: perceived_points(o, x, p))(obs.reshape((-1, n) + obs.shape[1:]),
                                                                        pose.reshape(-1, n, 3))
        nbrs = nbrs.reshape(-1, 2, 2)
        a_safe, warm, info = nmpc_filter_batch(fp, pose, nbrs, obstacle.reshape(-1, 2), a_rl, warm)
        ranges = obs[:, : p.n_rays]  # (M, R)
        if tracks(fp):
            others = jax.vmap(near_neighbours, (0, 0, 0, None))(pose, ranges, nbrs, p.neighbour_skip)
            # The evasion judges the action the check would send (a blocked drive is a stand), then the check
            # judges the evasion's.
            a_safe = jax.vmap(lambda a, r: certify(a, r, fp)[0])(a_safe, ranges)
            a_safe, evading, threats, escape = jax.vmap(
                lambda a, x, r, ox, orr, ok, nn, h, e: evade(a, x, r, ox, orr, ok, nn, h, e, fp, p.lidar_max))(
                    a_safe, pose, ranges, mem["poses"][:, 0], mem["ranges"][:, 0], mem["age"] >= fp.track_steps, others,
                    mem["escape"], mem["evading"])
            info = {**info, "evading": evading, "threats": jnp.sum(threats, -1)}
            mem = {**mem, "ranges": jnp.concatenate([mem["ranges"][:, 1:], ranges[:, None]], 1),
                   "poses": jnp.concatenate([mem["poses"][:, 1:], pose[:, None]], 1), "age": jnp.minimum(mem["age"] + 1, fp.track_steps),
                   "escape": escape, "evading": evading}
        if fp.mode == "certified":
            a_safe, fallback = jax.vmap(lambda a, r: certify(a, r, fp))(a_safe, ranges)
            delta = jnp.abs(a_safe - a_rl)
            info = {**info, "fallback": fallback, "delta": delta, "changed": jnp.max(delta, -1) > fp.changed_tol}
    mem = {**mem, "warm": warm}
    unflat = lambda v: v.reshape(lead + v.shape[1:])  # noqa: E731
    return unflat(a_safe), jax.tree.map(unflat, mem), jax.tree.map(unflat, info)
