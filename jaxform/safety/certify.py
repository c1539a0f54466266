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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..env.geometry import wrap_angle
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


def certify(a: jax.Array, ranges: jax.Array, p: FilterParams):
    """The action to send for one robot: `a` (2,) if certified, else the first certified fallback.

    Fallbacks in order: half speed with the same turn, then a turn in place (speed 0), which keeps the
    centre where it is and so is always admissible. The turn is toward the bearing opposite the nearest
    return, at escape_gain x the heading error (clipped to w_max): once the robot faces away, driving
    forward moves it off the shell the check keeps around every return, and the policy steers on from
    there. Turning as the policy asked instead left 14.9% of 1,000 trials among cylinders stuck, the policy
    turning left and right in front of the obstacle (docs/safety.md).
    Returns (action (2,), fallback index: 0 = `a`, 1 half speed, 2 the turn in place).
    """
    n_rays = ranges.shape[0]
    away = jnp.argmin(ranges) * (2.0 * jnp.pi / n_rays) + jnp.pi  # bearing opposite the nearest return
    turn = jnp.clip(p.escape_gain * wrap_angle(away), -p.w_max, p.w_max)
    candidates = jnp.stack([a, a * jnp.array([0.5, 1.0]), jnp.stack([jnp.zeros_like(turn), turn])])  # (3, 2)
    # The turn in place needs no bound: it keeps the centre, so it is always admissible.
    ok = jax.vmap(lambda c: clearance_bound(ranges, c[0], p) >= p.collision_dist)(candidates[:2])
    k = jnp.argmax(jnp.append(ok, True))
    return candidates[k], k
