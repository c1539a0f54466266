"""The JAX safety filter: model, cost and gradient by hand, and against casadi/IPOPT."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import config, env
from jaxform.safety import FilterParams, check_filter_params, cost, nmpc_filter, rollout, shift, solve
from jaxform.safety.reference import IpoptFilter

P = FilterParams()
# One program for the single-robot tests below (op by op, one solve took ~10 s to run).
one_filter = jax.jit(lambda x, n, o, a, w: nmpc_filter(P, x, n, o, a, w))


def random_instances(n, seed=0):
    rng = np.random.default_rng(seed)
    x0 = np.stack([rng.uniform(-4, 4, n), rng.uniform(-4, 4, n), rng.uniform(-np.pi, np.pi, n)], 1)
    ang = rng.uniform(-np.pi, np.pi, (n, 3))
    dist = rng.uniform(0.2, 1.2, (n, 3))
    pts = x0[:, None, :2] + dist[..., None] * np.stack([np.cos(ang), np.sin(ang)], -1)
    a_rl = np.stack([rng.uniform(0, 0.75, n), rng.uniform(-0.75, 0.75, n)], 1)
    return x0, pts, a_rl


def test_rollout_matches_env_dynamics():
    a = jax.random.uniform(jax.random.PRNGKey(0), (20, 2), minval=jnp.array([0, -0.75]), maxval=jnp.array([0.75, 0.75]))
    x0 = jnp.array([1.0, -2.0, 3.0])
    xs = rollout(x0, a, 0.1)
    x = x0
    for k in range(20):
        x = env.unicycle(x, a[k], 0.1)
        np.testing.assert_allclose(np.asarray(xs[k + 1]), np.asarray(x), atol=1e-5)


def test_cost_by_hand():
    a = jnp.zeros((20, 2)).at[0].set(jnp.array([0.5, 0.0])).at[3].set(jnp.array([0.2, 0.1]))
    x0 = jnp.array([0.0, 0.0, 0.0])
    pts = jnp.array([[1.0, 0.0], [0.0, 1.0], [-0.5, 0.0]])
    a_rl = jnp.array([0.6, 0.3])
    xs = np.asarray(rollout(x0, a, 0.1))
    close = sum(4.0 * np.exp(-20.0 * np.linalg.norm(xs[:, :2] - q, axis=1)).sum() for q in np.asarray(pts))
    want = 10 * 0.1 ** 2 + 10 * 0.3 ** 2 + 0.001 * (0.2 ** 2 + 0.1 ** 2) + close
    assert float(cost(a, x0, a_rl, pts, P)) == pytest.approx(want, rel=1e-5)


def test_gradient_matches_finite_differences():
    x0, pts, a_rl = (v[0] for v in random_instances(1, seed=3))
    with jax.enable_x64(True):
        x0, pts, a_rl = jnp.asarray(x0, jnp.float64), jnp.asarray(pts, jnp.float64), jnp.asarray(a_rl, jnp.float64)
        a = jax.random.uniform(jax.random.PRNGKey(1), (20, 2), jnp.float64, minval=0.05, maxval=0.5)
        g = np.asarray(jax.grad(cost)(a, x0, a_rl, pts, P))
        eps = 1e-6
        for k, i in [(0, 0), (0, 1), (5, 0), (12, 1), (19, 0)]:
            e = jnp.zeros_like(a).at[k, i].set(eps)
            fd = (cost(a + e, x0, a_rl, pts, P) - cost(a - e, x0, a_rl, pts, P)) / (2 * eps)
            assert g[k, i] == pytest.approx(float(fd), rel=1e-5, abs=1e-8)


def test_filter_interface_jit_vmap_and_info():
    x0, pts, a_rl = random_instances(16)
    f = jax.jit(jax.vmap(lambda x, n, o, a, w: nmpc_filter(P, x, n, o, a, w)))
    a_safe, warm, info = f(x0, pts[:, :2], pts[:, 2], a_rl, jnp.zeros((16, 20, 2)))
    assert a_safe.shape == (16, 2) and warm.shape == (16, 20, 2) and info["horizon"].shape == (16, 21, 2)
    lo, hi = np.array([0, -0.75]), np.array([0.75, 0.75])
    assert np.all(np.asarray(a_safe) >= lo - 1e-7) and np.all(np.asarray(a_safe) <= hi + 1e-7)
    np.testing.assert_allclose(np.asarray(info["delta"]), np.abs(np.asarray(a_safe) - a_rl), atol=1e-6)
    assert np.all(np.asarray(info["changed"]) == (np.asarray(info["delta"]).max(1) > P.changed_tol))
    for leaf in jax.tree.leaves((a_safe, warm, info)):
        assert np.all(np.isfinite(np.asarray(leaf, np.float64)))
    np.testing.assert_allclose(np.asarray(shift(jnp.arange(6.0).reshape(3, 2))), [[2, 3], [4, 5], [4, 5]])


def test_far_from_everything_the_filter_passes_the_action_through():
    x0 = jnp.array([0.0, 0.0, 0.0])
    pts = jnp.array([[3.0, 3.0], [-3.0, 3.0], [3.0, -3.0]])
    a_rl = jnp.array([0.5, 0.2])
    a_safe, _, info = one_filter(x0, pts[:2], pts[2], a_rl, jnp.zeros((20, 2)))
    np.testing.assert_allclose(np.asarray(a_safe), np.asarray(a_rl), atol=1e-4)
    assert not bool(info["changed"])


def test_filter_slows_down_before_an_obstacle_ahead():
    x0 = jnp.array([0.0, 0.0, 0.0])
    pts = jnp.array([[0.0, 3.0], [0.0, -3.0], [0.2, 0.0]])  # obstacle point 0.2 m ahead
    a_safe, _, info = one_filter(x0, pts[:2], pts[2], jnp.array([0.75, 0.0]), jnp.zeros((20, 2)))
    assert float(a_safe[0]) < 0.75 - 0.05 and bool(info["changed"])


@pytest.mark.parametrize("solver,n", [("fast", 60), ("exact", 80)])
def test_against_ipopt(solver, n):
    """Costs and first actions against IPOPT (the better of a cold and a JAX-initialised start).

    Both solvers converge in the median; only the exact one also in the tail (p95), where the fast
    one stops at the spurious "stop" KKT point or has not converged (docs/safety.md).
    """
    p = FilterParams(solver=solver, iterations=10 if solver == "exact" else 20)
    x0, pts, a_rl = random_instances(n, seed=11)
    solve_b = jax.jit(jax.vmap(lambda x, a, q, w: solve(x, a, q, w, p)))
    a_cold, _, _ = solve_b(x0, a_rl, pts, jnp.zeros((n, 20, 2)))
    # Warm-started case: apply the first action, shift, solve again at the next state.
    x1 = np.asarray(jax.vmap(env.unicycle, (0, 0, None))(jnp.asarray(x0, jnp.float32), a_cold[:, 0], 0.1))
    warm = jax.vmap(shift)(a_cold)
    a_jax, j_jax, res = solve_b(x1, a_rl, pts, warm)
    ref = IpoptFilter(p)
    out = [ref.compare(x1[i], a_rl[i], pts[i], a_jax[i], j_jax[i]) for i in range(n)]
    assert all(c.ok for c in out)
    gaps, agree = np.array([c.gap for c in out]), [c.agree for c in out]
    assert np.median(gaps) <= 1e-4
    assert np.mean(agree) >= 0.9
    if solver == "exact":
        assert np.percentile(gaps, 95) <= 1e-2
    # A cold solve kept from an earlier call gives the same comparison.
    kept = ref.solve(x1[0], a_rl[0], pts[0]) + (0.0,)
    assert ref.compare(x1[0], a_rl[0], pts[0], a_jax[0], j_jax[0], cold=kept)[:3] == out[0][:3]


def test_exact_solver_escapes_the_stop_point():
    """A robot facing a close point just off its heading: stopping is a KKT point (v = 0 at its
    bound, and with v = 0 the positions do not depend on w). The fast solver and a cold IPOPT stay
    there; the exact solver turns in place and drives off, at a lower cost than either, and IPOPT
    started from its solution does not improve on it."""
    x0, a_rl, warm = jnp.array([0.0, 0.0, 0.0]), jnp.array([0.3, 0.0]), jnp.zeros((20, 2))
    pts = jnp.array([[-3.0, 3.0], [-3.0, -3.0], [0.22, -0.03]])
    out = {s: jax.jit(lambda x, a, q, w, s=s: solve(x, a, q, w, FilterParams(solver=s, iterations=10)))(x0, a_rl, pts, warm)
           for s in ("fast", "exact")}
    assert float(jnp.max(out["fast"][0][1:, 0])) == 0.0  # stopped after a_0
    assert float(out["exact"][1]) < float(out["fast"][1]) - 0.1
    assert float(jnp.max(out["exact"][0][1:, 0])) > 0.5  # drives off
    ref = IpoptFilter(P)
    _, j_cold, ok_cold = ref.solve(np.asarray(x0), np.asarray(a_rl), np.asarray(pts))
    _, j_from, ok_from = ref.solve(np.asarray(x0), np.asarray(a_rl), np.asarray(pts), warm_u=np.asarray(out["exact"][0]))
    assert ok_cold and ok_from
    assert float(out["exact"][1]) < j_cold - 0.1
    assert float(out["exact"][1]) <= j_from * (1 + 1e-4)


def test_cost_value_is_cost():
    from jaxform.safety.nmpc import cost_value, escape_starts

    x0, pts, a_rl = (jnp.asarray(v[0], jnp.float32) for v in random_instances(1, seed=5))
    starts = escape_starts(jnp.zeros((20, 2)), a_rl, x0, pts, P)
    assert starts.shape == (13, 20, 2)
    np.testing.assert_allclose(np.asarray(starts[:, 0]), np.broadcast_to(np.asarray(a_rl), (13, 2)))
    for a in starts:
        assert float(cost_value(a, x0, a_rl, pts, P)) == pytest.approx(float(cost(a, x0, a_rl, pts, P)), rel=1e-5)


def test_filter_config_errors_name_the_key():
    with pytest.raises(config.ConfigError, match="filter.mode"):
        check_filter_params(FilterParams(mode="magic"))
    with pytest.raises(config.ConfigError, match="filter.solver"):
        config.load_dict({}, ["filter.solver=newton"])
    with pytest.raises(config.ConfigError, match="filter.screen"):
        config.load_dict({}, ["filter.solver=exact", "filter.iterations=3"])
    assert config.load_dict({}, ["filter.iterations=3"])["filter"].iterations == 3  # screen is for exact only
    with pytest.raises(config.ConfigError, match="filter.screened"):
        config.load_dict({}, ["filter.screened=14"])
    with pytest.raises(config.ConfigError, match="filter.starts: must be in 1..screened"):
        config.load_dict({}, ["filter.screened=2", "filter.starts=3"])
    with pytest.raises(config.ConfigError, match="filter.iterations: expected an integer"):
        config.load_dict({"filter": {"iterations": 2.5}})
    assert config.load_dict({}, ["filter.iterations=10"])["filter"].iterations == 10


def test_shield_uses_what_the_robot_perceives(state_factory):
    from jaxform.env.observation import observe, scan
    from jaxform.safety.shield import filter_actions, perceived_points

    p = env.EnvParams(n_robots=3, n_static_max=1)
    pose = np.array([[0.0, 0.0, 0.3], [1.0, 0.0, -1.0], [0.0, 1.2, 2.0]])
    s = state_factory(p, pose, circles=[(-0.8, 0.0, 0.2)])
    obs, _ = jax.jit(lambda s: observe(s, p, scan(s, p)))(s)
    nbrs, obstacle = jax.jit(lambda o, x: perceived_points(o, x, p))(obs, s.pose)
    np.testing.assert_allclose(np.asarray(nbrs[0]), pose[[2, 1], :2], atol=1e-5)
    # Robot 0's nearest scan hit lies on the cylinder's surface (0.6 m away, along a ray).
    assert np.linalg.norm(np.asarray(obstacle[0]) - [-0.8, 0.0]) == pytest.approx(0.2, abs=0.02)
    a_rl = jnp.full((3, 2), 0.4)
    off = FilterParams(mode="off")
    a, _, info = jax.jit(lambda *v: filter_actions(off, p, *v))(s.pose, obs, a_rl, {"warm": jnp.zeros((3, 20, 2))})
    np.testing.assert_array_equal(np.asarray(a), np.asarray(a_rl))
    a, mem, info = jax.jit(lambda *v: filter_actions(P, p, *v))(s.pose, obs, a_rl, {"warm": jnp.zeros((3, 20, 2))})
    assert a.shape == (3, 2) and mem["warm"].shape == (3, 20, 2)


def test_cheapest_picks_the_smallest_costs_in_order():
    from jaxform.safety.nmpc import cheapest

    rng = np.random.default_rng(0)
    for t in range(50):
        j = rng.integers(0, 4, 13) if t % 2 else rng.normal(size=13)  # ties on odd draws
        sel = np.asarray(cheapest(jnp.asarray(j, jnp.float32), 4))
        assert sel.shape == (4, 13) and np.all(sel.sum(1) == 1) and sel.sum(0).max() == 1
        assert sel.argmax(1).tolist() == np.argsort(j, kind="stable")[:4].tolist()


def _lanes_reference(fp, x0, a_rl, pts, warm):
    """Each lane's solution solved alone, robot by robot, and which robots the gate engages."""
    from jaxform.safety.nmpc import clear_lane, engaged, exact_lane

    each = lambda q: jax.jit(jax.vmap(lambda x, a, z, w: solve(x, a, z, w, q)))  # noqa: E731
    a_e, j_e, _ = each(exact_lane(fp))(x0, a_rl, pts, warm)
    a_f, j_f, _ = each(clear_lane(fp))(x0, a_rl, pts, warm)
    eng = np.asarray(jax.vmap(lambda x, z: engaged(x, z, fp))(x0, pts))
    return np.asarray(a_e), np.asarray(a_f), eng


@pytest.mark.parametrize("m,group,share", [pytest.param(150, 32, 0.25, marks=pytest.mark.slow), (7, 64, 0.25)])
def test_gated_solver_routes_each_robot_to_its_lane(m, group, share):
    """Engaged robots (a point within `gate`) get the exact solution, in order, while their group has
    exact slots; the rest, and the overflow, get the clear lane's fast one. On the hard drawn set, where
    most robots are engaged, groups of 32 (the last one padded) with 8 slots overflow; 7 robots (one
    environment) get a slot each and never do."""
    from jaxform.safety import solve_batch

    x0, pts, a_rl = (jnp.asarray(v, jnp.float32) for v in random_instances(m, seed=7))
    pts = pts.at[::3].add(2.0)  # a third of the robots are clear of every point
    warm = jnp.zeros((m, 20, 2))
    # Small exact-lane settings: this test is about routing (quality is the IPOPT tests'), and they compile fast.
    fp = FilterParams(solver="gated", iterations=3, screened=2, screen=1, newton=1, cg_iterations=2,
                      gate_group=group, gate_share=share)
    a, j, res, lanes = jax.jit(lambda *v: solve_batch(*v, fp))(x0, a_rl, pts, warm)
    a_e, a_f, eng = _lanes_reference(fp, x0, a_rl, pts, warm)
    exact, overflow = np.asarray(lanes["exact"]), np.asarray(lanes["overflow"])
    np.testing.assert_array_equal(exact | overflow, eng)
    assert not np.any(exact & overflow)
    # The first C engaged robots of each group, in order, hold its C slots.
    s = min(group, m)
    c = min(s, max(8, int(np.ceil(share * s))))
    for g0 in range(0, m, s):
        e = np.flatnonzero(eng[g0:g0 + s])
        np.testing.assert_array_equal(np.flatnonzero(exact[g0:g0 + s]), e[:c])
    # The exact lane's problems are solved in a different batch layout, so floating point differs and
    # the barely-weighted later controls (R = 0.001) drift: compare its costs and first actions.
    a, j = np.asarray(a), np.asarray(j)
    j_e = np.asarray(jax.vmap(lambda u, x, ar, z: cost(u, x, ar, z, fp))(jnp.asarray(a_e), x0, a_rl, pts))
    np.testing.assert_allclose(j[exact], j_e[exact], rtol=1e-3)
    np.testing.assert_allclose(a[exact, 0], a_e[exact, 0], atol=2e-3)
    np.testing.assert_allclose(a[~exact], a_f[~exact], atol=1e-4)
    assert np.any(exact) and np.any(~eng) and (np.any(overflow) == (m > 8))
    assert np.all(np.isfinite(np.asarray(j))) and np.all(np.isfinite(np.asarray(res)))


@pytest.mark.slow
def test_gated_filter_across_environments_matches_one_environment_at_a_time():
    """filter_actions on (E, N) robots compacts across environments, and gives each robot what the
    one-environment call gives it when no group overflows."""
    from jaxform.safety.shield import filter_actions, init_memory

    p = env.EnvParams(n_robots=3, n_static_max=1)
    obs, states = jax.jit(jax.vmap(env.reset, (0, None)))(jax.random.split(jax.random.PRNGKey(3), 24), p)
    fp = FilterParams(solver="gated", iterations=3, screened=2, screen=1, newton=1, cg_iterations=2,
                      gate_group=16, gate_share=1.0, gate=0.9)
    a_rl = jax.random.uniform(jax.random.PRNGKey(4), (24, 3, 2), minval=jnp.array([0.0, -0.75]), maxval=0.75)
    mem = init_memory(fp, p, (24,))
    a, m, info = jax.jit(lambda *v: filter_actions(fp, p, *v))(states.pose, obs, a_rl, mem)
    assert a.shape == (24, 3, 2) and m["warm"].shape == (24, 3, 20, 2) and info["exact"].shape == (24, 3)
    assert 0 < float(np.mean(info["exact"])) < 1 and not np.any(info["overflow"])
    one = jax.jit(jax.vmap(lambda *v: filter_actions(fp, p, *v)))(states.pose, obs, a_rl, mem)
    np.testing.assert_allclose(np.asarray(a), np.asarray(one[0]), atol=2e-3)
    np.testing.assert_array_equal(np.asarray(info["exact"]), np.asarray(one[2]["exact"]))


def test_gated_config_errors_name_the_key():
    with pytest.raises(config.ConfigError, match="filter.gate_share"):
        config.load_dict({}, ["filter.solver=gated", "filter.gate_share=0"])
    with pytest.raises(config.ConfigError, match="filter.clear_step"):
        config.load_dict({}, ["filter.clear_step=1.5"])
    with pytest.raises(config.ConfigError, match="filter.screen"):
        config.load_dict({}, ["filter.solver=gated", "filter.iterations=3"])
    assert config.load_dict({}, ["filter.solver=gated", "filter.iterations=6"])["filter"].solver == "gated"


def test_gated_solver_against_ipopt_on_closed_loop_problems():
    """The gated solver on 300 problems recorded in its own closed loop (the stage-2 agent with the paper
    filter, each warm start its own shifted solution; the recording script is in git history),
    solved as one batch so that its exact lane is compacted as in training. The drawn instances above
    engage most robots, which overflows its slots by design; this is the distribution it is built for."""
    import os

    from jaxform.safety import solve_batch
    from jaxform.safety.nmpc import engaged

    d = np.load(os.path.join(os.path.dirname(__file__), "data", "closed_loop_problems.npz"))
    x0, pts, a_rl, warm = (jnp.asarray(d[k]) for k in ("x0", "points", "a_rl", "warm"))
    assert str(d["solver"]) == "gated:6" and x0.shape == (300, 3) and warm.shape == (300, 20, 2)
    fp = FilterParams(solver="gated", iterations=6)
    a, j, _, lanes = jax.jit(lambda *v: solve_batch(*v, fp))(x0, a_rl, pts, warm)
    eng = np.asarray(jax.vmap(lambda x, z: engaged(x, z, fp))(x0, pts))
    assert 0 < eng.sum() < 0.2 * eng.size and np.array_equal(np.asarray(lanes["exact"]), eng)  # no overflow
    ref = IpoptFilter(fp)
    out = [ref.compare(np.asarray(x0[i]), np.asarray(a_rl[i]), np.asarray(pts[i]), np.asarray(a[i]), float(j[i]))
           for i in range(300)]
    gaps = np.array([c.gap for c in out])
    assert np.median(gaps) <= 1e-4
    assert np.percentile(gaps, 95) <= 1e-2
    assert np.mean([c.agree for c in out]) >= 0.9
    # The few engaged problems (24) are where the filter acts: there the exact lane must hold too (the
    # clear lane alone scores a median of 5e-3 and 46% above 1e-2 on them).
    assert np.median(gaps[eng]) <= 1e-4 and np.mean(gaps[eng] > 1e-2) <= 0.1


def test_ipopt_with_the_penalty_box_solves_the_jax_filters_own_problem():
    """Near the state box the hard-constraint reference and the JAX filter's exterior penalty are two
    problems; with box="penalty" IPOPT's cost is nmpc.cost, evaluated at IPOPT's controls."""
    x0 = np.array([4.62, 1.0, 0.0])  # facing the x box 3 cm away, asked for full speed
    a_rl, pts = np.array([0.75, 0.0]), np.array([[3.5, 1.5], [3.5, 0.2], [4.5, -1.0]])
    u_pen, j_pen, ok = IpoptFilter(P, box="penalty").solve(x0, a_rl, pts)
    assert ok
    with jax.enable_x64(True):
        j_jax = float(cost(jnp.asarray(u_pen, jnp.float64), jnp.asarray(x0), jnp.asarray(a_rl), jnp.asarray(pts), P))
    assert j_jax == pytest.approx(j_pen, rel=1e-8)
    u_con, j_con, ok = IpoptFilter(P).solve(x0, a_rl, pts)
    assert ok and abs(j_con - j_pen) > 1e-3  # the box is active: the two problems differ
    with pytest.raises(ValueError, match="box"):
        IpoptFilter(P, box="soft")


def test_the_time_shift_polish_moves_the_switch_from_turning_to_driving():
    """A robot drawn from the benchmark's closed loop, neighbours 0.4 m and 0.23 m away: turn in place,
    then drive off. Without the polish the exact solver drives off one step from IPOPT's switching step
    and costs 2% more; with it, it matches IPOPT (the same problem: box="penalty")."""
    x0, a_rl = np.array([2.82, -2.59, -2.07]), np.array([0.0, -0.75])
    pts = np.array([[2.77, -2.2], [2.87, -2.81], [5.0, -2.65]])
    ref = IpoptFilter(P, box="penalty")
    gaps = {}
    for polish in (0, 2):
        fp = FilterParams(solver="exact", iterations=6, polish=polish)
        a, j, _ = jax.jit(lambda *v, fp=fp: solve(*v, fp))(*(jnp.asarray(v, jnp.float32) for v in (x0, a_rl, pts)),
                                                           jnp.zeros((20, 2)))
        gaps[polish] = ref.compare(x0, a_rl, pts, np.asarray(a), float(j)).gap
    assert gaps[0] > 1e-2
    assert gaps[2] < 1e-3
