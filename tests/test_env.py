"""Dynamics, observation columns, reward terms, events and the API contract, by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import config, env
from jaxform.env import column
from jaxform.env.observation import observe, scan

P3 = env.EnvParams(n_robots=3, n_static_max=2, n_dynamic_max=1, static_kinds=("cylinder", "wall"))
# Compiled once and shared by the tests (run op by op, one step took ~25 s on a 2-core CPU). The params
# are traced, so that params differing only in their leaves (max_steps, weights) share one program.
step = jax.jit(env.step)


def tri(d=1.0, cx=0.0, cy=0.0):
    """Poses of an equilateral triangle of side d around (cx, cy), all heading +x."""
    r = d / np.sqrt(3)
    ang = np.array([np.pi / 2, np.pi / 2 + 2 * np.pi / 3, np.pi / 2 + 4 * np.pi / 3])
    return np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang), np.zeros(3)], -1)


def test_unicycle_euler_step():
    pose = jnp.array([[1.0, 2.0, np.pi / 2], [0.0, 0.0, np.pi - 0.01]])
    a = jnp.array([[0.5, 0.2], [0.3, 0.75]])
    out = np.asarray(env.unicycle(pose, a, 0.1))
    np.testing.assert_allclose(out[0], [1.0, 2.05, np.pi / 2 + 0.02], atol=1e-6)
    assert out[1, 2] == pytest.approx(np.pi - 0.01 + 0.075 - 2 * np.pi, abs=1e-5)  # wrapped


def test_step_clips_and_reports(state_factory):
    s = state_factory(P3, tri())
    a = jnp.array([[2.0, -3.0], [-1.0, 0.1], [0.2, 0.3]])
    _, s2, _, _, _, info = step(jax.random.PRNGKey(0), s, a, P3)
    np.testing.assert_array_equal(np.asarray(info["clipped"]), [[True, True], [True, False], [False, False]])
    np.testing.assert_allclose(np.asarray(s2.prev_action), [[0.75, -0.75], [0.0, 0.1], [0.2, 0.3]], atol=1e-7)
    np.testing.assert_allclose(np.asarray(s2.pose[0, :2]), np.asarray(s.pose[0, :2]) + [0.075, 0.0], atol=1e-6)


def test_observation_columns_by_hand(state_factory):
    pose = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, np.pi / 2]])
    s = state_factory(P3, pose, target=(0.0, -3.0), circles=[(-1.0, 0.0, 0.2)], d_ref=1.25,
                      prev_action=[[0.1, -0.2], [0.0, 0.0], [0.0, 0.0]])
    obs, d_obs = jax.jit(lambda s: observe(s, P3, scan(s, P3)))(s)
    o = np.asarray(obs[0])
    c = lambda name: o[column(P3, name)]  # noqa: E731
    # robot 0: neighbours are robot 2 (i-1) at (0, 2) and robot 1 (i+1) at (1, 0).
    assert c("d_nbr_prev") == pytest.approx(2.0) and c("a_nbr_prev") == pytest.approx(np.pi / 2)
    assert c("d_nbr_next") == pytest.approx(1.0) and c("a_nbr_next") == pytest.approx(0.0, abs=1e-6)
    assert c("d_target") == pytest.approx(3.0) and c("a_target") == pytest.approx(-np.pi / 2)
    centroid = pose[:, :2].mean(0)
    assert c("d_centroid_target") == pytest.approx(np.linalg.norm(centroid - [0, -3]), rel=1e-6)
    # Nearest non-neighbour hit: the cylinder surface 0.8 m behind (bearing pi, wrapped to +pi).
    assert c("d_obs") == pytest.approx(0.8, abs=1e-5) and c("a_obs") == pytest.approx(np.pi, abs=1e-5)
    assert float(d_obs[0]) == pytest.approx(0.8, abs=1e-5)
    assert c("d_ref") == pytest.approx(1.25)
    assert (c("prev_v"), c("prev_w")) == pytest.approx((0.1, -0.2))
    # Ray 20 points backwards (pi) and hits the cylinder; ray 0 hits robot 1's body at 1 - 0.105.
    assert c("lidar_20") == pytest.approx(0.8, abs=1e-5)
    assert c("lidar_0") == pytest.approx(1.0 - P3.robot_radius, abs=1e-5)
    assert obs.shape == (3, env.obs_dim(P3)) == (3, 52)
    # robot 1 at (1, 0): the ray at bearing pi hits robot 0, a neighbour, which is skipped and
    # hides the cylinder behind it; nothing else is in range, so d_obs is the sensor range.
    assert float(obs[1, column(P3, "lidar_20")]) == pytest.approx(1.0 - P3.robot_radius, abs=1e-5)
    assert float(obs[1, column(P3, "d_obs")]) == P3.lidar_max and float(obs[1, column(P3, "a_obs")]) == 0.0


def test_reward_terms_by_hand(state_factory):
    p = P3
    pose = tri(1.0)
    pose[1, 0] -= 0.3  # stretch one edge
    s = state_factory(p, pose, target=(2.0, 0.0), circles=[(pose[0, 0], pose[0, 1] + 0.4, 0.1)], d_ref=1.0)
    zero = jnp.zeros((3, 2))
    rl = jnp.array([[0.5, 0.0], [0.0, 0.0], [0.0, 0.5]])
    _, s2, reward, term, trunc, info = step(jax.random.PRNGKey(0), s, zero, p, action_rl=rl)
    xy = np.asarray(s2.pose[:, :2])
    d = lambda i, j: np.linalg.norm(xy[i] - xy[j])  # noqa: E731
    dev = np.array([[abs(d(0, 2) - 1), abs(d(0, 1) - 1)], [abs(d(1, 0) - 1), abs(d(1, 2) - 1)],
                    [abs(d(2, 1) - 1), abs(d(2, 0) - 1)]])
    form = -2.0 * np.where(dev > 0.05, dev, 0.0).sum(1)
    np.testing.assert_allclose(np.asarray(info["r_formation"]), form, rtol=1e-5)
    cen = -3.5 * np.linalg.norm(xy.mean(0) - [2.0, 0.0])
    np.testing.assert_allclose(np.asarray(info["r_centroid"]), [cen] * 3, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(info["r_filter"]), [-2.5, 0.0, -2.5], rtol=1e-6)
    # Robot 0's nearest obstacle surface is 0.3 m above it: -1 * (0.5 - 0.3).
    assert float(info["r_obstacle"][0]) == pytest.approx(-0.2, abs=2e-3)
    assert float(info["r_obstacle"][1]) == 0.0
    terms = sum(np.asarray(info[k]) for k in env.REWARD_TERMS)
    np.testing.assert_allclose(np.asarray(reward), 2.0 * terms, rtol=1e-6)
    assert not bool(term) and not bool(trunc)
    assert float(info["formation_error"]) == pytest.approx(dev.mean(), rel=1e-5)


@pytest.mark.parametrize("kind", ["wall", "obstacle", "robot", "dynamic"])
def test_collision_detection_by_kind(state_factory, kind):
    pose = tri(1.2)
    kw = {}
    if kind == "wall":
        pose[0, :2] = [4.0, 4.86]  # 0.14 m from the top wall after no motion
    elif kind == "obstacle":
        kw["segments"] = [((pose[0, 0] - 1, pose[0, 1] + 0.14), (pose[0, 0] + 1, pose[0, 1] + 0.14))]
    elif kind == "robot":
        pose[1, :2] = pose[0, :2] + [0.25, 0.0]  # centres 0.25 < 0.105 + 0.15 apart
    else:
        kw["dynamic"] = [(pose[0, 0] + 0.44, pose[0, 1], 0.2, -1.0, 0.0)]  # surface 0.24 m, then 0.14 m
    s = state_factory(P3, pose, **kw)
    _, s2, reward, term, _, info = step(jax.random.PRNGKey(0), s, jnp.zeros((3, 2)), P3)
    flag = "obstacle" if kind == "dynamic" else kind
    assert bool(info[f"collision_{flag}"][0])
    for other in {"wall", "obstacle", "robot"} - {flag}:
        assert not bool(info[f"collision_{other}"].any())
    assert bool(term) and bool(info["collision"])
    assert float(info["r_collision"][0]) == -7000.0 and float(reward[0]) == -14000.0
    assert int(s2.step) == 0  # auto-reset
    assert not np.allclose(np.asarray(info["final_obs"]), 0.0)


def test_clearance_values(state_factory):
    pose = tri(1.0)
    s = state_factory(P3, pose, circles=[(pose[0, 0] + 1.0, pose[0, 1], 0.3)])
    c = env.clearances(s, P3)
    assert float(c["obstacle"][0]) == pytest.approx(0.7, abs=1e-6)
    assert float(c["robot"][0]) == pytest.approx(1.0 - 0.105, abs=1e-5)
    assert float(c["wall"][0]) == pytest.approx(5.0 - abs(pose[0, 1]), abs=1e-6)


def test_clearance_inside_a_box_is_negative_and_a_collision(state_factory):
    """Signed, as for circles: a centre 0.05 m inside a box's side is at -0.05; its lone sides are not bodies."""
    p = P3.replace(n_static_min=1, n_static_max=1, static_kinds=("box",))
    pose = np.array([[1.2, 0.0, 0.0], [-2.0, 2.0, 0.0], [-2.0, -2.0, 0.0]], np.float32)
    s = state_factory(p, pose, rects=[(1.0, 0.0, 0.5, 0.5, 0.0)])
    assert float(env.clearances(s, p)["obstacle"][0]) == pytest.approx(-0.05, abs=1e-6)
    _, _, _, term, _, info = step(jax.random.PRNGKey(0), s, jnp.zeros((3, 2)), p)
    assert bool(info["collision_obstacle"][0]) and bool(term)
    side = state_factory(p, pose, segments=[((1.25, -0.25), (1.25, 0.25))])  # one side alone: outside it
    assert float(env.clearances(side, p)["obstacle"][0]) == pytest.approx(0.05, abs=1e-6)


def test_stuck_terminates_after_30_steps(state_factory):
    s = state_factory(P3, tri(1.0))
    for t in range(30):
        _, s, reward, term, _, info = step(jax.random.PRNGKey(t), s, jnp.zeros((3, 2)), P3)
        assert bool(term) == (t == 29)
    assert bool(info["stuck"]) and float(reward[0]) == -14000.0
    # With stuck_ends off (the S-path test) the same robots are reported stuck, unpunished, and go on.
    p = P3.replace(stuck_ends=False)
    s = state_factory(p, tri(1.0))
    for t in range(31):
        _, s, reward, term, _, info = step(jax.random.PRNGKey(t), s, jnp.zeros((3, 2)), p)
        assert not bool(term) and bool(info["stuck"]) == (t >= 29)
    assert float(jnp.min(reward)) > -100.0


def test_goal_modes(state_factory):
    pose = tri(1.0)
    target = (0.1, 0.0)  # the centroid is at the origin: goal reached on the first step
    single = P3.replace(mode="single")
    _, _, r, term, _, info = step(jax.random.PRNGKey(0), state_factory(single, pose, target=target),
                                      jnp.zeros((3, 2)), single)
    assert bool(info["goal_reached"]) and bool(term) and float(r[0]) == 600.0
    _, s2, r, term, _, info = step(jax.random.PRNGKey(0), state_factory(P3, pose, target=target),
                                       jnp.zeros((3, 2)), P3)
    assert bool(info["goal_reached"]) and not bool(term) and int(s2.goals) == 1
    assert np.linalg.norm(np.asarray(s2.target)) >= P3.min_goal_dist  # respawned away from the centroid


def test_path_mode_advances_and_times_out(state_factory):
    p = P3.replace(mode="path", path_len=3, target_steps=5, max_steps=100)
    s = state_factory(p, tri(1.0))
    s = s.replace(targets=jnp.array([[0.05, 0.0], [3.0, 3.0], [-3.0, 3.0]]))
    slow = jnp.tile(jnp.array([[0.2, 0.0]]), (3, 1))  # moving, so never stuck
    _, s, _, term, _, info = step(jax.random.PRNGKey(0), s, jnp.zeros((3, 2)), p)
    assert bool(info["goal_reached"]) and int(s.target_idx) == 1 and not bool(term)
    for t in range(5):
        _, s, _, term, _, info = step(jax.random.PRNGKey(t), s, slow, p)
    assert bool(info["timeout"]) and int(s.target_idx) == 2 and int(info["path_timeouts"]) == 1
    for t in range(5):
        _, s, _, term, _, info = step(jax.random.PRNGKey(t), s, slow, p)
    assert bool(term) and int(info["path_timeouts"]) == 2 and int(info["goals"]) == 1


def test_truncation_at_step_limit(state_factory):
    p = P3.replace(max_steps=3)
    s = state_factory(p, tri(1.0))
    for t in range(3):
        _, s, _, term, trunc, _ = step(jax.random.PRNGKey(t), s, jnp.full((3, 2), 0.2, jnp.float32), p)
    assert bool(trunc) and not bool(term)


def test_dynamic_obstacles_bounce_off_walls(state_factory):
    s = state_factory(P3, tri(1.0), dynamic=[(4.78, 0.0, 0.2, 0.3, 0.0)])
    _, s2, *_ = step(jax.random.PRNGKey(0), s, jnp.full((3, 2), 0.2, jnp.float32), P3)
    assert float(s2.obstacles.dyn_vel[0, 0]) == pytest.approx(-0.3)
    assert float(s2.obstacles.dyn_pos[0, 0]) <= 4.8 + 1e-6


def test_chasing_obstacles_head_for_the_nearest_robot_at_their_speed(state_factory):
    """env.dynamic_chase (the adversary of benchmarks/evade.py): the obstacle at (3, 2) moving at 1.2 m/s
    turns toward the nearest robot, robot 0 at (0, 0.577), keeping its speed; without it, it goes on."""
    pose = tri(1.0)
    s = state_factory(P3, pose, dynamic=[(3.0, 2.0, 0.2, 0.0, -1.2)])
    a = jnp.full((3, 2), 0.2, jnp.float32)
    _, s2, *_ = step(jax.random.PRNGKey(0), s, a, P3.replace(dynamic_chase=True))
    aim = pose[0, :2] - np.array([3.0, 2.0])
    want = 1.2 * aim / np.linalg.norm(aim)
    np.testing.assert_allclose(np.asarray(s2.obstacles.dyn_vel[0]), want, atol=1e-5)
    np.testing.assert_allclose(np.asarray(s2.obstacles.dyn_pos[0]), [3.0, 2.0] + 0.1 * want, atol=1e-5)
    _, s3, *_ = step(jax.random.PRNGKey(0), s, a, P3)
    np.testing.assert_allclose(np.asarray(s3.obstacles.dyn_vel[0]), [0.0, -1.2], atol=1e-6)


def test_finite_for_degenerate_states(state_factory):
    pose = np.zeros((3, 3))  # all robots coincident, at the target, inside a cylinder
    s = state_factory(P3, pose, target=(0.0, 0.0), circles=[(0.0, 0.0, 0.2)])
    grad = jax.jit(jax.grad(lambda pz: jnp.sum(observe(s.replace(pose=pz), P3, scan(s.replace(pose=pz), P3))[0])))(s.pose)
    assert np.all(np.isfinite(np.asarray(grad)))
    obs, s2, r, term, trunc, info = step(jax.random.PRNGKey(0), s, jnp.zeros((3, 2)), P3)
    for leaf in jax.tree.leaves((obs, r, info)):
        assert np.all(np.isfinite(np.asarray(leaf, np.float64)))
    assert bool(term)


def test_jit_and_vmap_without_retracing():
    traces = []
    p = env.EnvParams(n_robots=3)  # retracing does not depend on the scenario; this one compiles fastest

    def counted(key, s, a):
        traces.append(1)
        return env.step(key, s, a, p)

    f = jax.jit(jax.vmap(counted))
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    _, s = jax.jit(jax.vmap(env.reset, (0, None)), static_argnums=1)(keys, p)
    for t in range(5):
        a = jax.random.uniform(jax.random.PRNGKey(t), (8, 3, 2))
        _, s, *_ = f(jax.random.split(jax.random.PRNGKey(t), 8), s, a)
    assert len(traces) == 1


def test_params_are_vmappable_leaves():
    """Numeric params are leaves: a batch of params (e.g. path ids) runs in one program."""
    p = env.EnvParams(mode="path")
    ids = jnp.arange(8)
    batch = jax.vmap(lambda i: p.replace(path_id=i))(ids)
    _, s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 8), batch)
    paths = np.asarray(s.targets).reshape(8, -1)
    assert len({tuple(np.round(f, 3)) for f in paths}) == 8


@pytest.mark.parametrize("key,value,match", [
    ("n_robots", 2, "env.n_robots"), ("mode", "race", "env.mode"), ("start", "zigzag", "env.start"),
    ("v_min", 1.0, "env.v_min"), ("n_static_min", 5, "env.n_static_min"), ("lidar_min", 0.2, "env.lidar_min"),
    ("static_kinds", ("cone",), "env.static_kinds"), ("d_ref_choices", (0.2,), "env.d_ref_choices"),
])
def test_invalid_params_name_the_key(key, value, match):
    with pytest.raises(env.ParamsError, match=match):
        env.check_env_params(env.EnvParams(**{key: value}))


def test_config_errors_name_the_key(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("env:\n  n_robot: 3\n")
    with pytest.raises(config.ConfigError, match="env.n_robot: unknown key"):
        config.load(str(f))
    f.write_text("env:\n  n_robots: three\n")
    with pytest.raises(config.ConfigError, match="env.n_robots: expected an integer"):
        config.load(str(f))
    with pytest.raises(config.ConfigError, match="env.max_steps: must be at least 1"):
        config.load_dict({}, ["env.max_steps=0"])
    cfg = config.load_dict({"env": {"dt": 1}}, ["env.n_robots=5"])
    assert cfg["env"].n_robots == 5 and isinstance(cfg["env"].dt, float)


def test_progress_term_is_the_centroids_progress_by_hand(state_factory):
    p = P3.replace(w_progress=40.0)
    pose = tri(1.0)
    pose[:, 2] = 0.0  # all facing +x, towards the target
    s = state_factory(p, pose, target=(3.0, 0.0), d_ref=1.0)
    a = jnp.array([[0.6, 0.0], [0.3, 0.0], [0.0, 0.0]])
    _, s2, reward, _, _, info = step(jax.random.PRNGKey(0), s, a, p)
    before = np.linalg.norm(pose[:, :2].mean(0) - [3.0, 0.0])
    after = np.linalg.norm(np.asarray(s2.pose[:, :2]).mean(0) - [3.0, 0.0])
    # The centroid moves (0.06 + 0.03) / 3 m along x, towards the target.
    assert before - after == pytest.approx(0.03, abs=1e-3)
    np.testing.assert_allclose(np.asarray(info["r_progress"]), 40.0 * (before - after), rtol=1e-4)
    assert float(step(jax.random.PRNGKey(0), s, a, P3)[5]["r_progress"][0]) == 0.0  # off by default
    with pytest.raises(env.ParamsError, match="env.w_progress"):
        env.check_env_params(P3.replace(w_progress=-1.0))


def test_formation_progress_term_is_the_deviations_decrease_by_hand(state_factory):
    p = P3.replace(w_formation_progress=100.0)
    pose = tri(1.0)
    pose[1, 0] -= 0.3  # robot 1 sits 0.3 m out; heading +x it drives back towards the triangle
    s = state_factory(p, pose, target=(3.0, 0.0), d_ref=1.0)
    a = jnp.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.0]])
    _, s2, _, _, _, info = step(jax.random.PRNGKey(0), s, a, p)

    def dev(xy):  # (N, 2): |d_ij - d_ref| for each robot's two ring neighbours
        d = lambda i, j: np.linalg.norm(xy[i] - xy[j])  # noqa: E731
        return np.array([[abs(d(0, 2) - 1), abs(d(0, 1) - 1)], [abs(d(1, 0) - 1), abs(d(1, 2) - 1)],
                         [abs(d(2, 1) - 1), abs(d(2, 0) - 1)]])

    gain = dev(pose[:, :2]).sum(1) - dev(np.asarray(s2.pose[:, :2])).sum(1)  # (N,)
    # Robot 1 drives 0.05 m along its edge to robot 2, and its two edges are the other robots' one each.
    assert gain[2] == pytest.approx(0.05, rel=1e-3) and gain[1] == pytest.approx(gain[0] + gain[2], rel=1e-4)
    np.testing.assert_allclose(np.asarray(info["r_formation_progress"]), 100.0 * gain, rtol=1e-4, atol=1e-5)
    assert float(step(jax.random.PRNGKey(0), s, a, P3)[5]["r_formation_progress"][1]) == 0.0
    with pytest.raises(env.ParamsError, match="env.w_formation_progress"):
        env.check_env_params(P3.replace(w_formation_progress=-1.0))


def test_optimistic_step_shares_resets_among_the_ended_environments():
    from jaxform.env.vec import optimistic_step

    p = env.check_env_params(env.EnvParams(n_robots=3, n_static_min=1, n_static_max=1, max_steps=50))
    b, ratio = 16, 4  # 4 resets per step
    _, s0 = jax.jit(jax.vmap(env.reset, (0, None)))(jax.random.split(jax.random.PRNGKey(0), b), p)
    lo, hi = env.action_bounds(p)
    a = jax.random.uniform(jax.random.PRNGKey(1), (b, 3, 2), minval=lo, maxval=hi)
    key = jax.random.PRNGKey(2)

    @jax.jit
    def both(s):
        out = optimistic_step(key, s, a, p, ratio)
        ref = jax.vmap(lambda k, st, act: env.step_env(k, st, act, p))(jax.random.split(jax.random.split(key)[0], b), s, a)
        fresh_obs = jax.vmap(lambda st: observe(st, p, scan(st, p))[0])(out[1])  # of every returned state
        return out, ref, fresh_obs

    for n_end in (3, 7):
        # Exactly these environments reach the step limit now (fresh resets cannot collide or stall in one step).
        ending = np.zeros(b, bool)
        ending[np.random.default_rng(n_end).choice(b, n_end, replace=False)] = True
        s = s0.replace(step=jnp.where(jnp.asarray(ending), p.max_steps - 1, 0))
        (obs, s2, r, term, trunc, info), ref, fresh_obs = both(s)
        done = np.asarray(term | trunc)
        np.testing.assert_array_equal(done, ending)
        # The others took exactly the plain transition.
        np.testing.assert_array_equal(np.asarray(obs)[~done], np.asarray(ref[0])[~done])
        np.testing.assert_array_equal(np.asarray(r), np.asarray(ref[2]))
        # The ended ones start afresh, with the observation of their new state.
        assert np.all(np.asarray(s2.step)[done] == 0)
        np.testing.assert_allclose(np.asarray(obs)[done], np.asarray(fresh_obs)[done], atol=1e-6)
        starts = np.asarray(s2.pose)[done][:, 0, 0]  # in the order the environments ended
        assert bool(info["reset_shared"]) == (n_end > b // ratio)
        assert len(np.unique(starts)) == min(n_end, b // ratio)
        if n_end > b // ratio:  # the k-th to end takes reset k mod 4
            np.testing.assert_array_equal(starts[4:7], starts[:3])
    with pytest.raises(ValueError, match="reset_ratio"):
        optimistic_step(key, s0, a, p, 3)


def test_the_stuck_counter_as_the_last_column():
    # env.observe_stuck: the last column is the robot's stuck count / stuck_steps, capped at 1; robots that
    # stand still count up by one per step, one that drives resets to 0; without the option it is absent.
    p = env.EnvParams(observe_stuck=True, stuck_ends=False, stuck_steps=4)
    assert env.obs_dim(p) == env.obs_dim(env.EnvParams()) + 1 == 53
    with pytest.raises(ValueError, match="observe_stuck"):
        env.column(env.EnvParams(), "stuck")
    obs, s = env.reset(jax.random.PRNGKey(0), p)
    col = env.column(p, "stuck")
    assert col == 52 and np.all(np.asarray(obs[:, col]) == 0.0)
    a = jnp.array([[0.0, 0.0], [0.0, 0.5], [0.3, 0.0]])  # still, turning in place, driving
    for t in range(1, 7):
        obs, s, *_ = env.step(jax.random.PRNGKey(t), s, a, p)
        np.testing.assert_allclose(np.asarray(obs[:, col]), [min(t / 4, 1.0), min(t / 4, 1.0), 0.0])
