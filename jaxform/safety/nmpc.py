"""The per-robot NMPC safety filter as a fixed-iteration projected-gradient solver (paper eq. mpc).

    min_a  |a_RL - a_0|^2_R0 + sum_{k=1}^{T-1} |a_k|^2_R
           + sum_{k=0}^{T} D [e^(-10 d_n1,k)^2 + e^(-10 d_n2,k)^2 + e^(-10 d_obs,k)^2]
    s.t.   x_{k+1} = f(x_k, a_k) (unicycle),  a_k in A (box),  x_k, y_k in [-4.65, 4.65]

Single shooting over the control sequence a (T, 2); the state box is an exterior quadratic
penalty (box_weight * sum relu(|p| - 4.65)^2). The neighbours and the nearest obstacle point are
held fixed over the horizon. K Nesterov steps, each a gradient step scaled by a diagonal
Gauss-Newton preconditioner and projected onto the control box. Warm start: the previous
solution shifted by one. Everything is static-shaped, so it vmaps over robots and envs.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from ..env.geometry import dot2, wrap_angle
from .params import FilterParams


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
    """(T+1,) sum over points (P, 2) of D e^(-2 * 10 d): the paper's ||1 / e^(10 d)||^2_D."""
    total = 0.0
    for j in range(points.shape[0]):
        gap = pos - points[j]
        d = jnp.sqrt(dot2(gap, gap) + 1e-12)
        total = total + p.d * jnp.exp(-2.0 * p.exp_scale * d)
    return total


def cost(a, x0, a_rl, points, p: FilterParams) -> jax.Array:
    """The NMPC objective for controls a (T, 2); points (3, 2) = two neighbours, nearest obstacle."""
    r0 = jnp.asarray(p.r0)
    r = jnp.asarray(p.r)
    xs = rollout(x0, a, p.dt)
    dev = a_rl - a[0]
    j = dot2(dev * r0, dev)
    j = j + jnp.sum(a[1:] ** 2 * r)
    j = j + jnp.sum(_closeness(xs[:, :2], points, p))
    over = jnp.maximum(jnp.abs(xs[1:, :2]) - p.state_box, 0.0)
    return j + p.box_weight * jnp.sum(over ** 2)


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


def preconditioner(a, x0, points, p: FilterParams) -> jax.Array:
    """(T, 2) diagonal Gauss-Newton curvature of the filter's cost at the start iterate.

    Each closeness term has curvature (20)^2 D e^(-20 d) in d; the box penalty adds 2 box_weight
    where it is active.
    """
    xs = rollout(x0, a, p.dt)
    c2 = (2.0 * p.exp_scale) ** 2
    h = c2 * _closeness(xs[:, :2], points, p)  # (T+1,) curvature at each predicted state
    near_box = (jnp.abs(xs[:, 0]) > p.state_box - 0.1) | (jnp.abs(xs[:, 1]) > p.state_box - 0.1)
    h = h + 2.0 * p.box_weight * near_box
    reg = jnp.broadcast_to(2.0 * jnp.asarray(p.r), a.shape).at[0].add(2.0 * jnp.asarray(p.r0))
    return gauss_newton_diagonal(a, h, reg, p.dt)


def projected_nesterov(grad, a0, scale, lo, hi, iterations: int):
    """`iterations` Nesterov steps a <- clip(y - scale * grad(y), lo, hi) from a0 (T, 2)."""
    def body(carry, i):
        a, a_prev = carry
        y = a + (i / (i + 3.0)) * (a - a_prev)  # Nesterov extrapolation
        return (jnp.clip(y - scale * grad(y), lo, hi), a), None

    (a, _), _ = jax.lax.scan(body, (a0, a0), jnp.arange(iterations, dtype=a0.dtype))
    return a


def solve(x0, a_rl, points, warm, p: FilterParams):
    """K projected Nesterov steps from `warm` (T, 2). Returns (a (T, 2), cost, residual)."""
    lo, hi = _bounds(p)
    a0 = jnp.clip(warm, lo, hi)
    scale = p.step / preconditioner(a0, x0, points, p)
    a = projected_nesterov(lambda y: jax.grad(cost)(y, x0, a_rl, points, p), a0, scale, lo, hi, p.iterations)
    # One value-and-gradient at the end (a separate forward-only cost is slower on CPU than both).
    j, g = jax.value_and_grad(cost)(a, x0, a_rl, points, p)
    # Projected-gradient residual: zero exactly at a KKT point of the box-constrained problem.
    residual = jnp.max(jnp.abs(a - jnp.clip(a - g, lo, hi)))
    return a, j, residual


def shift(a: jax.Array) -> jax.Array:
    """Warm start for the next step: drop the applied control, repeat the last one."""
    return jnp.concatenate([a[1:], a[-1:]], 0)


def nmpc_filter(p: FilterParams, robot_state, neighbours, obstacle_point, a_rl, warm):
    """One robot's safety filter. robot_state (3,), neighbours (2, 2), obstacle_point (2,), a_rl (2,),
    warm (T, 2) -> (a_safe (2,), warm (T, 2), info)."""
    chex.assert_shape(robot_state, (3,))
    chex.assert_shape(neighbours, (2, 2))
    chex.assert_shape(obstacle_point, (2,))
    chex.assert_shape(a_rl, (2,))
    chex.assert_shape(warm, (p.horizon, 2))
    points = jnp.concatenate([neighbours, obstacle_point[None]], 0)
    a, j, residual = solve(robot_state, a_rl, points, warm, p)
    if p.starts == 2:
        # The problem has local minima (stop now vs. keep moving away); a second start from a_RL
        # held over the horizon finds the moving one, at twice the cost.
        a2, j2, r2 = solve(robot_state, a_rl, points, jnp.broadcast_to(a_rl, warm.shape), p)
        better = j2 < j
        a, j, residual = jnp.where(better, a2, a), jnp.minimum(j, j2), jnp.where(better, r2, residual)
    a_safe = a[0]
    delta = jnp.abs(a_safe - a_rl)
    info = {"changed": jnp.max(delta) > p.changed_tol, "delta": delta, "cost": j, "residual": residual,
            "horizon": rollout(robot_state, a, p.dt)[:, :2]}
    return a_safe, shift(a), info
