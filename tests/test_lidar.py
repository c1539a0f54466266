"""Lidar against an independent exact reference: shapely line intersections in float64."""

import jax
import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon

from jaxform import env
from jaxform.env.geometry import ray_arena, ray_circle, ray_directions, ray_segment, wrap_angle
from jaxform.env.observation import scan
from jaxform.env.formation import reset_state

# A 2048-gon deviates from its circle by r(1 - cos(pi/2048)) < 4e-7 m.
QUAD_SEGS = 512


def cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def reference_scan(state, p):
    """(N, R) ranges and (N, R) graze flags, from shapely, for every robot of one state."""
    s = jax.tree.map(np.asarray, state)
    o = s.obstacles
    h = p.arena_half
    bodies = [LineString([(-h, -h), (h, -h), (h, h), (-h, h), (-h, -h)])]
    discs = []
    for c, r, m in list(zip(o.circle_pos, o.circle_r, o.circle_mask)) + list(zip(o.dyn_pos, o.dyn_r, o.dyn_mask)):
        if m:
            discs.append((np.float64(c), float(r), None))
    for a, b, m in zip(o.seg_a, o.seg_b, o.seg_mask):
        if m:
            bodies.append(LineString([a, b]))
    rects = [Polygon(np.float64(o.seg_a[k:k + 4])) for k in range(0, len(o.seg_a), 4) if o.seg_rect[k] and o.seg_mask[k]]
    n = p.n_robots
    for j in range(n):
        discs.append((np.float64(s.pose[j, :2]), p.robot_radius, j))
    out = np.zeros((n, p.n_rays))
    graze = np.zeros((n, p.n_rays), bool)
    for i in range(n):
        origin = np.float64(s.pose[i, :2])
        dirs = np.asarray(ray_directions(s.pose[i, 2], p.n_rays), np.float64)  # (R, 2)
        rays = shapely.linestrings(np.stack([np.broadcast_to(origin, dirs.shape), origin + 20.0 * dirs], 1))
        geoms = bodies + [Point(c).buffer(r, quad_segs=QUAD_SEGS).exterior for c, r, owner in discs if owner != i]
        best = np.full(p.n_rays, 20.0)
        for g in geoms:
            pts, idx = shapely.get_coordinates(shapely.intersection(rays, g), return_index=True)
            if len(idx):
                np.minimum.at(best, idx, np.linalg.norm(pts - origin, axis=1))
        for c, r, owner in discs:
            if owner == i:
                continue
            if np.linalg.norm(origin - c) <= r:
                best[:] = 0.0  # a sensor inside a body sees nothing beyond it (jaxform's convention)
            # Near-tangent rays are ill-conditioned in float32 (t moves like sqrt(eps)).
            perp = np.abs(cross(dirs.T, c - origin))
            graze[i] |= (np.abs(perp - r) < 2e-3) & (dirs @ (c - origin) > 0)
        if any(r.covers(Point(origin)) for r in rects) or np.any(np.abs(origin) >= h):
            best[:] = 0.0  # inside or on a box, a wall section, or the arena's walls: the same convention
        for g in bodies[1:]:
            a, b = np.asarray(g.coords)
            graze[i] |= np.minimum(np.abs(cross(dirs.T, a - origin)), np.abs(cross(dirs.T, b - origin))) < 2e-3
        out[i] = np.clip(best, p.lidar_min, p.lidar_max)
    return out, graze


SCENARIOS = [
    dict(n_robots=3, n_static_min=3, n_static_max=3),
    dict(n_robots=4, n_static_min=4, n_static_max=8, static_kinds=("cylinder", "box", "wall"),
         n_dynamic_min=3, n_dynamic_max=4),
    dict(n_robots=6, n_static_min=5, n_static_max=6, static_kinds=("box", "wall"), n_dynamic_min=2,
         n_dynamic_max=2, start="in_formation"),
]


@pytest.mark.parametrize("kw", SCENARIOS)
def test_lidar_matches_shapely(kw):
    p = env.EnvParams(**kw, lidar_max=5.0)  # beyond the 3.5 m sensor, so more hits are checked
    keys = jax.random.split(jax.random.PRNGKey(7), 25)  # 3,000-6,000 rays per scene, each against shapely
    states = jax.jit(jax.vmap(reset_state, (0, None)), static_argnums=1)(keys, p)
    # Move the robots off their start layout so robots see each other at all ranges.
    jitter = jax.random.uniform(jax.random.PRNGKey(1), states.pose.shape, minval=-0.6, maxval=0.6)
    states = states.replace(pose=states.pose + jitter)
    ranges = np.asarray(jax.jit(jax.vmap(scan, (0, None)), static_argnums=1)(states, p))
    checked = 0
    for b in range(len(keys)):
        ref, graze = reference_scan(jax.tree.map(lambda x: x[b], states), p)
        ok = ~graze
        np.testing.assert_allclose(ranges[b][ok], ref[ok], atol=1e-5, rtol=0)
        checked += ok.sum()
    assert checked > 0.95 * len(keys) * p.n_robots * p.n_rays


@pytest.mark.parametrize("unroll_max", [0, 10**9])
def test_lidar_unrolled_and_vectorised_give_the_same_ranges(monkeypatch, unroll_max):
    """The scan loops over a kind's shapes up to geometry.UNROLL_MAX and vmaps over them above it; each
    way, forced for every kind, matches the default to the last bit or two of float32 (XLA fuses the two
    layouts differently; shapely checks the default above, which vectorises kw1's 64 segment slots and
    loops over its circles)."""
    from jaxform.env import geometry

    p = env.EnvParams(**SCENARIOS[1])
    states = jax.jit(jax.vmap(reset_state, (0, None)), static_argnums=1)(jax.random.split(jax.random.PRNGKey(3), 8), p)
    assert states.obstacles.seg_a.shape[1] > geometry.UNROLL_MAX  # the default vectorises the segments
    cast = lambda: np.asarray(jax.jit(jax.vmap(lambda s: scan(s, p)))(states))  # noqa: E731 (a new trace each call)
    default = cast()
    monkeypatch.setattr(geometry, "UNROLL_MAX", unroll_max)
    np.testing.assert_allclose(cast(), default, rtol=3e-7, atol=0)
    assert np.mean(default < p.lidar_max) > 0.2  # and the scenes are not empty


def test_a_sensor_centred_in_a_box_reads_the_minimum_range(state_factory):
    """The issue's case: a robot at (0, 0), heading 0, in an axis-aligned 0.5 m box read 0.25 m on ray 0
    and 0.354 m on ray 5 (the box's inner sides); the convention is 0.12 m on every ray, as inside a circle."""
    p = env.EnvParams(n_robots=3, n_static_min=1, n_static_max=1, static_kinds=("box",))
    s = state_factory(p, [[0.0, 0.0, 0.0], [3.0, 3.0, 0.0], [-3.0, 3.0, 0.0]], rects=[(0.0, 0.0, 0.5, 0.5, 0.0)])
    r = np.asarray(scan(s, p))
    np.testing.assert_array_equal(r[0], np.float32(p.lidar_min))
    assert np.all(r[1:] > 1.0)  # the others, outside, see it and the walls


# (body, sensor offset from the body's centre: inside, on, just outside). "On" is exact where float32 holds
# the surface point (radius 0.25); a robot's 0.105 m is not, so its "on" is 1e-6 m inside.
SENSOR_CASES = [
    ("cylinder", [0.1, 0.25, 0.26]), ("dynamic", [0.0, 0.25, 0.2501]), ("robot", [0.05, 0.104999, 0.11]),
    ("box", [0.0, 0.25, 0.251]), ("wall", [0.0, 0.11, 0.12]), ("arena", [0.5, 0.0, -0.001]),
]


@pytest.mark.parametrize("body,offsets", SENSOR_CASES)
def test_sensor_inside_on_and_just_outside_every_kind_of_body(state_factory, body, offsets):
    """A sensor inside or on a body reads the minimum range on every ray; just outside, the exact ranges
    (shapely in float64). The rectangles also rotated (30 degrees), the sensor offset along their axis."""
    p = env.EnvParams(n_robots=3, n_static_min=2, n_static_max=2, static_kinds=("cylinder", "box", "wall"),
                      n_dynamic_min=1, n_dynamic_max=1)
    far = [[3.0, 3.0, 0.0], [-3.0, 3.0, 0.0]]
    centre = np.array([1.0, -1.0], np.float32)
    for phi in ((0.0, np.pi / 6) if body in ("box", "wall") else (0.0,)):
        for k, off in enumerate(offsets):
            axis = np.array([np.cos(phi), np.sin(phi)], np.float32)
            kw = {"cylinder": dict(circles=[(1.0, -1.0, 0.25)]), "dynamic": dict(dynamic=[(1.0, -1.0, 0.25, 0.0, 0.0)]),
                  "box": dict(rects=[(1.0, -1.0, 0.5, 0.5, phi)]), "wall": dict(rects=[(1.0, -1.0, 2.0, 0.22, phi)]),
                  "robot": {}, "arena": {}}[body]
            if body == "wall":  # across the wall's thickness
                axis = np.array([-np.sin(phi), np.cos(phi)], np.float32)
            xy = centre + off * axis
            if body == "arena":
                xy = np.array([p.arena_half + off, 0.0], np.float32)
            pose = [[float(xy[0]), float(xy[1]), 0.3]] + far
            if body == "robot":  # another robot at the centre
                pose = [[float(xy[0]), float(xy[1]), 0.3], [1.0, -1.0, 0.0], far[1]]
            s = state_factory(p, pose, **kw)
            got = np.asarray(scan(s, p))[0]
            want, graze = reference_scan(s, p)
            if k < 2:  # inside, on
                np.testing.assert_array_equal(got, np.float32(p.lidar_min), err_msg=f"{body} phi={phi:.2f} offset {off}")
            else:
                assert np.any(got > 2 * p.lidar_min) and np.any(got == np.float32(p.lidar_min))
            np.testing.assert_allclose(got[~graze[0]], want[0][~graze[0]], atol=1e-5, err_msg=f"{body} offset {off}")


def test_ray_primitives_by_hand():
    o = np.array([0.0, 0.0], np.float32)
    u = np.array([1.0, 0.0], np.float32)
    assert float(ray_circle(o, u, np.array([2.0, 0.0]), 0.5, True)) == pytest.approx(1.5)
    assert float(ray_circle(o, u, np.array([-2.0, 0.0]), 0.5, True)) == np.inf  # behind
    assert float(ray_circle(o, u, np.array([2.0, 0.0]), 0.5, False)) == np.inf  # masked
    assert float(ray_circle(o, u, np.array([0.1, 0.0]), 0.5, True)) == 0.0  # inside
    assert float(ray_segment(o, u, np.array([1.0, -1.0]), np.array([1.0, 1.0]), True)) == pytest.approx(1.0)
    assert float(ray_segment(o, u, np.array([1.0, 0.5]), np.array([1.0, 1.0]), True)) == np.inf
    assert float(ray_segment(o, u, np.array([1.0, 0.0]), np.array([2.0, 0.0]), True)) == np.inf  # parallel
    assert float(ray_arena(np.array([1.0, 2.0]), u, 5.0)) == pytest.approx(4.0)
    assert float(ray_arena(np.array([4.0, 2.0]), -u, 5.0)) == pytest.approx(9.0)  # (on the walls: the scan's test)
    d = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4)], np.float32)
    assert float(ray_arena(np.array([0.0, 0.0]), d, 5.0)) == pytest.approx(5 * np.sqrt(2), rel=1e-6)


def test_wrap_angle_half_open():
    a = np.array([np.pi, -np.pi, 3 * np.pi, 0.1, -0.1, 2 * np.pi + 0.5], np.float32)
    w = np.asarray(wrap_angle(a))
    assert np.all(w > -np.pi) and np.all(w <= np.pi + 1e-6)
    np.testing.assert_allclose(w, [np.pi, np.pi, np.pi, 0.1, -0.1, 0.5], atol=1e-5)
