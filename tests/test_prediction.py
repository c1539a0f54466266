"""filter.prediction = oracle: moving points in the NMPC (by hand and against IPOPT), the oracle's
velocities on hand-built states, and the certified check's dodge against a body that does not yield."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import config, env
from jaxform.env.observation import observe, scan
from jaxform.safety import FilterParams, cost, rollout, shift, solve
from jaxform.safety.closed_loop import run
from jaxform.safety.nmpc import engaged, predicted
from jaxform.safety.reference import IpoptFilter
from jaxform.safety.shield import filter_actions, init_track, oracle_velocities, perceived_points, point_velocities

P = FilterParams()


def test_moving_points_cost_by_hand():
    """Point j at step k sits at q_j + k dt u_j; with u = 0 the cost is the paper's, bit for bit."""
    a = jax.random.uniform(jax.random.PRNGKey(0), (20, 2), maxval=0.6)
    x0 = jnp.array([0.5, -0.2, 0.4])
    q = jnp.array([[1.0, 0.0], [0.0, 1.0], [0.6, 0.4]])
    u = jnp.array([[0.0, 0.0], [0.2, -0.5], [-0.3, 0.0]])
    a_rl = jnp.array([0.3, 0.1])
    xs = np.asarray(rollout(x0, a, 0.1))[:, :2]  # (21, 2)
    k = np.arange(21)[:, None] * 0.1
    close = sum(4.0 * np.exp(-20.0 * np.linalg.norm(xs - (np.asarray(q[j]) + k * np.asarray(u[j])), axis=1)).sum()
                for j in range(3))
    dev = np.asarray(a_rl - a[0])
    want = 10 * dev @ dev + 0.001 * float(jnp.sum(a[1:] ** 2)) + close
    moving = jnp.concatenate([q, u], -1)  # (3, 4)
    assert float(cost(a, x0, a_rl, moving, P)) == pytest.approx(want, rel=1e-5)
    still = jnp.concatenate([q, jnp.zeros_like(u)], -1)
    assert float(cost(a, x0, a_rl, still, P)) == float(cost(a, x0, a_rl, q, P))
    np.testing.assert_allclose(np.asarray(predicted(moving, 3, 0.1))[2], np.asarray(q + 0.2 * u), atol=1e-6)


def test_moving_points_against_ipopt():
    """The exact solver on moving points against IPOPT on the same predicted problem."""
    n = 40
    rng = np.random.default_rng(5)
    x0 = np.stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-np.pi, np.pi, n)], 1)
    ang, dist = rng.uniform(-np.pi, np.pi, (n, 3)), rng.uniform(0.3, 1.2, (n, 3))
    q = x0[:, None, :2] + dist[..., None] * np.stack([np.cos(ang), np.sin(ang)], -1)
    heading = rng.uniform(-np.pi, np.pi, (n, 3))
    u = rng.uniform(0.0, 0.5, (n, 3, 1)) * np.stack([np.cos(heading), np.sin(heading)], -1)
    pts = np.concatenate([q, u], -1).astype(np.float32)  # (n, 3, 4)
    a_rl = np.stack([rng.uniform(0, 0.75, n), rng.uniform(-0.75, 0.75, n)], 1)
    p = FilterParams(solver="exact", iterations=10)
    solve_b = jax.jit(jax.vmap(lambda x, a, q, w: solve(x, a, q, w, p)))
    a_cold, _, _ = solve_b(x0, a_rl, pts, jnp.zeros((n, 20, 2)))
    a_jax, j_jax, _ = solve_b(x0, a_rl, pts, jax.vmap(shift)(a_cold))  # and from a warm start
    ref = IpoptFilter(p)
    out = [ref.compare(x0[i], a_rl[i], pts[i], a_jax[i], j_jax[i]) for i in range(n)]
    gaps = np.array([c.gap for c in out])
    assert all(c.ok for c in out)
    assert np.median(gaps) <= 1e-4 and np.percentile(gaps, 95) <= 1e-2
    assert np.mean([c.agree for c in out]) >= 0.9
    # The prediction is not a no-op: the plans IPOPT finds with the points held fixed cost far more
    # on the moving problem than the JAX solutions.
    fixed = np.stack([ref.solve(x0[i], a_rl[i], pts[i, :, :2])[0] for i in range(n)]).astype(np.float32)
    j_fixed = jax.vmap(lambda a, x, ar, q: cost(a, x, ar, q, p))(fixed, x0, a_rl, pts)
    assert np.max(np.asarray(j_fixed) / np.asarray(j_jax)) > 2.0


def test_gate_looks_along_the_prediction():
    x0 = jnp.zeros(3)
    far = jnp.array([[3.0, 3.0, 0.0, 0.0], [-3.0, 3.0, 0.0, 0.0], [0.0, 0.9, 0.0, 0.0]])
    assert not bool(engaged(x0, far, P)) and not bool(engaged(x0, far[:, :2], P))
    coming = far.at[2, 3].set(-0.3)  # 0.9 m away, closing at 0.3 m/s: within 0.5 m after 1.4 s
    assert bool(engaged(x0, coming, P))


def test_oracle_velocities_by_hand(state_factory):
    """Neighbours move at their last speed along their heading; the obstacle point's velocity is that
    of the dynamic obstacle or non-neighbour robot under it, and zero on a static cylinder."""
    p = env.EnvParams(n_robots=4, n_static_max=1, n_dynamic_max=1)
    pose = np.array([[0.0, 0.0, 0.0], [0.0, 1.2, 0.5], [2.5, 2.5, 1.0], [-1.2, 0.0, -2.0]])
    prev = np.array([[0.1, 0.0], [0.4, 0.2], [0.6, 0.0], [0.3, -0.1]])
    s = state_factory(p, pose, circles=[(-1.2, -0.8, 0.2)], dynamic=[(0.6, -0.45, 0.15, 0.2, -0.1)], prev_action=prev)
    look = jax.jit(lambda s: (lambda obs: (obs, oracle_velocities(s, obs, p)))(observe(s, p, scan(s, p))[0]))
    obs, vel = look(s)
    vel = np.asarray(vel)  # (4, 3, 2)
    own = prev[:, :1] * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], -1)  # (4, 2)
    np.testing.assert_allclose(vel[:, 0], own[[3, 0, 1, 2]], atol=1e-6)  # ring neighbour i-1
    np.testing.assert_allclose(vel[:, 1], own[[1, 2, 3, 0]], atol=1e-6)  # ring neighbour i+1
    _, q = perceived_points(obs, s.pose, p)
    assert np.linalg.norm(np.asarray(q[0]) - [0.6, -0.45]) == pytest.approx(0.15, abs=1e-3)
    np.testing.assert_allclose(vel[0, 2], [0.2, -0.1], atol=1e-6)  # robot 0: on the dynamic cylinder
    assert np.linalg.norm(np.asarray(q[3]) - [-1.2, -0.8]) == pytest.approx(0.2, abs=1e-3)
    np.testing.assert_allclose(vel[3, 2], [0.0, 0.0], atol=1e-6)  # robot 3: on the static one
    # Robot 3 next to robot 1, which is not its ring neighbour (0 and 2 are): robot 1's obstacle point.
    s2 = s.replace(pose=s.pose.at[3].set(jnp.array([0.0, 1.65, 0.0])), prev_action=s.prev_action.at[3].set(jnp.array([0.5, 0.0])))
    np.testing.assert_allclose(np.asarray(look(s2)[1])[1, 2], [0.5, 0.0], atol=1e-6)


def dodge_scene(state_factory, fp: FilterParams, circles=(), pose=((0.0, 0.0, 0.0), (-1.0, 0.6, 0.0), (-1.0, -0.6, 0.0)),
                dynamic=((0.0, 2.0, 0.2, 0.0, -0.3),)):
    """Robot 0 of a formation stands still (its policy asks a = 0) while a dynamic cylinder drives
    straight at it from the side at 0.3 m/s (by default). Returns per step: hit, robot 0's fallback index
    and position (2,)."""
    p = env.EnvParams(n_robots=3, n_static_max=len(circles), n_dynamic_max=1, max_steps=200, stuck_ends=False)
    s = state_factory(p, pose, target=(-3.5, 3.5), circles=circles, dynamic=dynamic)

    @jax.jit
    def go(s):
        def body(c, k):
            obs, s, warm, track = c
            vel, track = point_velocities(fp, p, s, obs, track)
            a, warm, info = filter_actions(fp, p, s.pose, obs, jnp.zeros((3, 2)), warm, vel)
            obs, s, _, _, _, inf = env.step(k, s, a, p)
            return (obs, s, warm, track), (inf["collision_obstacle"][0], info.get("fallback", jnp.zeros(3, jnp.int32))[0],
                                           s.pose[0, :2])
        obs, _ = observe(s, p, scan(s, p))
        c = (obs, s, jnp.zeros((3, 20, 2)), init_track(fp, p, s, obs))
        return jax.lax.scan(body, c, jax.random.split(jax.random.PRNGKey(1), 80))[1]

    return tuple(np.asarray(x) for x in go(s))


def test_the_dodge_steps_out_of_the_way(state_factory):
    hit, _, _ = dodge_scene(state_factory, FilterParams(mode="certified"))
    assert hit.any()  # held in place, passive safety only: the cylinder drives into it
    hit, fallback, _ = dodge_scene(state_factory, FilterParams(mode="certified", prediction="oracle"))
    assert not hit.any() and (fallback == 3).any()


def test_the_dodge_on_every_return_sees_past_the_nearest_point(state_factory):
    """A static cylinder 0.3 m from robot 0 holds its nearest obstacle point while the dynamic one comes:
    the dodge on the nearest point sees a still world until the body is the nearest, too late; the
    dodge on every return (dodge_rays) steps aside in time, on the oracle's velocities and on those the
    robot's own scans give (prediction scan)."""
    behind = [(0.0, -0.45, 0.15)]  # its surface 0.3 m below robot 0, on the side away from the body
    hit, _, _ = dodge_scene(state_factory, FilterParams(mode="certified", prediction="oracle"), behind)
    assert hit.any()
    for prediction in ("oracle", "scan"):
        hit, fallback, _ = dodge_scene(state_factory, FilterParams(mode="certified", prediction=prediction, dodge_rays=True,
                                                                   dodge_steps=30, track_steps=10), behind)
        assert not hit.any() and (fallback == 3).any(), prediction


def test_the_dodge_keeps_off_the_walls(state_factory):
    """Robot 0 faces the east wall from 0.7 m while a dynamic cylinder sweeps south along it, its path
    0.1 m in front of the robot. The dodge on every return drives the robot at the wall, out of the
    state box, where the bound holds it (every move fails it so close to the wall) and the cylinder hits
    it. Scored against the state box too (dodge_box), with turns in place before driving away
    (dodge_turns), the robot turns away inside the box and is not hit."""
    pose = ((4.3, 0.0, 0.0), (3.3, 0.6, 0.0), (3.3, -0.6, 0.0))
    dynamic = ((4.5, 2.0, 0.2, 0.0, -0.3),)
    for prediction in ("oracle", "scan"):
        fp = FilterParams(mode="certified", prediction=prediction, dodge_rays=True, dodge_steps=30, track_steps=10)
        hit, _, xy = dodge_scene(state_factory, fp, pose=pose, dynamic=dynamic)
        assert hit.any() and xy[:, 0].max() > fp.state_box, prediction
        hit, fallback, xy = dodge_scene(state_factory, fp.replace(dodge_box=True, dodge_turns=(5, 10, 15, 20)),
                                        pose=pose, dynamic=dynamic)
        assert not hit.any() and (fallback == 3).any() and np.abs(xy).max() < fp.state_box, prediction


def test_dodge_plans_and_box_gap_by_hand():
    from jaxform.safety.certify import box_gap, dodge_plans, positions

    fp = FilterParams(mode="certified", prediction="oracle", dodge_steps=30, dodge_turns=(5, 20))
    a = jnp.array([0.3, 0.2])
    plans = np.asarray(dodge_plans(a, fp))  # (9 + 4, 30, 2)
    assert plans.shape == (13, 30, 2)
    np.testing.assert_allclose(plans[0], np.tile([0.3, 0.2], (30, 1)), rtol=1e-6)  # the chosen action, held
    np.testing.assert_allclose(plans[6], np.tile([0.0, 0.75], (30, 1)))  # a turn in place, held
    for row, (m, sign) in enumerate(((5, 1), (5, -1), (20, 1), (20, -1)), start=9):
        np.testing.assert_allclose(plans[row, :m], np.tile([0.0, sign * 0.75], (m, 1)))
        np.testing.assert_allclose(plans[row, m:], np.tile([0.75, 0.0], (30 - m, 1)))
    # turn 20 steps to the left from heading 0 (1.5 rad), then 10 steps straight at 0.075 m per step
    xs = np.asarray(positions(jnp.zeros(3), jnp.asarray(plans), fp))  # (13, 30, 2)
    np.testing.assert_allclose(xs[11, 19], [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(xs[11, 29], 0.75 * np.array([np.cos(1.5), np.sin(1.5)]), atol=1e-5)
    # the box: on the dodge's trigger at the state box's edge, less how far the positions leave it
    xs = jnp.array([[[0.0, 0.0], [4.0, 1.0]], [[4.75, 0.0], [0.0, -4.9]]])
    np.testing.assert_allclose(np.asarray(box_gap(xs, fp)), [0.65 + 0.25, -0.25 + 0.25], atol=1e-6)


def test_oracle_ray_velocities_by_hand(state_factory):
    """Each return's velocity is that of the moving body it lies on, by exact ray geometry: the
    dynamic cylinder's, a non-neighbour robot's (its last speed along its heading), and 0 on the
    static cylinder, on the neighbours and where the ray hits nothing."""
    from jaxform.env.geometry import ray_directions
    from jaxform.safety.shield import oracle_ray_velocities

    p = env.EnvParams(n_robots=4, n_static_max=1, n_dynamic_max=1)
    pose = np.array([[0.0, 0.0, 0.3], [0.0, 1.2, 0.5], [-0.9, -0.9, 1.0], [-1.2, 0.0, -2.0]])
    prev = np.array([[0.1, 0.0], [0.4, 0.2], [0.6, 0.0], [0.3, -0.1]])
    circles, dyn = [(0.3, -0.7, 0.2)], [(0.7, 0.2, 0.25, 0.2, -0.1)]
    s = state_factory(p, pose, circles=circles, dynamic=dyn, prev_action=prev)
    obs = observe(s, p, scan(s, p))[0]
    vel = np.asarray(jax.jit(lambda s, o: oracle_ray_velocities(s, o, p))(s, obs))  # (4, 40, 2)
    assert vel.shape == (4, p.n_rays, 2)
    ranges = np.asarray(obs[0, : p.n_rays])
    hits = pose[0, :2] + ranges[:, None] * np.asarray(ray_directions(jnp.float32(pose[0, 2]), p.n_rays))  # robot 0's returns
    on = lambda c, r: np.abs(np.linalg.norm(hits - c, axis=1) - r) < 1e-3  # noqa: E731
    on_dyn, on_static = on(dyn[0][:2], dyn[0][2]), on(circles[0][:2], circles[0][2])
    on_robot2, on_nbrs = on(pose[2, :2], p.robot_radius), on(pose[1, :2], p.robot_radius) | on(pose[3, :2], p.robot_radius)
    assert on_dyn.sum() >= 3 and on_static.sum() >= 2 and on_robot2.sum() >= 1 and on_nbrs.sum() >= 2
    np.testing.assert_allclose(vel[0, on_dyn], np.tile([0.2, -0.1], (on_dyn.sum(), 1)), atol=1e-6)
    robot2 = prev[2, 0] * np.array([np.cos(pose[2, 2]), np.sin(pose[2, 2])])
    np.testing.assert_allclose(vel[0, on_robot2], np.tile(robot2, (on_robot2.sum(), 1)), atol=1e-6)
    rest = ~on_dyn & ~on_robot2
    assert np.all(vel[0, rest] == 0.0)  # the static cylinder, the neighbours (ring 3 and 1), the walls
    # and as the last R rows of point_velocities with dodge_rays, after the three points
    fp = FilterParams(mode="certified", prediction="oracle", dodge_rays=True)
    both = np.asarray(jax.jit(lambda s, o: point_velocities(fp, p, s, o)[0])(s, obs))
    assert both.shape == (4, 3 + p.n_rays, 2)
    np.testing.assert_allclose(both[:, 3:], vel)
    np.testing.assert_allclose(both[:, :3], np.asarray(oracle_velocities(s, obs, p)))
    # the paper's filter has no dodge: it gets the three points only
    assert point_velocities(fp.replace(mode="paper"), p, s, obs)[0].shape == (4, 3, 2)


def test_the_dodge_scores_the_nearest_moving_returns():
    """With more returns than dodge_points, scoring only the nearest moving ones gives what scoring
    every return gives when no more than dodge_points of them move."""
    from jaxform.safety.certify import certify

    n, r = 64, 40
    key = jax.random.split(jax.random.PRNGKey(2), 4)
    ranges = jax.random.uniform(key[0], (n, r), minval=0.25, maxval=1.5)
    a = jax.random.uniform(key[1], (n, 2), minval=jnp.array([0.0, -0.75]), maxval=jnp.array([0.75, 0.75]))
    pose = jnp.zeros((n, 3))
    ang = jnp.arange(r) * (2 * jnp.pi / r)
    points = ranges[..., None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)  # (n, r, 2) the returns
    moving = jax.random.uniform(key[2], (n, r)) < 0.12  # ~5 of 40 move
    moving = moving & (jnp.cumsum(moving, 1) <= 8)
    vel = jnp.where(moving[..., None], -0.3 * points / ranges[..., None], 0.0)  # coming straight on
    go = lambda fp: jax.jit(jax.vmap(lambda a, rr, t: certify(a, rr, fp, t)))(a, ranges, (pose, points, vel))  # noqa: E731
    fp = FilterParams(mode="certified", prediction="oracle", dodge_rays=True, dodge_steps=30)
    every, nearest = go(fp.replace(dodge_points=r)), go(fp)
    np.testing.assert_array_equal(np.asarray(every[1]), np.asarray(nearest[1]))
    np.testing.assert_allclose(np.asarray(every[0]), np.asarray(nearest[0]))
    assert np.any(np.asarray(nearest[1]) == 3)


def test_the_dodge_keeps_the_guarantee_and_cuts_the_hits():
    """Robots that stand still among 4 dynamic obstacles (the proposal the check cannot save): with
    the dodge, on the oracle's velocities or on the robots' own scans (prediction scan), kept off the
    walls and turning before driving away or not, still no collision while moving and none with walls or
    robots, and far fewer robots driven into than without it, on the same episodes; also predicting
    the bodies turning back off the walls (dodge_bounce), and holding each dodge on while the chosen action
    passes near (dodge_hold, dodge_release)."""
    p = env.EnvParams(n_robots=3, n_dynamic_min=4, n_dynamic_max=4, dynamic_speed_max=0.3, max_steps=200,
                      stuck_ends=False)
    go = jax.jit(run, static_argnums=(1, 2, 3, 4, 5))
    rays = dict(dodge_rays=True, dodge_steps=30, track_steps=10)  # every return, over 3 s
    out = {name: {k: np.asarray(v) for k, v in go(jax.random.PRNGKey(3), p, fp, "still", 64, 200).items()}
           for name, fp in (("plain", FilterParams(mode="certified")),
                            ("oracle", FilterParams(mode="certified", prediction="oracle")),
                            ("oracle_rays", FilterParams(mode="certified", prediction="oracle", **rays)),
                            ("scan", FilterParams(mode="certified", prediction="scan")),
                            ("scan_rays", FilterParams(mode="certified", prediction="scan", **rays)),
                            ("scan_rays_walls", FilterParams(mode="certified", prediction="scan", dodge_box=True,
                                                             dodge_turns=(5, 10, 15, 20), **rays)),
                            ("scan_rays_walls_bounce_hold", FilterParams(mode="certified", prediction="scan", dodge_box=True,
                                                                         dodge_turns=(5, 10, 15, 20), dodge_bounce=True,
                                                                         dodge_hold=10, dodge_release=0.25, **rays)))}
    for name, o in out.items():
        assert not np.any(o["hit_while_moving"]), name
        assert not np.any(o["wall"] | o["robot"]), name
    hits = {name: int(o["obstacle"].sum()) for name, o in out.items()}
    assert hits["plain"] >= 15 and hits["oracle"] < 0.25 * hits["plain"] and hits["scan"] < 0.5 * hits["plain"], hits
    assert hits["oracle_rays"] < 0.5 * hits["oracle"], hits  # every return, over 3 s: half the hits again, at least
    assert hits["scan_rays"] <= hits["scan"] and hits["scan_rays"] < 0.25 * hits["plain"], hits
    assert hits["scan_rays_walls"] <= hits["scan_rays"], hits  # kept off the walls, turning before driving away


def test_prediction_errors():
    with pytest.raises(config.ConfigError, match="filter.prediction: must be one of"):
        config.load_dict({"filter": {"prediction": "kalman"}})
    with pytest.raises(config.ConfigError, match="filter.dodge_rays: needs filter.prediction: oracle or scan"):
        config.load_dict({"filter": {"dodge_rays": True}})
    with pytest.raises(config.ConfigError, match="filter.dodge_box: needs filter.prediction: oracle or scan"):
        config.load_dict({"filter": {"dodge_box": True}})
    with pytest.raises(config.ConfigError, match="filter.dodge_turns: each must be an integer in 1..dodge_steps - 1"):
        config.load_dict({"filter": {"prediction": "oracle", "dodge_steps": 30, "dodge_turns": [5, 30]}})
    with pytest.raises(config.ConfigError, match="filter.dodge_points: must be at least 1"):
        config.load_dict({"filter": {"prediction": "oracle", "dodge_rays": True, "dodge_points": 0}})
    p = env.EnvParams()
    obs, s = jax.jit(env.reset, static_argnums=1)(jax.random.PRNGKey(0), p)
    fp = FilterParams(prediction="oracle")
    with pytest.raises(ValueError, match="needs velocities"):
        filter_actions(fp, p, s.pose, obs, jnp.zeros((3, 2)), jnp.zeros((3, 20, 2)))
    assert point_velocities(FilterParams(), p, s, obs) == (None, None)
    velocities = jax.jit(lambda s, obs: point_velocities(fp, p, s, obs)[0])
    assert velocities(s, obs).shape == (3, 3, 2)
    # With leading batch dims (training's (E, N, ...)): each environment's own velocities.
    obs_b, s_b = jax.jit(jax.vmap(env.reset, (0, None)), static_argnums=1)(jax.random.split(jax.random.PRNGKey(1), 2), p)
    s_b = s_b.replace(prev_action=jnp.full((2, 3, 2), 0.5))
    vel = np.asarray(velocities(s_b, obs_b))  # (2, 3, 3, 2)
    assert vel.shape == (2, 3, 3, 2)
    np.testing.assert_allclose(np.linalg.norm(vel[:, :, :2], axis=-1), 0.5, atol=1e-5)  # both neighbours at 0.5 m/s


def test_the_dodge_leaves_static_points_to_the_bound():
    """With a static body under the obstacle point (velocity 0) the check sends what it sends without
    the dodge, even where the chosen action passes within collision_dist + dodge_margin of the point."""
    from jaxform.safety.certify import certify

    fp = FilterParams(mode="certified", prediction="oracle")
    key = jax.random.PRNGKey(0)
    ranges = jax.random.uniform(key, (64, 40), minval=0.2, maxval=1.0)
    a = jax.random.uniform(jax.random.PRNGKey(1), (64, 2), minval=jnp.array([0.0, -0.75]), maxval=jnp.array([0.75, 0.75]))
    pose = jnp.zeros((64, 3))
    point = jnp.stack([ranges[:, 0], jnp.zeros(64)], -1)  # the return straight ahead, 0.2-1.0 m away
    plain = jax.jit(jax.vmap(lambda a, r: certify(a, r, fp)))(a, ranges)
    still = jax.jit(jax.vmap(lambda a, r, t: certify(a, r, fp, t)))(a, ranges, (pose, point[:, None], jnp.zeros((64, 1, 2))))
    np.testing.assert_array_equal(np.asarray(plain[0]), np.asarray(still[0]))
    moving = jax.jit(jax.vmap(lambda a, r, t: certify(a, r, fp, t)))(a, ranges, (pose, point[:, None], jnp.tile(jnp.array([-0.3, 0.0]), (64, 1, 1))))
    assert np.any(np.asarray(moving[1]) == 3)  # and the same returns coming closer make some robots dodge


def test_bounce_by_hand_and_against_the_simulator():
    """certify.bounce folds straight motion into the arena as an elastic turn back off its walls: by hand,
    and against the environment's own dynamic obstacles (scenarios.move_dynamic, which clips at the
    wall and so loses at most one step's overshoot per turn)."""
    from jaxform.env.scenarios import move_dynamic
    from jaxform.safety.certify import bounce

    # 4.9 is 0.3 past 4.6: back to 4.3; -5.3 is 0.7 past -4.6: -3.9; 9.5 is 4.6 out and 4.9 back: -0.3
    np.testing.assert_allclose(np.asarray(bounce(jnp.array([4.9, -5.3, 9.5, 0.5]), 4.6)), [4.3, -3.9, -0.3, 0.5], atol=1e-5)
    p = env.EnvParams(n_dynamic_max=8)
    _, s = jax.jit(env.reset, static_argnums=1)(jax.random.PRNGKey(4), p)
    key = jax.random.split(jax.random.PRNGKey(5), 2)
    o = s.obstacles.replace(dyn_pos=jax.random.uniform(key[0], (8, 2), minval=-4.5, maxval=4.5),
                            dyn_vel=jax.random.uniform(key[1], (8, 2), minval=0.2, maxval=0.3)
                            * jnp.sign(jax.random.normal(key[0], (8, 2))))
    start, v0, lim = np.asarray(o.dyn_pos), np.asarray(o.dyn_vel), p.arena_half - np.asarray(o.dyn_r)[:, None]
    err_straight, err_bounce = 0.0, 0.0
    for t in range(1, 201):  # 20 s, 4-6 m along each axis: most of them reach a wall, none twice
        o = move_dynamic(o, p)
        straight = start + t * p.dt * v0  # (8, 2) as the dodge predicts without the flag
        err_straight = max(err_straight, np.abs(straight - np.asarray(o.dyn_pos)).max())
        err_bounce = max(err_bounce, np.abs(np.asarray(bounce(jnp.asarray(straight), jnp.asarray(lim))) - np.asarray(o.dyn_pos)).max())
    turned = np.sum(np.abs(start + 20.0 * v0) > lim)
    assert turned >= 8 and err_straight > 0.3, (turned, err_straight)  # they did turn back
    assert err_bounce <= 0.3 * p.dt + 1e-5, err_bounce


def test_the_dodge_sees_a_body_turn_back_off_the_wall():
    """A robot that stands 0.8 m from the east wall, and a moving point that heads for the wall past it:
    straight on, its closest pass over the 3 s is 0.495 m (at 1.2 s, a step before the 1.25 s of the
    line's closest point: by hand), so the dodge waits; turning
    back off the wall (dodge_bounce, 0.4 m inside it) the point comes back to 0.1 m at 3 s, and it
    dodges."""
    from jaxform.safety.certify import certify, positions, predicted_gap

    fp = FilterParams(mode="certified", prediction="oracle", dodge_rays=True, dodge_steps=30)
    pose = jnp.array([4.2, 0.0, jnp.pi])
    points, vel = jnp.array([[4.3, -0.6]]), jnp.array([[0.2, 0.2]])
    xs = positions(pose, jnp.zeros((1, 30, 2)), fp)  # (1, 30, 2) held still
    np.testing.assert_allclose(float(predicted_gap(xs, points, vel, fp)[0]), np.hypot(0.34, 0.36), atol=1e-5)
    np.testing.assert_allclose(float(predicted_gap(xs, points, vel, fp, 5.0 - 0.4)[0]), 0.1, atol=1e-5)
    ranges, a = jnp.full(40, 3.0), jnp.zeros(2)
    assert int(certify(a, ranges, fp, (pose, points, vel))[1]) == 0
    sent, k = certify(a, ranges, fp, (pose, points, vel), 4.6)
    assert int(k) == 3 and float(jnp.abs(sent).max()) > 0
    # the wall's position comes from the environment, only with the flag
    from jaxform.safety.shield import bounce_walls
    assert bounce_walls(fp, env.EnvParams()) is None
    assert bounce_walls(fp.replace(dodge_bounce=True), env.EnvParams()) == pytest.approx(4.6)
    with pytest.raises(config.ConfigError, match="filter.dodge_bounce: needs filter.prediction: oracle or scan"):
        config.load_dict({"filter": {"dodge_bounce": True}})
    with pytest.raises(config.ConfigError, match="filter.bounce_inset: must be non-negative"):
        config.load_dict({"filter": {"prediction": "oracle", "dodge_bounce": True, "bounce_inset": -0.1}})


def test_the_dodge_sees_the_turn_back_in_closed_loop(state_factory):
    """Robot 0 stands 0.7 m from the east wall, facing it, while a dynamic cylinder heads north-east for
    the wall just south of it. Straight on, the cylinder's predicted path passes the robot by, so the
    dodge (every return, kept off the walls, turning first) waits until the cylinder has turned back
    off the wall, and it is hit. Predicting the turn back (dodge_bounce), on the oracle's velocities or
    the robot's own scans, it steps aside in time."""
    pose = ((4.3, 0.0, 0.0), (3.3, 0.6, 0.0), (3.3, -0.6, 0.0))
    dynamic = ((4.3, -1.2, 0.2, 0.15, 0.26),)
    for prediction in ("oracle", "scan"):
        fp = FilterParams(mode="certified", prediction=prediction, dodge_rays=True, dodge_steps=30, track_steps=10,
                          dodge_box=True, dodge_turns=(5, 10, 15, 20))
        hit, _, _ = dodge_scene(state_factory, fp, pose=pose, dynamic=dynamic)
        assert hit.any(), prediction
        hit, fallback, _ = dodge_scene(state_factory, fp.replace(dodge_bounce=True), pose=pose, dynamic=dynamic)
        assert not hit.any() and (fallback == 3).any(), prediction


def test_the_dodge_holds_on_after_its_trigger():
    """A body that will pass 0.36 m from a robot that stands still: outside the trigger (0.25 m), so the
    dodge sends the chosen action; within a hold (filter.dodge_hold) it sends the best candidate instead
    (fallback 4), unless the chosen action scores best. The hold is renewed only by a triggered dodge."""
    from jaxform.safety.certify import certify, next_hold

    fp = FilterParams(mode="certified", prediction="oracle", dodge_rays=True, dodge_steps=30, dodge_hold=10)
    ranges, a, pose = jnp.full(40, 3.0), jnp.zeros(2), jnp.zeros(3)
    threat = (pose, jnp.array([[1.0, 0.35]]), jnp.array([[-0.3, 0.0]]))
    go = jax.jit(lambda h, t: certify(a, ranges, fp, t, None, h))
    sent, k = go(0, threat)
    assert int(k) == 0 and np.all(np.asarray(sent) == 0.0)
    sent, k = go(3, threat)
    assert int(k) == 4 and float(sent[0]) > 0.0  # drives off the body's path
    still = (pose, threat[1], jnp.zeros((1, 2)))  # nothing moves: the chosen action scores as well as any
    assert int(go(3, still)[1]) == 0
    near = (pose, jnp.array([[1.0, 0.1]]), jnp.array([[-0.3, 0.0]]))  # a pass within the trigger
    assert int(go(0, near)[1]) == 3 and int(go(3, near)[1]) == 3
    np.testing.assert_array_equal(np.asarray(next_hold(jnp.array([0, 5, 1, 0, 7]), jnp.array([3, 4, 0, 1, 3]), fp)),
                                  [10, 4, 0, 0, 10])
    # dodge_release: a hold acts only within the trigger (0.25 m) + release of the chosen action's pass (0.35 m)
    for release, kind in ((0.2, 4), (0.05, 0)):
        fr = fp.replace(dodge_release=release)
        assert int(jax.jit(lambda t: certify(a, ranges, fr, t, None, 3)[1])(threat)) == kind, release
    with pytest.raises(config.ConfigError, match="filter.dodge_release: needs filter.dodge_hold"):
        config.load_dict({"filter": {"prediction": "oracle", "dodge_release": 0.2}})


def test_the_filter_memory_carries_the_hold(state_factory):
    """filter.dodge_hold: init_track gives every robot a hold of 0 steps (with the oracle's velocities
    too, where there is no tracker), point_velocities passes it on, filter_actions moves it on
    (info['track']), restart_track clears it where an episode ended; without the memory, a clear error."""
    from jaxform.safety.shield import restart_track

    p = env.EnvParams(n_robots=3, n_dynamic_max=1, stuck_ends=False)
    pose = ((0.0, 0.0, 0.0), (-1.0, 0.6, 0.0), (-1.0, -0.6, 0.0))
    s = state_factory(p, pose, target=(-3.5, 3.5), dynamic=((0.7, 0.0, 0.2, -0.3, 0.0),))  # coming at robot 0
    obs = observe(s, p, scan(s, p))[0]
    for prediction in ("oracle", "scan"):
        fp = FilterParams(mode="certified", prediction=prediction, dodge_rays=True, dodge_steps=30, dodge_hold=10)
        track = init_track(fp, p, s, obs)
        np.testing.assert_array_equal(np.asarray(track.hold), [0, 0, 0])
        if prediction == "oracle":
            assert track.hits is None
        vel, track = jax.jit(lambda s, o, t: point_velocities(fp, p, s, o, t))(s, obs, track.replace(hold=jnp.array([0, 2, 0])))
        np.testing.assert_array_equal(np.asarray(track.hold), [0, 2, 0])
        info = jax.jit(lambda x, o, v, t: filter_actions(fp, p, x, o, jnp.zeros((3, 2)), jnp.zeros((3, 20, 2)), v, t)[2])(
            s.pose, obs, vel, track)
        fallback, hold = np.asarray(info["fallback"]), np.asarray(info["track"].hold)
        np.testing.assert_array_equal(hold, np.where(fallback == 3, 10, np.maximum(np.array([0, 2, 0]) - 1, 0)))
        if prediction == "oracle":
            assert fallback[0] == 3 and hold[0] == 10  # robot 0 dodges the body coming at it
        batch = jax.tree.map(lambda x: jnp.stack([x, x]), info["track"])  # (2, N)
        fresh = restart_track(fp, p, batch, jnp.array([True, False]), jax.tree.map(lambda x: jnp.stack([x, x]), s),
                              jnp.stack([obs, obs]))
        np.testing.assert_array_equal(np.asarray(fresh.hold), [[0, 0, 0], hold])
        with pytest.raises(ValueError, match="filter's memory"):
            filter_actions(fp, p, s.pose, obs, jnp.zeros((3, 2)), jnp.zeros((3, 20, 2)), vel)
    with pytest.raises(config.ConfigError, match="filter.dodge_hold: needs filter.prediction: oracle or scan"):
        config.load_dict({"filter": {"dodge_hold": 5}})
