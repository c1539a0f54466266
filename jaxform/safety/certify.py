"""The certified check after the NMPC (beyond the paper): a filtered action is sent only if a
lidar-only lower bound on the next clearance keeps the collision distance; otherwise the first
certified of a few fallbacks (half speed, then a turn in place away from the nearest return, which never
moves the centre).

The bound, for one robot (proof and assumptions in docs/safety.md):
- every body is a union of discs of radius rho = body_radius (boxes and walls up to their
  corners, covered by corner_margin), so a body disc never meets a free ray segment [p, hit);
- a disc centre x in the sector of ray j (half-angle D/2 = pi/R) lies outside the rho-capsule around
  ray j's free segment [p, hit), so it is at least b_j from p: the larger of min(r_j, rho / sin(D/2))
  (the capsule's sides) and the far crossing of the sector's edge with the rho-disc around the hit;
- after moving delta = v dt along the heading, |x - p'| >= min over s >= b_j and bearings in the
  sector of sqrt(s^2 - 2 s delta cos(psi) + delta^2);
- other bodies move at most other_speed * dt during the step.
So clearance(p') >= min_j |x - p'| - rho - corner_margin - other_speed dt.

The dodge (with `filter.prediction` oracle or scan, beyond the paper): the bound keeps a robot that moves
safe, but a robot held in place can still be driven into by a body that does not yield. Given the
velocity of the body under the nearest obstacle point (or, with dodge_rays, under each return), each
candidate action is held for dodge_steps (with dodge_turns, some turn in place first and then drive) and
scored by its smallest predicted distance to those points that move, at constant velocity (with
dodge_bounce, turning back off the arena's walls; with dodge_box, also by how far it leaves the state
box). When the chosen action passes closer than collision_dist + dodge_margin to a moving point, the
certified candidate with the best score is sent instead; with dodge_hold, also for that many steps after,
while it scores better than the chosen action (with dodge_release, and the chosen action's pass is still
within dodge_release of the trigger). Every candidate sent is still certified (or a turn in
place), so the guarantee holds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..env.geometry import wrap_angle
from .nmpc import rollout
from .params import FilterParams


def clearance_bound(ranges: jax.Array, v: jax.Array, p: FilterParams) -> jax.Array:
    """Lower bound on the clearance after driving at speed v (>= 0) for one step; ranges (R,)."""
    n_rays = ranges.shape[0]
    half = jnp.pi / n_rays  # half the angle between rays
    reach = p.body_radius / jnp.sin(half)  # a rho-disc closer than this cannot hide between two rays
    # A disc whose centre is within rho of the hit point would have stopped the ray before it: along
    # the sector's edge (the worst bearing) the centre is past the far crossing of that rho-disc.
    across = ranges * jnp.sin(half)  # the hit's distance from the sector's edge
    cap = jnp.where(across < p.body_radius,
                    ranges * jnp.cos(half) + jnp.sqrt(jnp.maximum(p.body_radius**2 - across**2, 0.0)), 0.0)
    b = jnp.where(ranges <= p.lidar_min, 0.0, jnp.maximum(jnp.minimum(ranges, reach), cap))  # (R,)
    bearing = jnp.abs(wrap_angle(jnp.arange(n_rays) * (2.0 * half)))
    c = jnp.cos(jnp.clip(bearing - half, 0.0, jnp.pi))  # largest cos(psi) over each ray's sector
    delta = jnp.maximum(v, 0.0) * p.dt
    s = jnp.maximum(b, delta * c)  # the closest admissible distance from p in the sector
    d = jnp.sqrt(jnp.maximum(s * s - 2.0 * s * delta * c + delta * delta, 0.0))
    return jnp.min(d) - p.body_radius - p.corner_margin - p.other_speed * p.dt


def positions(pose: jax.Array, plans: jax.Array, p: FilterParams) -> jax.Array:
    """(K, S, 2) where the robot at pose (3,) is over the next S steps under each of plans (K, S, 2)."""
    return jax.vmap(lambda u: rollout(pose, u, p.dt)[1:, :2])(plans)


def bounce(x: jax.Array, lim: jax.Array) -> jax.Array:
    """x (..., 2) folded into [-lim, lim] per coordinate: where a point that moves straight to x would be
    if it turned back elastically off walls at +-lim (a triangle wave of period 4 lim)."""
    y = jnp.mod(x + lim, 4.0 * lim)
    return jnp.where(y > 2.0 * lim, 4.0 * lim - y, y) - lim


def predicted_gap(xs: jax.Array, points: jax.Array, velocities: jax.Array, p: FilterParams, walls=None):
    """(K,) smallest distance between the held positions xs (K, S, 2) and the points (P, 2) that move,
    each at its velocity (P, 2); inf if none moves (near a static point the bound alone keeps the robot
    safe). walls: None (straight on), or where the points turn back off the arena's walls (|x|, |y|;
    filter.dodge_bounce); a point already beyond it turns back where it is."""
    k = jnp.arange(1, xs.shape[1] + 1, dtype=xs.dtype)[:, None, None] * p.dt  # (S, 1, 1)
    where = points[None] + k * velocities[None]  # (S, P, 2)
    if walls is not None:
        where = bounce(where, jnp.maximum(walls, jnp.abs(points)))
    gap = xs[:, :, None, :] - where[None]  # (K, S, P, 2)
    dist = jnp.sqrt(jnp.sum(gap * gap, -1) + 1e-12)
    moves = jnp.sum(velocities * velocities, -1) > 1e-4  # (P,)
    return jnp.min(jnp.where(moves, dist, jnp.inf), (-2, -1))


def box_gap(xs: jax.Array, p: FilterParams) -> jax.Array:
    """(K,) the held positions xs (K, S, 2) against the state box (the arena the NMPC keeps the robots
    in), on the dodge's scale: collision_dist + dodge_margin (the dodge's trigger) on the box's edge,
    less how far the positions leave it. A robot pressed against a wall is held there by the bound
    (the wall's returns count as bodies that may move at other_speed), so a dodge that leaves the
    box trades a pass by a body for a trap (docs/safety.md, "Dodging into the walls")."""
    inside = p.state_box - jnp.max(jnp.abs(xs), -1)  # (K, S) > 0 inside the box
    return jnp.min(inside, -1) + p.collision_dist + p.dodge_margin


def dodge_plans(a: jax.Array, p: FilterParams) -> jax.Array:
    """(9 + 2 len(dodge_turns), S, 2) the dodge's candidates over S = dodge_steps: the filtered action,
    then full and half speed straight or turning either way, and turns in place either way, each held;
    then, for each m in dodge_turns, a turn in place either way for m steps and full speed straight after.
    A held action cannot turn a robot that faces the body away from it in time (a half turn takes
    4.2 s at w_max), and a held turn in place scores the same either way; turning first and driving
    after says which way to turn."""
    v, w, steps = p.v_max, p.w_max, p.dodge_steps
    fixed = jnp.array([[v, 0.0], [v, w], [v, -w], [0.5 * v, w], [0.5 * v, -w], [0.0, w], [0.0, -w], [0.5 * v, 0.0]])
    held = jnp.concatenate([a[None], fixed.astype(a.dtype)], 0)  # (9, 2)
    plans = [jnp.broadcast_to(held[:, None], (9, steps, 2))]
    for m in p.dodge_turns:
        turning = (jnp.arange(steps) < m)[:, None]  # (S, 1)
        plans += [jnp.where(turning, jnp.array([0.0, s * w]), jnp.array([v, 0.0]))[None].astype(a.dtype)
                  for s in (1.0, -1.0)]
    return jnp.concatenate(plans, 0)


def certify(a: jax.Array, ranges: jax.Array, p: FilterParams, threat=None, walls=None, hold=None):
    """The action to send for one robot: `a` (2,) if certified, else the first certified fallback.

    Fallbacks in order: half speed with the same turn, then a turn in place (speed 0), which keeps the
    centre where it is and so is always admissible. The turn is toward the bearing opposite the nearest
    return, at escape_gain x the heading error (clipped to w_max): once the robot faces away, driving
    forward moves it off the shell the check keeps around every return, and the policy steers on from
    there. Turning as the policy asked instead left 14.9% of 1,000 trials among cylinders stuck, the policy
    turning left and right in front of the obstacle (docs/safety.md).
    threat: None, or (pose (3,), points (P, 2), velocities (P, 2)): the nearest obstacle point (P = 1) or
    every return (filter.dodge_rays) and the velocities of the bodies under them, for the dodge (module
    docstring). walls: with filter.dodge_bounce, where the predicted points turn back (`predicted_gap`).
    hold: with filter.dodge_hold, the steps left () of the hold after the last triggered dodge: while
    > 0 the best candidate is sent whenever it scores better than the chosen action, triggered or not
    (with dodge_release, only while the chosen action passes within the trigger + dodge_release).
    Returns (action (2,), fallback index: 0 = `a`, 1 half speed, 2 the turn in place, 3 a dodge, 4 a
    dodge held on after its trigger).
    """
    n_rays = ranges.shape[0]
    away = jnp.argmin(ranges) * (2.0 * jnp.pi / n_rays) + jnp.pi  # bearing opposite the nearest return
    turn = jnp.clip(p.escape_gain * wrap_angle(away), -p.w_max, p.w_max)
    candidates = jnp.stack([a, a * jnp.array([0.5, 1.0]), jnp.stack([jnp.zeros_like(turn), turn])])  # (3, 2)
    # The turn in place needs no bound: it keeps the centre, so it is always admissible.
    ok = jax.vmap(lambda c: clearance_bound(ranges, c[0], p) >= p.collision_dist)(candidates[:2])
    k = jnp.argmax(jnp.append(ok, True))
    if threat is None:
        return candidates[k], k
    pose, points, velocities = threat
    if points.shape[0] > p.dodge_points:  # score only the nearest returns that move: the cost is K x S x P
        gap = points - pose[:2]
        near = jnp.where(jnp.sum(velocities * velocities, -1) > 1e-4, jnp.sum(gap * gap, -1), jnp.inf)  # (P,)
        pick = jax.lax.top_k(-near, p.dodge_points)[1]
        points, velocities = points[pick], jnp.where(jnp.isfinite(near[pick])[:, None], velocities[pick], 0.0)
    plans = dodge_plans(candidates[k], p)  # (K, S, 2), the chosen action held first
    dodges = plans[:, 0]  # (K, 2) what each sends now
    xs = positions(pose, plans, p)  # (K, S, 2)
    gaps = predicted_gap(xs, points, velocities, p, walls)  # (K,), inf unless a point moves
    # with dodge_box, a candidate that leaves the state box scores as a pass that close (box_gap)
    score = jnp.minimum(gaps, box_gap(xs, p)) if p.dodge_box else gaps
    # A turn in place keeps the centre; everything that moves it must pass the bound (the chosen one has).
    fine = (dodges[:, 0] <= 0.0) | jax.vmap(lambda c: clearance_bound(ranges, c[0], p) >= p.collision_dist)(dodges)
    score = jnp.where(fine.at[0].set(True), score, -jnp.inf)  # (K,)
    best = jnp.argmax(score)  # ties keep the chosen action
    # only a body that moves triggers the dodge; the box only weighs where it goes
    triggered = gaps[0] < p.collision_dist + p.dodge_margin
    better = score[best] > score[0]
    held = better & ~triggered & (hold > 0) if hold is not None else False
    if hold is not None and p.dodge_release > 0:  # held only while the chosen action's pass is within the release band
        held = held & (gaps[0] < p.collision_dist + p.dodge_margin + p.dodge_release)
    dodge = triggered & better
    return jnp.where(dodge | held, dodges[best], candidates[k]), jnp.where(dodge, 3, jnp.where(held, 4, k))


def next_hold(hold: jax.Array, fallback: jax.Array, p: FilterParams) -> jax.Array:
    """The hold's steps left after a step that sent `fallback` (any shape): dodge_hold after a triggered
    dodge, one less otherwise (a held dodge does not renew it, so the robot returns to the policy)."""
    return jnp.where(fallback == 3, p.dodge_hold, jnp.maximum(hold - 1, 0)).astype(jnp.int32)
