"""The certified check: its bound against exact geometry, and no collision in closed loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from jaxform import env
from jaxform.env.formation import clearances, reset_state, unicycle
from jaxform.env.observation import scan
from jaxform.safety import FilterParams
from jaxform.safety.certify import certify, clearance_bound
from jaxform.safety.closed_loop import run

FP = FilterParams(mode="certified")
MIXED = dict(n_static_min=4, n_static_max=6, static_kinds=("cylinder", "box", "wall"))


def test_bound_is_below_the_exact_clearance():
    """With nothing moving, the bound plus the moving-body allowance never exceeds the truth."""
    p = env.EnvParams(n_robots=5, n_dynamic_min=2, n_dynamic_max=2, **MIXED)
    states = jax.jit(jax.vmap(reset_state, (0, None)), static_argnums=1)(jax.random.split(jax.random.PRNGKey(0), 300), p)
    # Drive each layout's robots to random nearby places so some sit close to things.
    jitter = jax.random.uniform(jax.random.PRNGKey(1), states.pose.shape, minval=-0.5, maxval=0.5)
    states = states.replace(pose=states.pose + jitter * jnp.array([1.0, 1.0, 6.0]))
    v = jax.random.uniform(jax.random.PRNGKey(2), states.pose.shape[:2], maxval=0.75)

    def check(s, v):
        ranges = scan(s, p)  # (N, R)
        bound = jax.vmap(lambda r, vi: clearance_bound(r, vi, FP))(ranges, v)
        moved = unicycle(s.pose, jnp.stack([v, jnp.zeros_like(v)], -1), p.dt)
        # Each robot alone moves; the exact clearance at its next position, the others fixed.
        def alone(i):
            c = clearances(s.replace(pose=s.pose.at[i].set(moved[i])), p)
            return jnp.minimum(jnp.minimum(c["wall"][i], c["obstacle"][i]), c["robot"][i])
        truth = jax.vmap(alone)(jnp.arange(p.n_robots))
        return bound, truth, jnp.min(clearances(s, p)["robot"])

    bound, truth, start = jax.jit(jax.vmap(check))(states, v)
    ok = np.asarray(start) > 0.3  # skip layouts whose jitter overlapped two robots
    b, t = np.asarray(bound)[ok], np.asarray(truth)[ok]
    assert np.all(b + FP.other_speed * FP.dt <= t + 1e-5)
    assert (b > FP.collision_dist).mean() > 0.3  # and it is not vacuous


def test_bound_counts_the_disc_around_each_hit():
    """By hand, a ring of returns at r: a body disc centre is past the far crossing of the sector's edge
    with the rho-disc around the hit, r cos(h) + sqrt(rho^2 - r^2 sin^2 h), not merely at r."""
    rho, h = FP.body_radius, np.pi / 40
    margins = rho + FP.corner_margin + FP.other_speed * FP.dt
    for r in (0.2, 0.3, 0.6, 1.2):
        centre = r * np.cos(h) + np.sqrt(rho**2 - (r * np.sin(h)) ** 2)
        assert float(clearance_bound(jnp.full((40,), r), 0.0, FP)) == pytest.approx(centre - margins, abs=1e-6)
    # Far away the sides of the capsule bind instead: rho / sin(h) ~ 1.34 m.
    assert float(clearance_bound(jnp.full((40,), 3.0), 0.0, FP)) == pytest.approx(rho / np.sin(h) - margins, abs=1e-5)
    # A robot 0.28 m from every return (its clearance) may now stand; the sides alone gave 0.28 - 0.2235.
    assert float(clearance_bound(jnp.full((40,), 0.28), 0.0, FP)) >= FP.collision_dist


def test_bound_holds_for_a_cylinder_between_two_rays():
    """Worst cases of the disc-around-the-hit term: one cylinder at close range anywhere around the robot,
    often between two rays, scanned by exact ray-circle intersection in numpy (an independent reference).
    A cylinder has no corners, so the corner margin is 0 here and nothing hides an error in the term."""
    fp = FP.replace(corner_margin=0.0)
    rng = np.random.default_rng(0)
    k, n_rays = 20000, 40
    radius = rng.uniform(fp.body_radius, 0.5, k)
    centre = radius + fp.collision_dist + rng.uniform(0.0, 0.6, k)  # distance to the centre, never colliding
    bearing = rng.uniform(-np.pi, np.pi, k)
    c = centre[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], -1)  # (k, 2); the robot at 0, heading +x
    u = np.stack([np.cos(2 * np.pi * np.arange(n_rays) / n_rays), np.sin(2 * np.pi * np.arange(n_rays) / n_rays)], -1)
    along = c @ u.T  # (k, R)
    off2 = centre[:, None] ** 2 - along**2
    hit = (along > 0) & (off2 < radius[:, None] ** 2)
    ranges = np.where(hit, along - np.sqrt(np.maximum(radius[:, None] ** 2 - off2, 0.0)), 3.5).astype(np.float32)
    v = rng.uniform(0.0, fp.v_max, k)
    bound = np.asarray(jax.jit(jax.vmap(lambda r, vi: clearance_bound(r, vi, fp)))(ranges, v.astype(np.float32)))
    truth = np.hypot(c[:, 0] - v * fp.dt, c[:, 1]) - radius  # after moving v dt along +x, nothing else moving
    assert np.all(bound + fp.other_speed * fp.dt <= truth + 1e-5)
    close = truth < 0.5
    assert np.median((truth - bound - fp.other_speed * fp.dt)[close]) < 0.06  # and it is tight near bodies


def test_fallbacks_never_move_the_centre():
    check = jax.jit(lambda a, r: certify(a, r, FP))
    ranges = jnp.full((40,), 0.2).at[7].set(3.5).at[3].set(0.15)  # boxed in: no forward motion is certified
    a, k = check(jnp.array([0.75, -0.4]), ranges)
    # It turns in place away from the nearest return (ray 3, 27 degrees to the left): to the right, at
    # escape_gain x the 153-degree error, clipped to w_max.
    assert int(k) == 2 and float(a[0]) == 0.0 and float(a[1]) == pytest.approx(-FP.w_max)
    a, k = check(jnp.array([0.75, 0.4]), ranges.at[3].set(0.2).at[19].set(0.15))  # 9 deg left of behind
    assert int(k) == 2 and float(a[1]) == pytest.approx(FP.escape_gain * -np.pi / 20)
    ranges = jnp.full((40,), 0.32)  # half speed keeps the bound, full speed does not
    full, half = (float(clearance_bound(ranges, v, FP)) for v in (0.75, 0.375))
    assert full < FP.collision_dist <= half
    a, k = check(jnp.array([0.75, 0.2]), ranges)
    assert int(k) == 1 and np.allclose(np.asarray(a), [0.375, 0.2])
    free = jnp.full((40,), 3.5)
    a, k = check(jnp.array([0.75, 0.3]), free)
    assert int(k) == 0 and np.allclose(np.asarray(a), [0.75, 0.3])


SCENES = {
    "stage1": dict(), "stage2": dict(n_static_min=3, n_static_max=3), "mixed": MIXED,
    "collinear": dict(start="collinear", **MIXED),
}


@pytest.mark.parametrize("scene", list(SCENES))
@settings(max_examples=1, deadline=None)  # one compile per scene; benchmarks/safety.py runs 25k episodes
@given(n=st.integers(3, 8), kind=st.sampled_from(["random", "adversarial", "ram"]), seed=st.integers(0, 2**30))
def test_no_collision_in_closed_loop(scene, n, kind, seed):
    p = env.check_env_params(env.EnvParams(n_robots=n, max_steps=150, **SCENES[scene]))
    out = jax.jit(run, static_argnums=(1, 2, 3, 4, 5))(jax.random.PRNGKey(seed), p, FP, kind, 48, 150)
    assert np.asarray(out["done"]).sum() >= 48  # at least one finished episode per environment
    assert not np.any(np.asarray(out["wall"])), "wall collision"
    assert not np.any(np.asarray(out["obstacle"])), "obstacle collision"
    assert not np.any(np.asarray(out["robot"])), "robot collision"


def test_the_same_proposals_do_collide_without_the_check():
    """The closed-loop test can fail: without the check, adversarial proposals collide."""
    p = env.EnvParams(n_robots=4, max_steps=150, n_static_min=3, n_static_max=3)
    out = jax.jit(run, static_argnums=(1, 2, 3, 4, 5, 6))(jax.random.PRNGKey(0), p, FP, "adversarial", 16, 150, False)
    assert np.any(np.asarray(out["obstacle"]) | np.asarray(out["wall"]) | np.asarray(out["robot"]))


def test_dynamic_obstacles_only_hit_a_robot_that_is_not_moving():
    """Passive safety: against non-yielding dynamic obstacles, no collision while the robot moves."""
    p = env.EnvParams(n_robots=3, n_dynamic_min=4, n_dynamic_max=4, dynamic_speed_max=0.3, max_steps=200)
    out = jax.jit(run, static_argnums=(1, 2, 3, 4, 5))(jax.random.PRNGKey(3), p, FP, "random", 32, 200)
    assert not np.any(np.asarray(out["hit_while_moving"]))
    assert not np.any(np.asarray(out["wall"]) | np.asarray(out["robot"]))


def test_goal_proposals_are_the_heuristic_with_clipped_noise():
    """closed_loop.proposals("goal"): within the control box, spread, and centred (in the median, which
    clipping keeps) on rollout.heuristic_policy's action."""
    from jaxform.rollout import heuristic_policy
    from jaxform.safety.closed_loop import proposals

    p = env.EnvParams(n_robots=3)
    obs, _ = env.reset(jax.random.PRNGKey(0), p)
    a = np.asarray(jax.vmap(proposals("goal", p), (None, 0))(obs, jax.random.split(jax.random.PRNGKey(1), 4001)))
    lo, hi = (np.asarray(b) for b in env.action_bounds(p))
    assert np.all(a >= lo) and np.all(a <= hi)
    assert np.all(np.std(a, 0) > 0.05)
    want = np.clip(np.asarray(heuristic_policy(p)(obs)), lo, hi)  # (N, 2)
    np.testing.assert_allclose(np.median(a, 0), want, atol=0.03)
