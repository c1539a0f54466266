"""The per-robot NMPC safety filter as a fixed-iteration projected-gradient solver (paper eq. mpc).

    min_a  |a_RL - a_0|^2_R0 + sum_{k=1}^{T-1} |a_k|^2_R
           + sum_{k=0}^{T} D [e^(-10 d_n1,k)^2 + e^(-10 d_n2,k)^2 + e^(-10 d_obs,k)^2]
    s.t.   x_{k+1} = f(x_k, a_k) (unicycle),  a_k in A (box),  x_k, y_k in [-4.65, 4.65]

Single shooting over the control sequence a (T, 2); the state box is an exterior quadratic
penalty (box_weight * sum relu(|p| - 4.65)^2). The neighbours and the nearest obstacle point are
held fixed over the horizon, as in the paper (points (P, 2)).
Warm start: the previous solution shifted by one. Three solvers (`filter.solver`), all
fixed-iteration and static-shaped, so they jit and vmap over robots and envs:
- fast: K Nesterov steps, each a gradient step scaled by a diagonal Gauss-Newton preconditioner and
  projected onto the control box;
- exact: escape starts (the problem has a spurious "stop" KKT point), safeguarded Nesterov steps, a
  projected Newton-CG polish and a time-shift polish of the switch from turning to driving. It matches
  IPOPT in the tail too, at ~2x the cost (docs/safety.md);
- gated: the exact solver for the robots with a point within `gate` m, compacted into a fixed share of
  each group of robots (`solve_batch`), and a few full fast steps for the rest, which are nearly
  quadratic problems. Exact quality where the filter acts, at a fraction of its cost.
"""

from __future__ import annotations

import math

import chex
import jax
import jax.numpy as jnp

from ..env.geometry import dot2, wrap_angle
from .params import MIN_GATE_SLOTS, N_ESCAPE_STARTS, FilterParams


def rollout(x0: jax.Array, a: jax.Array, dt: float) -> jax.Array:
    """(T+1, 3) predicted states from x0 (3,) under controls a (T, 2)."""
    # theta_k is a prefix sum of w; positions are prefix sums of v cos/sin(theta): no scan needed.
    th = x0[2] + jnp.concatenate([jnp.zeros(1), jnp.cumsum(a[:, 1]) * dt])  # (T+1,)
    dx = a[:, 0] * jnp.cos(th[:-1]) * dt
    dy = a[:, 0] * jnp.sin(th[:-1]) * dt
    x = x0[0] + jnp.concatenate([jnp.zeros(1), jnp.cumsum(dx)])
    y = x0[1] + jnp.concatenate([jnp.zeros(1), jnp.cumsum(dy)])
    return jnp.stack([x, y, wrap_angle(th)], -1)


def _closeness(pos, points, p: FilterParams):
    """(T+1,) sum over points (P, 2), held fixed, of D e^(-2 * 10 d): the paper's ||1 / e^(10 d)||^2_D."""
    total = 0.0
    for j in range(points.shape[0]):
        gap = pos - points[j]
        d = jnp.sqrt(dot2(gap, gap) + 1e-12)
        total = total + p.d * jnp.exp(-2.0 * p.exp_scale * d)
    return total


def cost_and_curvature(a, x0, a_rl, points, p: FilterParams):
    """The NMPC objective for controls a (T, 2), and the Gauss-Newton curvature (T+1,) of its state
    terms at each predicted position. The preconditioner needs the curvature and the forward pass has
    it anyway: jax.grad(..., has_aux=True) returns it for free.

    Each closeness term has curvature (20)^2 D e^(-20 d) in d; the box penalty adds 2 box_weight
    where it is active.
    """
    xs = rollout(x0, a, p.dt)
    dev = a_rl - a[0]
    close = _closeness(xs[:, :2], points, p)  # (T+1,)
    over = jnp.maximum(jnp.abs(xs[1:, :2]) - p.state_box, 0.0)
    j = dot2(dev * jnp.asarray(p.r0), dev) + jnp.sum(a[1:] ** 2 * jnp.asarray(p.r)) + jnp.sum(close)
    j = j + p.box_weight * jnp.sum(over ** 2)
    near_box = (jnp.abs(xs[:, 0]) > p.state_box - 0.1) | (jnp.abs(xs[:, 1]) > p.state_box - 0.1)
    h = (2.0 * p.exp_scale) ** 2 * close + 2.0 * p.box_weight * near_box
    return j, jax.lax.stop_gradient(h)


def cost(a, x0, a_rl, points, p: FilterParams) -> jax.Array:
    """The NMPC objective for controls a (T, 2); points (3, 2) = two neighbours, nearest obstacle."""
    return cost_and_curvature(a, x0, a_rl, points, p)[0]


def cost_value(a, x0, a_rl, points, p: FilterParams) -> jax.Array:
    """`cost` for ranking starts and line searches, never differentiated: the same sum taken as a
    dot product, since XLA's CPU reduction fusions do not vectorise the exp inside them (several times
    faster batched; its gradient is slower, so `cost` keeps the plain sums)."""
    xs = rollout(x0, a, p.dt)
    dev = a_rl - a[0]
    over = jnp.maximum(jnp.abs(xs[1:, :2]) - p.state_box, 0.0)
    terms = jnp.concatenate([_closeness(xs[:, :2], points, p), p.box_weight * (over * over).reshape(-1),
                             (a[1:] * a[1:] * jnp.asarray(p.r)).reshape(-1)])
    return dot2(dev * jnp.asarray(p.r0), dev) + terms @ jnp.ones_like(terms)


def _bounds(p: FilterParams):
    return jnp.array([p.v_min, -p.w_max]), jnp.array([p.v_max, p.w_max])


def gauss_newton_diagonal(a, h, reg, dt: float) -> jax.Array:
    """(T, 2) diagonal Gauss-Newton curvature for controls a (T, 2) of a unicycle rollout whose
    predicted positions k = 0..T carry curvature h (T+1,); reg (T, 2) is the controls' own.

    Control k moves every later position: by dt per unit v, and by about v dt^2 (j - k) per unit
    w at step j. Summing h over j > k gives the diagonal. Shared by the filter and the DMPC baseline.
    """
    t = a.shape[0]
    # Sums over later states j > k as reverse prefix sums: under vmap a (T, T+1) matmul is an
    # unfused batched dot_general on CPU. sum_{j>k} (j - k)^2 h_j = S2 - 2k S1 + k^2 S0.
    j = jnp.arange(t + 1, dtype=a.dtype)
    later = lambda x: jnp.cumsum(x[::-1])[::-1][1:]  # noqa: E731  (T,) sums over j > k
    s0, s1, s2 = later(h), later(j * h), later(j * j * h)
    k = jnp.arange(t, dtype=a.dtype)
    hv = s0 * dt ** 2
    lever = jnp.maximum(a[:, 0], 0.1) * dt * dt
    hw = lever ** 2 * (s2 - 2.0 * k * s1 + k * k * s0)
    return reg + jnp.stack([hv, hw], -1) + 1e-6


def _reg_curvature(a, p: FilterParams) -> jax.Array:
    return jnp.broadcast_to(2.0 * jnp.asarray(p.r), a.shape).at[0].add(2.0 * jnp.asarray(p.r0))


def preconditioner(a, x0, points, p: FilterParams) -> jax.Array:
    """(T, 2) diagonal Gauss-Newton curvature of the filter's cost at controls a."""
    h = cost_and_curvature(a, x0, jnp.zeros(2, a.dtype), points, p)[1]
    return gauss_newton_diagonal(a, h, _reg_curvature(a, p), p.dt)


def projected_nesterov(grad, a0, scale, lo, hi, iterations: int):
    """`iterations` Nesterov steps a <- clip(y - scale * grad(y), lo, hi) from a0 (T, 2)."""
    def body(carry, i):
        a, a_prev = carry
        y = a + (i / (i + 3.0)) * (a - a_prev)  # Nesterov extrapolation
        return (jnp.clip(y - scale * grad(y), lo, hi), a), None

    (a, _), _ = jax.lax.scan(body, (a0, a0), jnp.arange(iterations, dtype=a0.dtype))
    return a


def escape_starts(warm, a_rl, x0, points, p: FilterParams) -> jax.Array:
    """(C, T, 2) starts: the warm start, a_RL held, stop, and escape manoeuvres, each with a_0 = a_RL.

    A stopped robot (v = 0 after a_0) is a KKT point of the box-constrained problem: facing a close
    point, the gradient pushes v below 0, and with v = 0 the positions do not depend on w. The better
    solution turns away first and then drives off, which first-order steps from "stop" never find. The
    escapes turn away from the nearest point: drive off straight or at decaying speed while turning
    w_max for 1, 2, 3 or 5 steps, and turn in place for 2-10 steps before driving off. (Both turn
    directions, 22 starts, gave the same p95 gap on 600 instances, 8.6e-3 against 8.5e-3.)
    """
    t = p.horizon
    k = jnp.arange(t, dtype=warm.dtype)[:, None]  # (T, 1)
    gap = points - x0[:2]  # (P, 2)
    nearest = gap[jnp.argmin(jnp.sum(gap * gap, -1))]
    left = jnp.cos(x0[2]) * nearest[1] - jnp.sin(x0[2]) * nearest[0] > 0  # the nearest point is on the left
    w = jnp.where(left, -p.w_max, p.w_max)
    # Drive off after step m at decaying speed: later speed costs R, far points cost nothing.
    drive = lambda m: jnp.where(k > m, p.v_max * 0.85 ** jnp.maximum(k - m - 1.0, 0.0), 0.0)  # noqa: E731
    turn = lambda m, w: jnp.where((k >= 1) & (k <= m), w, 0.0)  # noqa: E731
    out = [warm, jnp.broadcast_to(a_rl, warm.shape), jnp.zeros_like(warm), jnp.concatenate([drive(0), 0.0 * k], 1)]
    out += [jnp.concatenate([drive(0), turn(m, w)], 1) for m in (1, 2, 3, 5)]  # while turning
    out += [jnp.concatenate([drive(m), turn(m, w)], 1) for m in (2, 4, 6, 8, 10)]  # after turning in place
    lo, hi = _bounds(p)
    starts = jnp.clip(jnp.stack(out), lo, hi)  # (C, T, 2)
    assert starts.shape[0] == N_ESCAPE_STARTS
    return starts.at[:, 0].set(jnp.clip(a_rl, lo, hi))


def iterate(a0, x0, a_rl, points, p: FilterParams, iterations: int) -> jax.Array:
    """`iterations` safeguarded projected Nesterov steps from a0 (T, 2).

    Safeguards, each because plain steps diverged on warm starts: the preconditioner is recomputed at
    every extrapolated point (far from every point the curvature is only 2R, so a step sized at the start
    is huge once the trajectory nears one); each step is clipped to `max_step` per control; and the
    momentum restarts whenever a step goes uphill (O'Donoghue and Candes' gradient restart).
    """
    lo, hi = _bounds(p)
    reg = _reg_curvature(a0, p)
    grad = jax.grad(cost_and_curvature, has_aux=True)

    def body(carry, _):
        a, a_prev, t = carry
        y = a + (t / (t + 3.0)) * (a - a_prev)
        g, h = grad(y, x0, a_rl, points, p)
        step = jnp.clip(p.step * g / gauss_newton_diagonal(y, h, reg, p.dt), -p.max_step, p.max_step)
        a_new = jnp.clip(y - step, lo, hi)
        uphill = jnp.sum(g * (a_new - a)) > 0
        return (a_new, jnp.where(uphill, a_new, a), jnp.where(uphill, 0.0, t + 1.0)), None

    (a, _, _), _ = jax.lax.scan(body, (a0, a0, jnp.zeros((), a0.dtype)), None, length=iterations)
    return a


def newton_cg(a, x0, a_rl, points, p: FilterParams) -> jax.Array:
    """`p.newton` projected Newton steps from a (T, 2), each solved by `p.cg_iterations` of CG.

    The first-order steps find the basin but converge slowly along its flat directions (later
    controls cost only R = 0.001); a few Newton steps finish it. Matrix-free: Hessian-vector products
    by forward-over-reverse autodiff (dense 40 x 40 factorisations are very slow batched on CPU).
    Controls at a bound whose gradient points outward are held (Bertsekas' projected Newton); CG stops
    at negative curvature; the step length is the best of a few, kept only if the cost goes down.
    """
    lo, hi = _bounds(p)
    grad = jax.grad(cost)

    def newton_step(a, _):
        g = grad(a, x0, a_rl, points, p)
        free = ~(((a <= lo) & (g > 0)) | ((a >= hi) & (g < 0)))  # (T, 2)
        hvp = lambda v: jnp.where(free, jax.jvp(lambda z: grad(z, x0, a_rl, points, p), (a,),  # noqa: E731
                                                (jnp.where(free, v, 0.0),))[1], 0.0)
        b = -jnp.where(free, g, 0.0)

        def cg(carry, _):
            d, r, q, done = carry
            hq = hvp(q)
            curv = jnp.sum(q * hq)
            stop = done | (curv <= 1e-12 * jnp.sum(q * q))  # negative curvature (or converged): stop here
            rr = jnp.sum(r * r)
            alpha = rr / jnp.where(stop, 1.0, curv)
            r_new = r - alpha * hq
            q_new = r_new + jnp.sum(r_new * r_new) / jnp.maximum(rr, 1e-30) * q
            return (jnp.where(stop, d, d + alpha * q), jnp.where(stop, r, r_new), jnp.where(stop, q, q_new), stop), None

        (d, _, _, _), _ = jax.lax.scan(cg, (jnp.zeros_like(a), b, b, jnp.array(False)), None, length=p.cg_iterations)
        d = jnp.where(jnp.any(d != 0), d, b)  # negative curvature at the first CG step: steepest descent
        # Length 0 first: on ties argmin keeps a, so a step is taken only if the cost goes down.
        trial = jnp.clip(a + jnp.array([0.0, 1.0, 0.5, 0.25, 0.1, 0.03])[:, None, None] * d, lo, hi)  # (6, T, 2)
        return trial[jnp.argmin(jax.vmap(lambda z: cost_value(z, x0, a_rl, points, p))(trial))], None

    a, _ = jax.lax.scan(newton_step, a, None, length=p.newton)
    return a


def pick(spec: str, one_hot: jax.Array, x: jax.Array) -> jax.Array:
    """Select rows of x by a one-hot contraction, exactly: at full precision, since a GPU's default
    float32 matmul (TF32) would round the selected values to ~1e-3."""
    return jnp.einsum(spec, one_hot, x, precision=jax.lax.Precision.HIGHEST)


def cheapest(j: jax.Array, m: int) -> jax.Array:
    """(m, C) one-hot rows picking the m smallest of j (C,), ties to the lower index. Built from
    comparisons rather than top_k and a gather: under a batch-sharded jit on CPU those were partitioned
    with an all-gather that deadlocked."""
    c = j.shape[0]
    i = jnp.arange(c)
    # before[c, k]: start k ranks ahead of start c (cheaper, or as cheap with a lower index)
    before = (j[None, :] < j[:, None]) | ((j[None, :] == j[:, None]) & (i[None, :] < i[:, None]))  # (C, C)
    rank = jnp.sum(before, 1)  # (C,) a permutation of 0..C-1
    return (rank[None, :] == jnp.arange(m)[:, None]).astype(j.dtype)


def screened_starts(warm, a_rl, x0, points, p: FilterParams) -> jax.Array:
    """(screened, T, 2): the `p.screened` escape starts that are cheapest as they are, cheapest first.
    Screening costs ~1.2 us per start-step, so only these few get the screening steps."""
    starts = escape_starts(warm, a_rl, x0, points, p)  # (C, T, 2)
    m = p.screened
    if m >= starts.shape[0]:
        return starts
    j = jax.vmap(lambda a: cost_value(a, x0, a_rl, points, p))(starts)
    return pick("mc,ctk->mtk", cheapest(j, m), starts)


def shift_polish(a, x0, a_rl, points, p: FilterParams) -> jax.Array:
    """The cheapest of a (T, 2) and its tail moved one step later and one step earlier, each given
    `p.polish` safeguarded steps. A turn-in-place-then-drive solution's switching step is a choice
    among local minima that first-order and projected Newton steps cannot move (v sits at its bound up
    to it); IPOPT's better solution was that manoeuvre one step shifted (docs/safety.md)."""
    tail = a[1:]
    later = jnp.concatenate([a[:1], tail[:1], tail[:-1]])
    earlier = jnp.concatenate([a[:1], tail[1:], tail[-1:]])
    cands = jax.vmap(lambda c: iterate(c, x0, a_rl, points, p, p.polish))(jnp.stack([later, earlier]))
    every = jnp.concatenate([a[None], cands])  # (3, T, 2)
    j = jax.vmap(lambda c: cost_value(c, x0, a_rl, points, p))(every)
    return pick("c,ctk->tk", cheapest(j, 1)[0], every)


def solve(x0, a_rl, points, warm, p: FilterParams):
    """Solve one robot's NMPC from `warm` (T, 2). Returns (a (T, 2), cost, residual).

    `p.solver`:
    - "fast": K projected Nesterov steps from the warm start, preconditioned at the start iterate.
      What every training in docs/ used; converges in the median, not in the tail (docs/safety.md).
    - "exact": the `screened` cheapest escape starts get `screen` safeguarded steps each, the best
      `starts` of them the remaining K - screen, the best of those `newton` projected Newton-CG steps,
      then `shift_polish` (`polish` steps; 0: none). Matches IPOPT.
    """
    if p.solver == "gated":  # one robot: its own exact slot
        return jax.tree.map(lambda v: v[0], solve_batch(x0[None], a_rl[None], points[None], warm[None], p)[:3])
    lo, hi = _bounds(p)
    warm = jnp.clip(warm, lo, hi)
    if p.solver == "fast":
        scale = p.step / preconditioner(warm, x0, points, p)
        a = projected_nesterov(lambda y: jax.grad(cost)(y, x0, a_rl, points, p), warm, scale, lo, hi, p.iterations)
    else:
        starts = screened_starts(warm, a_rl, x0, points, p)  # (screened, T, 2)
        if p.screen:
            starts = jax.vmap(lambda a: iterate(a, x0, a_rl, points, p, p.screen))(starts)
        j0 = jax.vmap(lambda a: cost_value(a, x0, a_rl, points, p))(starts)  # (screened,)
        if p.starts == 1:
            a = iterate(starts[jnp.argmin(j0)], x0, a_rl, points, p, p.iterations - p.screen)
        else:
            best = pick("mc,ctk->mtk", cheapest(j0, p.starts), starts)  # (starts, T, 2)
            a = jax.vmap(lambda a: iterate(a, x0, a_rl, points, p, p.iterations - p.screen))(best)
            a = a[jnp.argmin(jax.vmap(lambda s: cost_value(s, x0, a_rl, points, p))(a))]
        a = newton_cg(a, x0, a_rl, points, p)
        if p.polish:
            a = shift_polish(a, x0, a_rl, points, p)
    j, g = jax.value_and_grad(cost)(a, x0, a_rl, points, p)
    # Projected-gradient residual: zero exactly at a KKT point of the box-constrained problem.
    residual = jnp.max(jnp.abs(a - jnp.clip(a - g, lo, hi)))
    return a, j, residual


def exact_lane(p: FilterParams) -> FilterParams:
    """The gated solver's settings for its engaged robots."""
    return p.replace(solver="exact")


def clear_lane(p: FilterParams) -> FilterParams:
    """The gated solver's settings for its clear robots."""
    return p.replace(solver="fast", iterations=p.clear_iterations, step=p.clear_step)


def engaged(x0: jax.Array, points: jax.Array, p: FilterParams) -> jax.Array:
    """() bool: some point (P, 2) is within `p.gate` of the robot at x0 (3,)."""
    gap = points - x0[:2]  # (P, 2)
    return jnp.min(jnp.sum(gap * gap, -1)) < p.gate ** 2


def gate_slots(m: int, p: FilterParams):
    """(group size S, exact slots per group C) for a batch of m robots: C = gate_share x S, but at
    least MIN_GATE_SLOTS, so that one environment of up to 8 robots (evaluation) never overflows."""
    s = min(p.gate_group, m)
    return s, min(s, max(MIN_GATE_SLOTS, math.ceil(p.gate_share * s - 1e-9)))


def solve_batch(x0, a_rl, points, warm, p: FilterParams):
    """`solve` for m robots: x0 (m, 3), a_rl (m, 2), points (m, P, 2), warm (m, T, 2) ->
    (a (m, T, 2), cost (m,), residual (m,), lanes), lanes = {"exact", "overflow"} (m,) bool.

    fast and exact: `solve` vmapped. gated: every robot gets the clear lane's fast solve; within each
    group of S robots the engaged ones, in order, take the C exact slots, and their exact solution
    replaces the fast one. An engaged robot past the C-th keeps its fast solution and is flagged
    "overflow". Robots are moved in and out of the slots by one-hot contractions rather than gathers
    and scatters: they stay batch-parallel under a sharded jit (cf. `cheapest`).
    """
    m = x0.shape[0]
    if p.solver != "gated":
        a, j, res = jax.vmap(lambda x, ar, q, w: solve(x, ar, q, w, p))(x0, a_rl, points, warm)
        none = jnp.zeros((m,), bool)
        return a, j, res, {"exact": none | (p.solver == "exact"), "overflow": none}
    fast = jax.vmap(lambda x, ar, q, w: solve(x, ar, q, w, clear_lane(p)))(x0, a_rl, points, warm)
    eng = jax.vmap(lambda x, q: engaged(x, q, p))(x0, points)  # (m,)
    s, c = gate_slots(m, p)
    g = -(-m // s)
    pad = lambda v: jnp.concatenate([v, jnp.repeat(v[-1:], g * s - m, 0)]).reshape((g, s) + v.shape[1:])  # noqa: E731
    eng_g = pad(eng) & (jnp.arange(g * s) < m).reshape(g, s)  # (G, S) padding never engaged
    rank = jnp.cumsum(eng_g, 1) - 1  # (G, S) the engaged robot's slot
    sel = (eng_g[:, None, :] & (rank[:, None, :] == jnp.arange(c)[None, :, None])).astype(x0.dtype)  # (G, C, S)
    into = lambda v: pick("gcs,gs...->gc...", sel, pad(v))  # noqa: E731  (G, C, ...)
    filled = jnp.sum(sel, -1) > 0  # (G, C)
    lane = exact_lane(p)
    out = jax.vmap(jax.vmap(lambda x, ar, q, w: solve(x, ar, q, w, lane)))(into(x0), into(a_rl), into(points), into(warm))
    # Empty slots solved a dummy problem; zero them so no NaN there can reach the contraction back.
    out = jax.tree.map(lambda v: jnp.where(filled.reshape(filled.shape + (1,) * (v.ndim - 2)), v, 0.0), out)
    back = lambda v: pick("gcs,gc...->gs...", sel, v).reshape((g * s,) + v.shape[2:])[:m]  # noqa: E731
    taken = back(filled.astype(x0.dtype)) > 0  # (m,) engaged and given a slot
    mix = lambda e, f: jnp.where(taken.reshape((m,) + (1,) * (f.ndim - 1)), back(e), f)  # noqa: E731
    a, j, res = (mix(e, f) for e, f in zip(out, fast))
    return a, j, res, {"exact": taken, "overflow": eng & ~taken}


def shift(a: jax.Array) -> jax.Array:
    """Warm start for the next step: drop the applied control, repeat the last one."""
    return jnp.concatenate([a[1:], a[-1:]], 0)


def nmpc_filter_batch(p: FilterParams, robot_state, neighbours, obstacle_point, a_rl, warm):
    """The safety filter for m robots: robot_state (m, 3), neighbours (m, 2, 2), obstacle_point (m, 2),
    a_rl (m, 2), warm (m, T, 2) -> (a_safe (m, 2), warm (m, T, 2), info of (m, ...) arrays)."""
    m = robot_state.shape[0]
    chex.assert_shape(robot_state, (m, 3))
    chex.assert_shape(neighbours, (m, 2, 2))
    chex.assert_shape(obstacle_point, (m, 2))
    chex.assert_shape(a_rl, (m, 2))
    chex.assert_shape(warm, (m, p.horizon, 2))
    points = jnp.concatenate([neighbours, obstacle_point[:, None]], 1)  # (m, 3, 2)
    a, j, residual, lanes = solve_batch(robot_state, a_rl, points, warm, p)
    a_safe = a[:, 0]
    delta = jnp.abs(a_safe - a_rl)
    info = {"changed": jnp.max(delta, -1) > p.changed_tol, "delta": delta, "cost": j, "residual": residual,
            "horizon": jax.vmap(lambda x, u: rollout(x, u, p.dt))(robot_state, a)[:, :, :2], **lanes}
    return a_safe, jax.vmap(shift)(a), info


def nmpc_filter(p: FilterParams, robot_state, neighbours, obstacle_point, a_rl, warm):
    """One robot's safety filter. robot_state (3,), neighbours (2, 2), obstacle_point (2,), a_rl (2,),
    warm (T, 2) -> (a_safe (2,), warm (T, 2), info)."""
    chex.assert_shape(robot_state, (3,))
    one = nmpc_filter_batch(p, robot_state[None], neighbours[None], obstacle_point[None], a_rl[None], warm[None])
    return jax.tree.map(lambda v: v[0], one)
