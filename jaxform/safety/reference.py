"""The exact reference: the same NMPC in casadi, multiple shooting, solved by IPOPT.

Slow (milliseconds per solve) and host-side; it exists to test the JAX filter against.
The state box is a hard constraint by default; `box="penalty"` gives the JAX filter's own exterior
penalty instead, the same problem exactly (the solver benchmarks compare on it: with the box active the
two problems have different solutions, and a gap there is the model's, not the solver's).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import casadi as ca
import numpy as np

from .params import FilterParams


class Comparison(NamedTuple):
    gap: float  # (J_jax - J_best) / max(|J_best|, 1e-3), J_best the better of the two IPOPT starts
    agree: bool  # the first actions agree within 2% of each control's range
    ok: bool  # at least one IPOPT start converged
    cold_s: float  # seconds of the cold IPOPT solve


class IpoptFilter:
    def __init__(self, p: FilterParams, tol: float = 1e-10, box: str = "constraint"):
        if box not in ("constraint", "penalty"):
            raise ValueError(f"box: must be constraint or penalty, got {box!r}")
        t = p.horizon
        opti = ca.Opti()
        x = opti.variable(3, t + 1)
        u = opti.variable(2, t)
        x0 = opti.parameter(3)
        a_rl = opti.parameter(2)
        pts = opti.parameter(2, 3)
        j = p.r0[0] * (a_rl[0] - u[0, 0]) ** 2 + p.r0[1] * (a_rl[1] - u[1, 0]) ** 2
        for k in range(1, t):
            j += p.r[0] * u[0, k] ** 2 + p.r[1] * u[1, k] ** 2
        for k in range(t + 1):
            for m in range(3):
                d = ca.sqrt((x[0, k] - pts[0, m]) ** 2 + (x[1, k] - pts[1, m]) ** 2 + 1e-12)
                j += p.d * ca.exp(-2.0 * p.exp_scale * d)
        if box == "penalty":  # nmpc.cost_and_curvature's box_weight * sum relu(|p| - state_box)^2
            for k in range(1, t + 1):
                for c in range(2):
                    j += p.box_weight * ca.fmax(ca.fabs(x[c, k]) - p.state_box, 0) ** 2
        opti.minimize(j)
        opti.subject_to(x[:, 0] == x0)
        for k in range(t):
            opti.subject_to(x[0, k + 1] == x[0, k] + u[0, k] * ca.cos(x[2, k]) * p.dt)
            opti.subject_to(x[1, k + 1] == x[1, k] + u[0, k] * ca.sin(x[2, k]) * p.dt)
            opti.subject_to(x[2, k + 1] == x[2, k] + u[1, k] * p.dt)
        opti.subject_to(opti.bounded(p.v_min, u[0, :], p.v_max))
        opti.subject_to(opti.bounded(-p.w_max, u[1, :], p.w_max))
        if box == "constraint":
            opti.subject_to(opti.bounded(-p.state_box, x[0:2, 1:], p.state_box))
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": tol, "max_iter": 500,
                                                      "sb": "yes"})
        self.opti, self.x, self.u, self.x0, self.a_rl, self.pts, self.j = opti, x, u, x0, a_rl, pts, j
        self.p = p

    def solve(self, x0, a_rl, points, warm_u=None):
        """points (3, 2), held fixed over the horizon. Returns (controls (T, 2), cost, success)."""
        o = self.opti
        points = np.asarray(points, float)
        o.set_value(self.x0, np.asarray(x0, float))
        o.set_value(self.a_rl, np.asarray(a_rl, float))
        o.set_value(self.pts, points.T)
        t = self.p.horizon
        wu = np.zeros((t, 2)) if warm_u is None else np.asarray(warm_u, float)
        o.set_initial(self.u, wu.T)
        # Initial states consistent with the initial controls.
        xs = [np.asarray(x0, float)]
        for k in range(t):
            th = xs[-1][2]
            xs.append(xs[-1] + self.p.dt * np.array([wu[k, 0] * np.cos(th), wu[k, 0] * np.sin(th), wu[k, 1]]))
        o.set_initial(self.x, np.stack(xs, 1))
        try:
            sol = o.solve()
            return np.asarray(sol.value(self.u)).T.reshape(t, 2), float(sol.value(self.j)), True
        except RuntimeError:
            dbg = o.debug
            return np.asarray(dbg.value(self.u)).T.reshape(t, 2), float(dbg.value(self.j)), False

    def compare(self, x0, a_rl, points, a, j, cold=None) -> Comparison:
        """A JAX solution (controls a (T, 2), cost j) against the better of a cold IPOPT start and one
        from a: the problem has local minima, so either may find the better one. `cold`: a cold
        solve's (u, j, ok, seconds) kept from an earlier call on the same problem."""
        if cold is None:
            t0 = time.perf_counter()
            cold = self.solve(x0, a_rl, points) + (time.perf_counter() - t0,)
        u1, j1, ok1, cold_s = cold
        u2, j2, ok2 = self.solve(x0, a_rl, points, warm_u=np.asarray(a))
        j_best, u_best = (j1, u1) if (ok1 and (j1 <= j2 or not ok2)) else (j2, u2)
        span = np.array([self.p.v_max - self.p.v_min, 2.0 * self.p.w_max])
        agree = bool(np.all(np.abs(np.asarray(a)[0] - u_best[0]) <= 0.02 * span))
        return Comparison((float(j) - j_best) / max(abs(j_best), 1e-3), agree, ok1 or ok2, cold_s)
