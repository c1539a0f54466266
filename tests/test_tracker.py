"""filter.prediction = scan: velocities from the robot's own last scans (tracker.py), by hand on built
scenes, against the simulator's velocities on random ones, and the dodge it drives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import config, env, train
from jaxform.env.observation import observe, scan
from jaxform.safety import FilterParams
from jaxform.safety.closed_loop import approach_speeds, ray_speeds
from jaxform.safety.shield import init_track, oracle_ray_velocities, oracle_velocities, point_velocities
from jaxform.safety.tracker import returns

SCAN = FilterParams(mode="certified", prediction="scan")
RAYS = SCAN.replace(dodge_rays=True, dodge_steps=30, track_steps=10)  # every return's velocity, over 1 s


def track_scene(state_factory, p, pose, actions, fp=SCAN, **scene):
    """Steps a built scene under fixed actions (N, 2), no filter; returns per-step tracker and oracle
    velocities (T, N, 3, 2) (with fp.dodge_rays (T, N, 3 + R, 2), each return's after the three points)
    and the states' poses (T, N, 3)."""
    s = state_factory(p, pose, **scene)

    @jax.jit
    def go(s):
        obs, _ = observe(s, p, scan(s, p))

        def body(c, k):
            obs, s, track = c
            vel, track = point_velocities(fp, p, s, obs, track)
            oracle = oracle_velocities(s, obs, p)
            if fp.dodge_rays:
                oracle = jnp.concatenate([oracle, oracle_ray_velocities(s, obs, p)], 1)
            out = (vel, oracle, s.pose)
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


def test_every_return_on_a_body_coming_at_a_robot_gets_its_velocity(state_factory):
    """Robot 0 waits while one cylinder drives at it and another crosses in front of the formation;
    robots 1 and 2 drive and turn among cylinders and boxes (whose corners bulge between two rays).
    Once the oldest scan is k steps old, robot 0's returns on the first body carry its velocity (the
    displacement of their centroid), no robot sees a moving body as still for long, and every return
    on a still body has velocity 0, exactly, whatever the robots did."""
    p = env.EnvParams(n_robots=3, n_static_max=2, n_dynamic_max=2, stuck_ends=False, static_kinds=("cylinder", "box"))

    def box(cx, cy, half, phi):
        rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        c = [np.array([cx, cy]) + rot @ np.array(v) * half for v in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
        return [(tuple(c[i]), tuple(c[(i + 1) % 4])) for i in range(4)]

    drive = jnp.array([[0.0, 0.0], [0.4, 0.6], [0.3, -0.5]])
    vel, oracle, pose = track_scene(state_factory, p, FORMATION, drive, RAYS, circles=[(-1.6, 1.5, 0.2), (0.3, -1.4, 0.15)],
                                    segments=box(1.8, -0.6, 0.2, np.pi / 4) + box(-2.0, -1.0, 0.3, 0.3),
                                    dynamic=[(0.0, 2.0, 0.2, 0.0, -0.3), (2.0, -1.5, 0.15, -0.2, 0.2)])
    k = RAYS.track_steps
    est, true = vel[k:, :, 3:], oracle[k:, :, 3:]  # (T - k, N, R, 2)
    moving = np.linalg.norm(true, axis=-1) > 0
    assert np.all(est[~moving] == 0.0)  # the static cylinders and boxes, the walls, the neighbours (no return)
    head_on = moving[:, 0] & np.all(np.abs(true[:, 0] - [0.0, -0.3]) < 1e-6, -1)  # (T - k, R)
    assert head_on.sum() >= 20
    # exact while the same rays fall on it; its centroid jumps when one more does
    np.testing.assert_allclose(est[:, 0][head_on], true[:, 0][head_on], atol=0.1)
    seen = np.linalg.norm(est, axis=-1)[moving] > 0
    assert seen.mean() > 0.8, seen.mean()
    travelled = np.linalg.norm(pose[-1, 1:, :2] - pose[0, 1:, :2], axis=-1)
    assert np.all(travelled > 0.6) and np.all(np.abs(pose[-1, 1:, 2] - pose[0, 1:, 2]) > 0.5)


def test_every_return_in_random_scenes_against_the_oracle():
    """8 static obstacles of every kind and 4 dynamic ones, random actions through the certified check:
    most returns on a body coming closer within 1.5 m get a velocity, close to the oracle's, and almost
    none on a still one, none of them near. (Bodies moving away count as still, as in the paper.)"""
    p = env.check_env_params(env.EnvParams(mode="single", n_static_min=8, n_static_max=8, n_dynamic_min=4,
                                           n_dynamic_max=4, max_steps=200, static_kinds=("cylinder", "box", "wall")))
    est, true, rel = ray_speeds(jax.random.PRNGKey(0), p, RAYS, 8, 60)
    d = np.linalg.norm(rel, axis=-1)
    speed, seen = np.linalg.norm(true, axis=-1), np.linalg.norm(est, axis=-1) > 0
    coming = np.sum(-true * rel, -1) / d > 0.1  # m/s towards the robot
    moving, still = coming & (d < 1.5), (speed == 0) & (d < p.lidar_max)
    assert moving.sum() > 150 and still.sum() > 10_000
    assert seen[moving].mean() > 0.7, seen[moving].mean()
    assert np.median(np.linalg.norm(est - true, axis=-1)[moving & seen]) < 0.1
    assert seen[still].mean() < 0.005 and not np.any(seen[still & (d < 1.5)])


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
