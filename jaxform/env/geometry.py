"""Closed-form geometry: ray casts and clearances. Never marches along a ray.

Each primitive handles one ray (or point) against one shape; `vmap` lifts it over shapes, rays
and robots. A miss returns +inf so that `min` composes hits across shape kinds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

INF = jnp.inf


def wrap_angle(a: jax.Array) -> jax.Array:
    """Wrap to (-pi, pi]."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2.0 * jnp.pi)


def cross2(a: jax.Array, b: jax.Array) -> jax.Array:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def dot2(a: jax.Array, b: jax.Array) -> jax.Array:
    """2-D dot product as elementwise ops: under vmap, jnp.dot becomes a batched dot_general
    that XLA CPU does not fuse, about twice slower for the whole step."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def safe_norm(v: jax.Array, axis: int = -1) -> jax.Array:
    """Euclidean norm whose gradient stays finite at zero (coincident bodies)."""
    sq = dot2(v, v) if v.shape[axis] == 2 and axis in (-1, v.ndim - 1) else jnp.sum(v * v, axis=axis)
    pos = sq > 0.0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


# --- one ray against one shape -------------------------------------------------------------

def ray_circle(o: jax.Array, u: jax.Array, c: jax.Array, r: jax.Array, mask: jax.Array) -> jax.Array:
    """Distance along the unit ray o + t u to the circle (c, r); 0 from inside, inf on a miss."""
    oc = o - c  # (2,)
    b = dot2(u, oc)
    cc = dot2(oc, oc) - r * r
    # b^2 - cc cancels in float32 for far circles (1e-5 m errors at 5 m); the perpendicular
    # offset gives the same discriminant from small numbers.
    perp = oc - b * u
    disc = r * r - dot2(perp, perp)
    hit = (disc >= 0.0) & (b < 0.0)
    t0 = -b - jnp.sqrt(jnp.where(hit, disc, 1.0))  # the inner where keeps sqrt'(0) = inf out of grads
    t = jnp.where(cc <= 0.0, 0.0, jnp.where(hit, t0, INF))
    return jnp.where(mask, t, INF)


def ray_segment(o: jax.Array, u: jax.Array, a: jax.Array, b: jax.Array, mask: jax.Array) -> jax.Array:
    """Distance along the unit ray o + t u to the segment [a, b]; inf on a miss or when parallel."""
    e = b - a
    ao = a - o
    denom = cross2(u, e)
    ok = jnp.abs(denom) > 1e-12
    inv = 1.0 / jnp.where(ok, denom, 1.0)
    t = cross2(ao, e) * inv
    s = cross2(ao, u) * inv
    hit = ok & (t >= 0.0) & (s >= 0.0) & (s <= 1.0) & mask
    return jnp.where(hit, t, INF)


def ray_arena(o: jax.Array, u: jax.Array, half: jax.Array) -> jax.Array:
    """Distance along the ray from inside the square [-half, half]^2 to its boundary (a sensor on or
    beyond it reads r_min: lidar_scan)."""
    # Per axis the exit is at +half for u > 0 and -half for u < 0; a zero component never exits.
    wall = jnp.where(u >= 0.0, half, -half)
    safe_u = jnp.where(u == 0.0, 1.0, u)
    t = jnp.where(u == 0.0, INF, (wall - o) / safe_u)
    return jnp.maximum(jnp.min(t), 0.0)


# --- one point against one shape: clearance to the body surface ----------------------------

def point_segment_dist(p: jax.Array, a: jax.Array, b: jax.Array, mask: jax.Array) -> jax.Array:
    e = b - a
    s = jnp.clip(dot2(p - a, e) / jnp.maximum(dot2(e, e), 1e-12), 0.0, 1.0)
    return jnp.where(mask, safe_norm(p - (a + s * e)), INF)


def point_circle_dist(p: jax.Array, c: jax.Array, r: jax.Array, mask: jax.Array) -> jax.Array:
    """Signed distance to the circle's surface (negative inside)."""
    return jnp.where(mask, safe_norm(p - c) - r, INF)


def point_arena_dist(p: jax.Array, half: jax.Array) -> jax.Array:
    return jnp.min(half - jnp.abs(p))


def inside_rectangle(p: jax.Array, a: jax.Array, b: jax.Array, rect: jax.Array) -> jax.Array:
    """() bool: p is inside or on one of the closed rectangles among the segments a, b (S, 2) (S a multiple
    of 4): those k with rect[4k], whose sides are 4k..4k+3 counter-clockwise, so the inside is left of each."""
    if a.shape[0] == 0:
        return jnp.zeros((), bool)
    left = (cross2(b - a, p - a) >= 0.0).reshape(-1, 4)  # (K, 4) on or left of each side
    return jnp.any(jnp.all(left, 1) & rect.reshape(-1, 4)[:, 0])


# --- lifted over rays ----------------------------------------------------------------------
# Shape counts are static. Up to UNROLL_MAX shapes of a kind (the circles include the other robots), a
# Python loop over them keeps every op an elementwise update of the (R,) ranges. Above it the unrolled
# program grows with the count: 8 mixed obstacles (64 segment slots) compiled in 17 s and ran 2.6x
# slower than vmapping over the shapes and taking a min (5.6 s to compile), 32 slots 1.2x slower
# (docs/notes.md, Speed). For the few shapes of the paper's scenarios the two
# were within that machine's noise (+-20%), so they keep the loop. The two ways agree to the last bit
# or two of float32 (XLA fuses them differently; tests/test_lidar.py).
UNROLL_MAX = 16

def ray_directions(theta: jax.Array, n_rays: int) -> jax.Array:
    """(R, 2) unit vectors of equiangular rays starting at the heading (one sin/cos per pose)."""
    ang = jnp.arange(n_rays) * (2.0 * jnp.pi / n_rays)
    base = jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)  # constant-folded by XLA
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c * base[:, 0] - s * base[:, 1], s * base[:, 0] + c * base[:, 1]], -1)


def lidar_scan(pose, n_rays, half, circ_c, circ_r, circ_m, seg_a, seg_b, seg_m, seg_rect, r_min, r_max) -> jax.Array:
    """(R,) ranges of one robot's scan against the arena, circles (C,) and segments (S,), clipped. seg_rect (S,)
    marks the sides of closed rectangles (inside_rectangle): from inside or on one every ray reads r_min,
    as inside a circle."""
    o = pose[:2]
    dirs = ray_directions(pose[2], n_rays)  # (R, 2)
    over_rays = lambda f: jax.vmap(f, (None, 0, None, None, None))  # noqa: E731
    t = jax.vmap(ray_arena, (None, 0, None))(o, dirs, half)
    for ray_shape, shapes in ((ray_circle, (circ_c, circ_r, circ_m)), (ray_segment, (seg_a, seg_b, seg_m))):
        n = shapes[0].shape[0]
        if n > UNROLL_MAX:
            t = jnp.minimum(t, jnp.min(jax.vmap(over_rays(ray_shape), (None, None, 0, 0, 0))(o, dirs, *shapes), 0))
        else:
            for k in range(n):
                t = jnp.minimum(t, over_rays(ray_shape)(o, dirs, *(x[k] for x in shapes)))
    # Once per scan, not per ray: the same test inside ray_arena made the stage-2 env 7x slower (XLA
    # fused the scan worse; 89k against 652k robot-steps/s at batch 4096, docs/notes.md).
    inside = inside_rectangle(o, seg_a, seg_b, seg_rect & seg_m) | jnp.any(jnp.abs(o) >= half)
    t = jnp.where(inside, 0.0, t)
    return jnp.clip(t, r_min, r_max)
