"""The certified check after the NMPC (beyond the paper): a filtered action is sent only if a
lidar-only lower bound on the next clearance keeps the collision distance; otherwise the first
certified of a few fallbacks (half speed, then the policy's turn in place, which never moves the centre).

The bound, for one robot (proof and assumptions in docs/safety.md):
- every body is a union of discs of radius rho = body_radius (boxes and walls up to their
  corners, covered by corner_margin), so a body disc never meets a free ray segment [p, hit);
- a disc centre x in the sector of ray j (half-angle D/2 = pi/R) is then at least
  b_j = min(r_j, rho / sin(D/2)) from p, or it would lie within rho of ray j's free segment;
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
    b = jnp.where(ranges <= p.lidar_min, 0.0, jnp.minimum(ranges, reach))  # (R,)
    bearing = jnp.abs(wrap_angle(jnp.arange(n_rays) * (2.0 * half)))
    c = jnp.cos(jnp.clip(bearing - half, 0.0, jnp.pi))  # largest cos(psi) over each ray's sector
    delta = jnp.maximum(v, 0.0) * p.dt
    s = jnp.maximum(b, delta * c)  # the closest admissible distance from p in the sector
    d = jnp.sqrt(jnp.maximum(s * s - 2.0 * s * delta * c + delta * delta, 0.0))
    return jnp.min(d) - p.body_radius - p.corner_margin - p.other_speed * p.dt


def certify(a: jax.Array, ranges: jax.Array, p: FilterParams):
    """The action to send for one robot: `a` (2,) if certified, else the first certified fallback.

    Fallbacks in order: half speed with the same turn, then the same turn in place (speed 0), which
    keeps the centre where it is and so is always admissible. Turning as the policy asks, rather than
    toward the longest ray, lets the policy steer out: a robot facing the longest ray would otherwise
    stop for good (with that rule 7.4% of 1,000 trials ended stuck, with this one 2.5%;
    docs/safety.md).
    Returns (action (2,), fallback index: 0 = `a`).
    """
    candidates = jnp.stack([a, a * jnp.array([0.5, 1.0]), a * jnp.array([0.0, 1.0])])  # (3, 2)
    ok = jax.vmap(lambda c: clearance_bound(ranges, c[0], p) >= p.collision_dist)(candidates)
    ok = ok.at[2].set(True)
    k = jnp.argmax(ok)
    return candidates[k], k
