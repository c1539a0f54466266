"""Every reset is valid, for every scenario and N (property-based over keys; numpy checks)."""

import jax
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from jaxform import env
from jaxform.env.formation import reset_state
from jaxform.env.scenarios import formation_radius

SCENARIOS = {
    "stage1": dict(n_robots=3),
    "stage2": dict(n_robots=3, n_static_min=3, n_static_max=3),
    "mixed": dict(n_robots=5, n_static_min=4, n_static_max=8, static_kinds=("cylinder", "box", "wall")),
    "dynamic": dict(n_robots=4, n_dynamic_min=3, n_dynamic_max=4, n_static_max=2, n_static_min=2),
    "in_formation": dict(n_robots=8, start="in_formation", n_static_min=3, n_static_max=3),
    "three_corners": dict(n_robots=3, start="three_corners", n_static_min=3, n_static_max=3),
    "centerline": dict(n_robots=6, start="centerline", n_static_min=3, n_static_max=3),
    "collinear": dict(n_robots=7, start="collinear", n_static_min=3, n_static_max=3),
    "face_to_face": dict(n_robots=4, start="face_to_face", n_static_min=3, n_static_max=3),
    "spath": dict(n_robots=3, mode="path", n_static_min=3, n_static_max=3),
    "n8_mixed": dict(n_robots=8, n_static_min=4, n_static_max=8, static_kinds=("cylinder", "box", "wall"),
                     n_dynamic_min=3, n_dynamic_max=4),
}
_reset = {name: jax.jit(jax.vmap(reset_state, (0, None)), static_argnums=1) for name in SCENARIOS}


def seg_dist(p, a, b):
    e = b - a
    s = np.clip(((p - a) @ e) / max(e @ e, 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + s * e))


def check_valid(s, p: env.EnvParams):
    cd = p.collision_dist
    xy = s.pose[:, :2]
    o = s.obstacles
    n = len(xy)
    for i in range(n):
        assert p.arena_half - np.abs(xy[i]).max() >= cd, "robot too close to a wall"
        assert np.abs(xy[i]).max() <= p.state_box, "robot outside the filter's state box"
        for j in range(i + 1, n):
            assert np.linalg.norm(xy[i] - xy[j]) - p.robot_radius >= cd, "robots overlap"
        for c, r, m in list(zip(o.circle_pos, o.circle_r, o.circle_mask)) + list(zip(o.dyn_pos, o.dyn_r, o.dyn_mask)):
            if m:
                assert np.linalg.norm(xy[i] - c) - r >= cd, "robot inside an obstacle's collision distance"
        for a, b, m in zip(o.seg_a, o.seg_b, o.seg_mask):
            if m:
                assert seg_dist(xy[i], a, b) >= cd, "robot too close to a box or wall section"
    room = formation_radius(float(s.d_ref), n) + cd
    for t in s.targets:
        assert p.arena_half - np.abs(t).max() >= room - 1e-5, "target leaves no room to the walls"
        for c, r, m in zip(o.circle_pos, o.circle_r, o.circle_mask):
            if m:
                assert np.linalg.norm(t - c) - r >= room - 1e-5, "target leaves no room to a cylinder"
        for a, b, m in zip(o.seg_a, o.seg_b, o.seg_mask):
            if m:
                assert seg_dist(t, a, b) >= room - 1e-5, "target leaves no room to a box or wall"
    if p.mode != "path":
        assert np.linalg.norm(xy.mean(0) - s.targets[0]) >= p.goal_radius, "goal reached at reset"
    assert float(s.d_ref) in p.d_ref_choices


@pytest.mark.parametrize("name", list(SCENARIOS))
@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_every_reset_is_valid(name, seed):
    p = env.check_env_params(env.EnvParams(**SCENARIOS[name]))
    states = jax.tree.map(np.asarray, _reset[name](jax.random.split(jax.random.PRNGKey(seed), 64), p))
    for b in range(64):
        check_valid(jax.tree.map(lambda x: x[b], states), p)
    # The obstacles asked for are actually placed (rejection almost never leaves a slot empty).
    placed = states.obstacles.circle_mask.sum(1)
    if p.n_static_min and p.static_kinds == ("cylinder",):
        assert placed.mean() >= 0.97 * p.n_static_min


@pytest.mark.parametrize("n", [3, 4, 5, 6, 7, 8])
def test_every_start_configuration_for_any_n(n):
    reset = jax.jit(jax.vmap(reset_state, (0, None)), static_argnums=1)  # compiled: a third faster than op by op
    for start in env.params.STARTS:
        p = env.check_env_params(env.EnvParams(n_robots=n, start=start, n_static_min=3, n_static_max=3))
        states = jax.tree.map(np.asarray, reset(jax.random.split(jax.random.PRNGKey(n), 16), p))
        for b in range(16):
            check_valid(jax.tree.map(lambda x: x[b], states), p)
