"""The evasion of moving obstacles (safety/evade.py) against exact geometry and hand calculations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import config, env
from jaxform.env.geometry import lidar_scan
from jaxform.episodes import case_records
from jaxform.protocols import cases
from jaxform.rollout import heuristic_policy
from jaxform.safety import FilterParams
from jaxform.safety.evade import arc_points, candidate_paths, evade, moving_returns, path_margins
from jaxform.safety.shield import filter_actions, init_memory, reset_memory, tracks

R, HALF, LIDAR_MAX = 40, 5.0, 3.5
NO_SEG = (jnp.zeros((4, 2)), jnp.zeros((4, 2)), jnp.zeros((4,), bool), jnp.zeros((4,), bool))


def ranges_at(pose, centres, radii):
    """The exact scan of a robot in the walled arena among discs."""
    c = jnp.asarray(centres, jnp.float32).reshape(-1, 2)
    r = jnp.asarray(radii, jnp.float32).reshape(-1)
    return lidar_scan(jnp.asarray(pose, jnp.float32), R, HALF, c, r, jnp.ones(r.shape, bool), *NO_SEG, 0.12, LIDAR_MAX)


def test_a_static_disc_is_not_moving_after_the_robot_moves_and_turns():
    """The robot drives 0.3 m and turns 0.4 rad between the scans; the disc and the walls stay: no return
    is moving, at any of these viewpoints (ego-motion is the odometry's, the rest is the scans')."""
    disc = ([1.5, 0.4], [0.25])
    for old, new in [([0.0, 0.0, 0.0], [0.3, 0.0, 0.4]), ([0.0, 0.0, 1.0], [0.1, 0.2, 0.6]),
                     ([-1.0, -1.0, 0.3], [-0.8, -0.9, 0.3])]:
        flags = moving_returns(jnp.asarray(new), ranges_at(new, *disc), jnp.asarray(old), ranges_at(old, *disc),
                               LIDAR_MAX, 0.04)
        assert not bool(jnp.any(flags)), (old, new)


def test_a_disc_that_moved_toward_the_robot_is_moving_on_its_own_rays():
    """The disc comes 0.15 m nearer (0.3 m/s over 5 steps) while the robot stands: the rays that hit it
    now are flagged, and only those."""
    pose = jnp.array([0.0, 0.0, 0.0])
    old, new = ranges_at(pose, [1.65, 0.0], [0.25]), ranges_at(pose, [1.5, 0.0], [0.25])
    flags = np.asarray(moving_returns(pose, new, pose, old, LIDAR_MAX, 0.04))
    on_disc = np.asarray(new) < 3.0
    assert flags[0] and np.all(flags <= on_disc)


def test_arc_points_match_the_unicycle_in_closed_form():
    tau = jnp.linspace(0.0, 2.0, 11)
    x = arc_points(0.5, 0.75, tau)
    r = 0.5 / 0.75
    np.testing.assert_allclose(x[:, 0], r * np.sin(0.75 * tau), atol=1e-6)
    np.testing.assert_allclose(x[:, 1], r * (1 - np.cos(0.75 * tau)), atol=1e-6)
    np.testing.assert_allclose(arc_points(0.5, 0.0, tau)[:, 0], 0.5 * tau, atol=1e-6)


def test_margins_by_hand():
    """One threat return 2 m ahead. Standing for 3 s: 2 - 0.3 * 3 = 1.1 m to its reachable disc, less the
    slack (sample gap (0.75 + 0.3) * 0.2 / 2, body disc 0.105, collision distance 0.15)."""
    p = FilterParams(mode="certified", evade=True)
    ranges = jnp.full((R,), LIDAR_MAX).at[0].set(2.0)
    threat = jnp.zeros((R,), bool).at[0].set(True)
    tau = jnp.arange(16) * 0.2
    paths = candidate_paths(jnp.zeros(2), ranges, tau, p)
    slack = 0.5 * 1.05 * 0.2 + 0.105 + 0.15
    hits = jnp.tile(jnp.array([[2.0, 0.0]]), (R, 1))
    m = np.asarray(path_margins(paths, tau, hits, threat, p))
    assert m[-1] == pytest.approx(2.0 - 0.9 - slack, abs=1e-5)  # standing
    # Straight ahead toward the threat: the free length stops at 2 - 0.15 - 0.105 - 0.0435 - 0.075 from it.
    free = 2.0 - 0.15 - 0.105 - 0.0435 - 0.075
    assert m[0] == pytest.approx(min(2.0 - free - 0.3 * (free / 0.75), 2.0 - free - 0.9) - slack, abs=0.05)


def test_evade_flees_an_approaching_disc_and_leaves_a_free_robot_alone():
    p = FilterParams(mode="certified", evade=True)
    pose = jnp.array([0.0, 0.0, 0.0])
    old, new = ranges_at(pose, [1.45, 0.0], [0.2]), ranges_at(pose, [1.3, 0.0], [0.2])
    a = jnp.array([0.5, 0.0])  # toward the disc
    mask = jnp.ones((R,), bool)
    out, evading, threat, _ = evade(a, pose, new, pose, old, True, mask, 0.0, False, p, LIDAR_MAX)
    assert bool(evading) and int(jnp.sum(threat)) >= 1
    assert float(out[0]) <= p.evade_turn_speed + 1e-6 and abs(float(out[1])) == pytest.approx(p.w_max)
    # Nothing moved: the action passes unchanged.
    out, evading, threat, _ = evade(a, pose, new, pose, new, True, mask, 0.0, False, p, LIDAR_MAX)
    assert not bool(evading) and not bool(jnp.any(threat))
    np.testing.assert_array_equal(np.asarray(out), np.asarray(a))


def test_memory_shifts_the_scans_and_resets_ended_episodes():
    s = config.load_dict({"filter": {"mode": "certified", "evade": True, "track_steps": 3}})
    p, fp = s["env"], s["filter"]
    mem = init_memory(fp, p, (2,))
    assert mem["ranges"].shape == (2, p.n_robots, 3, p.n_rays) and mem["warm"].shape == (2, p.n_robots, 20, 2)
    obs, st = jax.vmap(env.reset, (0, None))(jax.random.split(jax.random.PRNGKey(0), 2), p)
    a = jnp.zeros((2, p.n_robots, 2))
    step = jax.jit(lambda m: filter_actions(fp, p, st.pose, obs, a, m))
    for _ in range(4):
        _, mem, info = step(mem)
    np.testing.assert_allclose(mem["ranges"][:, :, -1], obs[..., : p.n_rays])
    assert int(mem["age"].max()) == 3 and "evading" in info
    mem = reset_memory(mem, jnp.array([True, False]))
    assert float(jnp.abs(mem["ranges"][0]).max()) == 0.0 and int(mem["age"][1, 0]) == 3


def test_evasion_cuts_collisions_with_moving_obstacles():
    """The heuristic goal-seeker among 4 moving obstacles: the certified check alone lets obstacles hit
    standing robots; with the evasion, fewer episodes end in a collision (the numbers: benchmarks/evade.py)."""
    s = config.load_dict({})
    case = [c for c in cases("more_obstacles", s["env"], 24, 200) if c.label == "4 dynamic"][0]
    act = heuristic_policy(case.params)
    fp = s["filter"].replace(mode="certified")
    hits = [float(np.mean(np.asarray(case_records(act, case, fp.replace(evade=e), 0, 6)["outcome"]) == 2))
            for e in (False, True)]
    assert hits[1] < hits[0], hits


def test_the_default_certified_filter_evades_and_training_is_untouched():
    """filter.evade is on by default, yet acts only in the certified mode: the paper mode that training
    runs keeps no scans (its memory is the NMPC's warm start alone) and returns the same actions."""
    s = config.load_dict({})
    p, fp = s["env"], s["filter"]
    assert fp.evade and tracks(fp.replace(mode="certified")) and not tracks(fp)
    assert set(init_memory(fp, p, (2,))) == {"warm"}
    obs, state = jax.vmap(env.reset, (0, None))(jax.random.split(jax.random.PRNGKey(3), 2), p)
    a = jnp.full((2, p.n_robots, 2), 0.5)
    got = [filter_actions(fp.replace(evade=e), p, state.pose, obs, a, init_memory(fp, p, (2,)))[0] for e in (True, False)]
    np.testing.assert_array_equal(np.asarray(got[0]), np.asarray(got[1]))
