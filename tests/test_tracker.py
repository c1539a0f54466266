"""filter.prediction = scan: velocities from the robot's own last scans (tracker.py), by hand on built
scenes, against the simulator's velocities on random ones, and the dodge it drives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import config, env, train
from jaxform.env.observation import observe, scan
from jaxform.safety import FilterParams
from jaxform.safety.closed_loop import approach_speeds, run
from jaxform.safety.shield import init_track, oracle_velocities, point_velocities
from jaxform.safety.tracker import returns

SCAN = FilterParams(mode="certified", prediction="scan")


def track_scene(state_factory, p, pose, actions, fp=SCAN, **scene):
    """Steps a built scene under fixed actions (N, 2), no filter; returns per-step tracker and oracle
    velocities (T, N, 3, 2) and the states' poses (T, N, 3)."""
    s = state_factory(p, pose, **scene)

    @jax.jit
    def go(s):
        obs, _ = observe(s, p, scan(s, p))

        def body(c, k):
            obs, s, track = c
            vel, track = point_velocities(fp, p, s, obs, track)
            out = (vel, oracle_velocities(s, obs, p), s.pose)
            obs, s, *_ = env.step_env(k, s, actions, p)
            return (obs, s, track), out
        return jax.lax.scan(body, (obs, s, init_track(fp, p, s, obs)), jax.random.split(jax.random.PRNGKey(0), 30))[1]

    return [np.asarray(x) for x in go(s)]


FORMATION = [[0.0, 0.0, 0.0], [-1.0, 0.6, 0.0], [-1.0, -0.6, 0.0]]


def test_a_body_driving_at_a_waiting_robot_is_seen_coming(state_factory):
    """A cylinder drives at robot 0 (standing still) at 0.3 m/s: once the oldest scan is k steps old,
    the estimate is 0.3 m/s along the ray, towards the robot (the oracle's velocity, which here is
    along the ray)."""
    p = env.EnvParams(n_robots=3, n_static_max=0, n_dynamic_max=1, stuck_ends=False)
    vel, oracle, _ = track_scene(state_factory, p, FORMATION, jnp.zeros((3, 2)), dynamic=[(0.0, 2.0, 0.2, 0.0, -0.3)])
    k = SCAN.track_steps
    np.testing.assert_allclose(vel[k:, 0, 2], oracle[k:, 0, 2], atol=0.02)
    np.testing.assert_allclose(oracle[k:, 0, 2], np.tile([0.0, -0.3], (30 - k, 1)), atol=1e-6)
    assert np.all(np.abs(vel[0]) == 0.0)  # the first step has nothing to compare with: the paper's fixed points


def test_a_body_moving_away_or_standing_still_counts_as_still(state_factory):
    p = env.EnvParams(n_robots=3, n_static_max=1, n_dynamic_max=1, stuck_ends=False)
    away, _, _ = track_scene(state_factory, p, FORMATION, jnp.zeros((3, 2)), dynamic=[(0.0, 1.0, 0.2, 0.0, 0.3)])
    assert np.all(away[:, 0, 2] == 0.0)
    # Robot 0 drives past a static cylinder, 0.3 m from its surface: its own motion is no motion of the body.
    drive = jnp.array([[0.5, 0.0], [0.0, 0.0], [0.0, 0.0]])
    still, _, pose = track_scene(state_factory, p, FORMATION, drive, circles=[(1.0, 0.6, 0.2)])
    assert pose[-1, 0, 0] > 1.4
    assert np.all(still[:, 0, 2] == 0.0)


def test_neighbour_velocities_are_their_displacements(state_factory):
    p = env.EnvParams(n_robots=3, n_static_max=0, n_dynamic_max=0, stuck_ends=False)
    drive = jnp.array([[0.5, 0.3], [0.2, -0.4], [0.6, 0.0]])
    vel, _, pose = track_scene(state_factory, p, FORMATION, drive)
    moved = (pose[1:, :, :2] - pose[:-1, :, :2]) / p.dt  # (T-1, N, 2)
    want = np.stack([moved[:, [2, 0, 1]], moved[:, [1, 2, 0]]], 2)  # ring neighbours i-1, i+1
    np.testing.assert_allclose(vel[1:, :, :2], want, atol=1e-4)


def test_static_scenes_rarely_look_like_they_move():
    """8 static obstacles of every kind, random actions: few near returns read as approaching. (One-step
    differences read 15% of them so, from where the 9-degree rays fall; docs/safety.md.)"""
    p = env.check_env_params(env.EnvParams(mode="single", n_static_min=8, n_static_max=8, max_steps=200,
                                           static_kinds=("cylinder", "box", "wall")))
    (est, one_step), _, moving, d = approach_speeds(jax.random.PRNGKey(0), p, [SCAN, SCAN.replace(track_steps=1, track_deadband=0.05)],
                                                     16, 100)
    near = (d < 1.0) & ~moving
    assert near.sum() > 2000
    assert np.mean(est[near] > 0) < 0.02
    assert np.mean(one_step[near] > 0) > 0.05  # so the k-step baseline is what keeps them still


def test_approaching_dynamic_obstacles_are_detected():
    p = env.check_env_params(env.EnvParams(mode="single", n_dynamic_min=4, n_dynamic_max=4, max_steps=200))
    (est,), true, moving, d = approach_speeds(jax.random.PRNGKey(0), p, [SCAN], 32, 100)
    coming = moving & (d < 1.0) & (true > 0.1)
    assert coming.sum() > 150
    assert np.mean(est[coming] > 0) > 0.9
    assert np.median(np.abs(est[coming] - true[coming])) < 0.03


def test_the_dodge_on_the_scan_keeps_the_guarantee_and_cuts_the_hits():
    """As test_prediction's oracle test, with nothing but the robots' own scans."""
    p = env.EnvParams(n_robots=3, n_dynamic_min=4, n_dynamic_max=4, dynamic_speed_max=0.3, max_steps=200,
                      stuck_ends=False)
    go = jax.jit(run, static_argnums=(1, 2, 3, 4, 5))
    plain = go(jax.random.PRNGKey(3), p, FilterParams(mode="certified"), "still", 64, 200)
    dodge = go(jax.random.PRNGKey(3), p, SCAN, "still", 64, 200)
    assert not np.any(np.asarray(dodge["hit_while_moving"]))
    assert not np.any(np.asarray(dodge["wall"]) | np.asarray(dodge["robot"]))
    hits, dodged = np.sum(np.asarray(plain["obstacle"])), np.sum(np.asarray(dodge["obstacle"]))
    assert hits >= 15 and dodged < 0.5 * hits


def test_training_restarts_the_track_with_each_episode():
    """After an episode ends (max_steps 3), its memory holds the new episode's first scan only."""
    s = config.load_dict({"env": {"max_steps": 3, "n_dynamic_max": 2},
                          "filter": {"mode": "certified", "prediction": "scan", "iterations": 2},
                          "agent": {"batch_size": 8, "actor_hidden": [32, 32], "critic_hidden": 16, "critic_mlp": [32, 32]},
                          "train": {"envs": 4, "iterations": 3, "segment": 3, "warmup": 8, "buffer_size": 64}})
    ts = jax.jit(lambda k: train.init_state(k, s))(jax.random.PRNGKey(0))
    step = jax.jit(train.make_iteration(s))
    seen = jax.jit(jax.vmap(lambda o, x: returns(o, x, s["env"])))
    for i in range(3):
        before = np.asarray(seen(ts.obs, ts.env_state.pose))  # (E, N, R, 2) the scan the filter acts on
        ts, _ = step(ts, None)
        hits = np.asarray(ts.track.hits)  # (E, N, k, R, 2)
        if i < 2:
            np.testing.assert_allclose(hits[:, :, -1], before, atol=1e-5)  # the newest is the step's scan
            # The first step acts on the reset's own scan, which already fills every slot; the second
            # step's scan is taken after the robots moved. (This held at i == 0 too while the reset ran
            # op by op: its scan differed from the compiled one in the last bit.)
            assert np.all(hits == hits[:, :, :1]) if i == 0 else not np.all(hits == hits[:, :, :1])
        else:  # every episode ended: the new one's first scan in all k slots
            fresh = np.asarray(seen(ts.obs, ts.env_state.pose))
            np.testing.assert_allclose(hits, np.repeat(fresh[:, :, None], hits.shape[2], 2), atol=1e-5)


def test_scan_errors():
    p = env.EnvParams()
    obs, s = jax.jit(env.reset, static_argnums=1)(jax.random.PRNGKey(0), p)
    with pytest.raises(ValueError, match="tracker's memory"):
        point_velocities(SCAN, p, s, obs)
    assert init_track(FilterParams(prediction="oracle"), p, s, obs) is None
    for key, value, reason in (("track_steps", 0, "be at least 1"), ("track_max_speed", 0.05, "exceed track_deadband")):
        with pytest.raises(config.ConfigError, match=f"filter.{key}: must {reason}"):
            config.load_dict({"filter": {"prediction": "scan", key: value}})
