"""Lidar and the per-robot observation of paper section IV-A (layout in docs/env.md)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .geometry import dot2, lidar_scan, ray_directions, safe_norm, wrap_angle
from .params import EnvParams
from .state import EnvState

# Columns after the lidar block, in order. Units: m and rad (wrapped to (-pi, pi]), m/s, rad/s.
TAIL = (
    "d_nbr_prev", "a_nbr_prev",  # ring neighbour i-1
    "d_nbr_next", "a_nbr_next",  # ring neighbour i+1
    "d_target", "a_target",  # this robot to the centroid's target
    "d_centroid_target",  # the formation's centroid to its target
    "d_obs", "a_obs",  # nearest scan hit that is not a neighbour
    "d_ref",
    "prev_v", "prev_w",  # the action applied last step (after the safety filter)
)


def obs_dim(p: EnvParams) -> int:
    return p.n_rays + len(TAIL) + int(p.observe_stuck)


def column(p: EnvParams, name: str) -> int:
    """Index of a named observation column ("lidar_k", one of TAIL, or "stuck" with env.observe_stuck)."""
    if name.startswith("lidar_"):
        return int(name[6:])
    if name == "stuck":
        if not p.observe_stuck:
            raise ValueError("column 'stuck': only with env.observe_stuck")
        return p.n_rays + len(TAIL)
    return p.n_rays + TAIL.index(name)


def neighbours(n: int) -> jax.Array:
    """(N, 2) ring neighbours (i-1, i+1) of each robot."""
    i = jnp.arange(n)
    return jnp.stack([(i - 1) % n, (i + 1) % n], -1)


def centroid(pose: jax.Array) -> jax.Array:
    return jnp.mean(pose[:, :2], axis=0)


def relative(pose: jax.Array, points: jax.Array):
    """Distance and bearing in the robot frame from one pose (3,) to points (..., 2)."""
    d = points - pose[:2]
    dist = safe_norm(d)
    # atan2's gradient is 0/0 at coincident points; the bearing is defined as 0 there.
    x = jnp.where(dist > 0.0, d[..., 0], 1.0)
    return dist, jnp.where(dist > 0.0, wrap_angle(jnp.arctan2(d[..., 1], x) - pose[2]), 0.0)


def scan(state: EnvState, p: EnvParams) -> jax.Array:
    """(N, R) lidar ranges; every robot sees walls, obstacles, dynamic obstacles and the others."""
    o = state.obstacles
    n = p.n_robots
    circ_c = jnp.concatenate([o.circle_pos, o.dyn_pos, state.pose[:, :2]], 0)  # (C+M+N, 2)
    circ_r = jnp.concatenate([o.circle_r, o.dyn_r, jnp.full((n,), p.robot_radius)], 0)
    base = jnp.concatenate([o.circle_mask, o.dyn_mask, jnp.ones((n,), bool)], 0)
    not_self = jnp.arange(circ_c.shape[0])[None, :] != (o.circle_pos.shape[0] + o.dyn_pos.shape[0]
                                                          + jnp.arange(n))[:, None]  # (N, C+M+N)
    cast = jax.vmap(lidar_scan, in_axes=(0, None, None, None, None, 0, None, None, None, None, None, None))
    return cast(state.pose, p.n_rays, p.arena_half, circ_c, circ_r, base & not_self,
                o.seg_a, o.seg_b, o.seg_mask, o.seg_rect, p.lidar_min, p.lidar_max)


def nearest_obstacle(pose, ranges, nbr_xy, p: EnvParams):
    """Distance and bearing of the closest scan hit that is not one of the two neighbours."""
    rel = wrap_angle(jnp.arange(p.n_rays) * (2.0 * jnp.pi / p.n_rays))
    hits = pose[:2] + ranges[:, None] * ray_directions(pose[2], p.n_rays)  # (R, 2)
    gap = hits[:, None, :] - nbr_xy[None, :, :]  # (R, 2, 2)
    d2 = dot2(gap, gap)  # (R, 2)
    near_nbr = (d2[:, 0] < p.neighbour_skip ** 2) | (d2[:, 1] < p.neighbour_skip ** 2)
    masked = jnp.where((ranges < p.lidar_max) & ~near_nbr, ranges, p.lidar_max)
    d = jnp.min(masked)
    # Bearing of the first ray at that range; two plain reductions are cheaper than argmin on CPU.
    a = jnp.min(jnp.where(masked <= d, rel, 4.0))
    return d, jnp.where(d < p.lidar_max, a, 0.0)


def observe(state: EnvState, p: EnvParams, ranges: jax.Array):
    """(N, obs_dim) observations and the (N,) nearest-obstacle distances used by the reward."""
    xy = state.pose[:, :2]
    nbr_xy = xy[neighbours(p.n_robots)]  # (N, 2, 2)
    target = state.target
    d_ct = safe_norm(centroid(state.pose) - target)

    def one(pose, scan_i, nbrs, prev, stuck):
        d_n, a_n = relative(pose, nbrs)  # (2,), (2,)
        d_t, a_t = relative(pose, target)
        d_o, a_o = nearest_obstacle(pose, scan_i, nbrs, p)
        tail = [d_n[0], a_n[0], d_n[1], a_n[1], d_t, a_t, d_ct, d_o, a_o, state.d_ref, prev[0], prev[1]]
        if p.observe_stuck:
            tail.append(jnp.minimum(stuck.astype(scan_i.dtype) / p.stuck_steps, 1.0))  # S-paths count on
        return jnp.concatenate([scan_i, jnp.stack(tail)]), d_o

    return jax.vmap(one)(state.pose, ranges, nbr_xy, state.prev_action, state.stuck)


def perceived_points(obs: jax.Array, pose: jax.Array, p: EnvParams):
    """(N, 2, 2) neighbour positions and (N, 2) nearest obstacle point, from each robot's observation."""
    def at(d, a):
        ang = pose[:, 2] + obs[:, column(p, a)]
        r = obs[:, column(p, d)]
        return pose[:, :2] + r[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)

    nbrs = jnp.stack([at("d_nbr_prev", "a_nbr_prev"), at("d_nbr_next", "a_nbr_next")], 1)
    return nbrs, at("d_obs", "a_obs")
