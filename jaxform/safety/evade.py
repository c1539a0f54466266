"""Evasion of moving obstacles, from the robot's own lidar (beyond the paper; proof in docs/safety.md).

The certified check (certify.py) is passive: a robot never drives into a body, but an obstacle can still
drive into a robot that stands. This layer runs before it, in the certified mode, one robot at a time:

1. moving returns: each hit of the current scan is compared with the scan of `track_steps` steps ago,
   seen from that scan's pose. A static surface was already there (the old scan's two rays that bracket
   the hit's bearing saw it at no more than the hit's distance, up to `track_threshold`); a hit clearly
   nearer than what the old scan saw along its bearing is a body that moved in. Only ranges and the
   robot's own poses (odometry) are read, never the simulator's obstacle velocities.
2. the threat: each moving return is a point that may move at up to `obstacle_speed` in any direction
   (a reachable disc), so no velocity estimate has to be right.
3. escape: candidate headings are the lidar's ray bearings; a candidate turns to its ray at w_max on an arc
   at evade_turn_speed (turning in place for 3 s is what the stuck rule ends episodes on), then drives at
   v_max along it, no farther than the nearest return within two rays less the certified check's margins.
   Its margin is the smallest clearance to every threat's reachable disc over `evade_horizon` seconds,
   sampled every 2 dt and made conservative for the samples' gap and the body-disc radius. When holding
   the proposed action (after the certified check: a blocked drive is a stand) has a negative margin, the
   robot takes, of the candidates with a margin >= 0, the one nearest the escape it took last step (else
   the smallest turn); with none >= 0, the largest margin, if it beats holding the action.
The evasion's action still goes through the certified check, so it never drives into a static body.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..env.geometry import dot2, safe_norm, wrap_angle
from .params import FilterParams


def hit_points(pose: jax.Array, ranges: jax.Array) -> jax.Array:
    """(R, 2) world points of a scan's returns (the ray's end where nothing was hit)."""
    ang = pose[2] + jnp.arange(ranges.shape[0]) * (2.0 * jnp.pi / ranges.shape[0])
    return pose[:2] + ranges[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)


def moving_returns(pose, ranges, old_pose, old_ranges, lidar_max: float, threshold: float) -> jax.Array:
    """(R,) True where the current scan's return is nearer than the old scan saw along the same bearing."""
    n_rays = ranges.shape[0]
    rel = hit_points(pose, ranges) - old_pose[:2]  # (R, 2) from the old pose
    dist = safe_norm(rel)
    bearing = jnp.mod(jnp.arctan2(rel[:, 1], rel[:, 0]) - old_pose[2], 2.0 * jnp.pi)
    i0 = jnp.floor(bearing / (2.0 * jnp.pi / n_rays)).astype(jnp.int32) % n_rays
    seen = jnp.minimum(old_ranges[i0], old_ranges[(i0 + 1) % n_rays])  # the bracketing rays' nearer hit
    return (ranges < lidar_max) & (seen - dist > threshold)


def path_margins(x, tau, hits, threat, p: FilterParams) -> jax.Array:
    """(C,) the worst clearance of paths x (C, M, 2) at times tau (M,) to the threats' reachable discs:
    each threat return hits[j] (R, 2) may have moved up to obstacle_speed * tau in any direction."""
    gap = x[:, :, None, :] - hits[None, None, :, :]  # (C, M, R, 2)
    reach = safe_norm(gap) - p.obstacle_speed * tau[None, :, None]
    worst = jnp.min(jnp.where(threat[None, None, :], reach, jnp.inf), axis=(1, 2))  # (C,)
    # Between two samples the distance changes by at most (v_max + obstacle_speed) dtau / 2; a body is a
    # union of body_radius discs around its returns (certify.py).
    slack = 0.5 * (p.v_max + p.obstacle_speed) * (tau[1] - tau[0]) + p.body_radius + p.collision_dist
    return worst - slack


def candidate_paths(a, ranges, tau, p: FilterParams) -> jax.Array:
    """(R + 2, M, 2) robot-frame paths: for each ray k, turn to it at w_max on an arc at evade_turn_speed (a
    robot turning in place for 3 s would count as stuck), then drive along it at v_max no farther than its
    free range; then the action `a` held over the horizon (an arc); then standing."""
    n_rays = ranges.shape[0]
    ang = jnp.arange(n_rays) * (2.0 * jnp.pi / n_rays)
    dirs = jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)  # (R, 2)
    turn = jnp.abs(wrap_angle(ang)) / p.w_max  # (R,)
    # The free length along ray k: the nearest return within two rays of it, less what the certified
    # check keeps (collision distance, body disc, corners, another body's step), so that it lets it pass.
    fan = jnp.min(jnp.stack([jnp.roll(ranges, s) for s in (-2, -1, 0, 1, 2)]), 0)
    free = jnp.maximum(fan - p.collision_dist - p.body_radius - p.corner_margin - p.other_speed * p.dt, 0.0)  # (R,)
    travel = jnp.minimum(p.v_max * jnp.maximum(tau[None, :] - turn[:, None], 0.0), free[:, None])  # (R, M)
    side = jnp.sign(wrap_angle(ang))[:, None, None]  # (R, 1, 1) left or right
    bend = jax.vmap(lambda t: arc_points(p.evade_turn_speed, p.w_max, jnp.minimum(tau, t)))(turn)  # (R, M, 2)
    rays = bend * jnp.concatenate([jnp.ones_like(side), side], -1) + travel[..., None] * dirs[:, None, :]
    hold = arc_points(a[0], a[1], tau)  # (M, 2)
    return jnp.concatenate([rays, hold[None], jnp.zeros((1,) + hold.shape, hold.dtype)], 0)


def arc_points(v, w, tau) -> jax.Array:
    """(M, 2) positions at times tau of a unicycle from the origin, heading 0, holding (v, w)."""
    small = jnp.abs(w) < 1e-6
    w_ = jnp.where(small, 1.0, w)
    return jnp.stack([jnp.where(small, v * tau, v / w_ * jnp.sin(w_ * tau)),
                      jnp.where(small, 0.0, v / w_ * (1.0 - jnp.cos(w_ * tau)))], -1)


def evade(a, pose, ranges, old_pose, old_ranges, tracked, not_neighbour, heading, was_evading, p: FilterParams,
          lidar_max: float):
    """One robot's action after the evasion layer: a (2,) unchanged unless holding it would let a moving
    return's reachable disc within the collision distance over the horizon; then a safe escape (see the
    module's docstring), if one beats holding `a`. `heading` is the world heading of the escape taken last
    step, kept while `was_evading` so that the robot does not dither between a left and a right escape.
    Returns (action (2,), evading (bool), threats (R,) bool, escape heading (world))."""
    threat = tracked & not_neighbour & moving_returns(pose, ranges, old_pose, old_ranges, lidar_max,
                                                      p.track_threshold)
    n_rays = ranges.shape[0]
    ang = jnp.arange(n_rays) * (2.0 * jnp.pi / n_rays)
    hits = ranges[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)  # (R, 2) robot frame
    dtau = 2.0 * p.dt
    tau = jnp.arange(int(round(p.evade_horizon / dtau)) + 1) * dtau  # (M,)
    margins = path_margins(candidate_paths(a, ranges, tau, p), tau, hits, threat, p)  # (R + 2,)
    psi = wrap_angle(ang)
    # Of the safe candidates (margin >= 0) the one nearest the escape already under way, else the smallest
    # turn, which keeps the robot on its way (and turning is slow at w_max); with none safe, the largest margin.
    best = jnp.max(margins[:n_rays])
    turn = jnp.where(was_evading, jnp.abs(wrap_angle(pose[2] + psi - heading)), jnp.abs(psi))
    k = jnp.argmin(jnp.where(margins[:n_rays] >= jnp.minimum(best, 0.0), turn, jnp.inf))
    w = jnp.clip(psi[k] / p.dt, -p.w_max, p.w_max)
    aligned = jnp.abs(psi[k]) <= p.w_max * p.dt
    a_escape = jnp.stack([jnp.where(aligned, p.v_max, p.evade_turn_speed), w]).astype(a.dtype)
    evading = (margins[n_rays] < 0.0) & (best > margins[n_rays])
    return jnp.where(evading, a_escape, a), evading, threat, wrap_angle(pose[2] + psi[k])


def near_neighbours(pose, ranges, nbrs, skip: float) -> jax.Array:
    """(R,) False on returns within `skip` of a neighbour's centre: the neighbours are robots of the
    formation, covered by the NMPC's neighbour terms and by the certified check, not threats."""
    gap = hit_points(pose, ranges)[:, None, :] - nbrs[None, :, :]  # (R, 2, 2)
    return ~jnp.any(dot2(gap, gap) < skip**2, axis=1)
