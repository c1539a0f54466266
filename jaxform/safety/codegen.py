"""The safety filter as C, by casadi's code generation: for a robot without JAX (docs/deploy.md).

`filter_function(p, n_rays)` writes the filter the trainer runs, step for step, as one casadi Function
in float64: nmpc.solve's "fast" solver (the diagonal Gauss-Newton preconditioner at the clipped warm
start, K projected Nesterov steps on the NMPC objective, its gradient by casadi's reverse mode), the
shifted warm start, and certify.certify's check with its two fallbacks. No IPOPT, no iterations that
depend on the data: the C has a fixed cost per solve. `write_c(p, n_rays, out)` writes it as
`jaxform_filter_casadi.c` with a plain C entry point (`jaxform_filter.h`) and a Makefile.

    inputs   x0 (3)  a_rl (2)  points (6: neighbour i-1, neighbour i+1, obstacle point; x, y each)
             warm (2T: row k = v_k, w_k)  ranges (R)
    outputs  a_nmpc (2)  a_safe (2: certified, or a_nmpc in the paper's mode)  warm_next (2T)
             cost  residual  fallback (0 = a_nmpc sent, 1 = half speed, 2 = the turn in place)

tests/test_codegen.py checks the Function against nmpc/certify run in float64 (to 1e-9) and the compiled
C against both.
"""

from __future__ import annotations

import ctypes
import math
import os

import casadi as ca
import numpy as np

from .params import FilterParams


def _wrap(a):
    """numpy's pi - mod(pi - a, 2 pi) (env.geometry.wrap_angle) with C's fmod."""
    m = ca.fmod(math.pi - a, 2.0 * math.pi)
    return math.pi - ca.if_else(m < 0, m + 2.0 * math.pi, m)


def _clip(x, lo, hi):
    return ca.fmin(ca.fmax(x, lo), hi)


def _positions(x0, a, p: FilterParams, t: int):
    """[(x_k, y_k)] k = 0..T under controls a (T, 2): nmpc.rollout."""
    x, y, th = x0[0], x0[1], x0[2]
    out = [(x, y)]
    for k in range(t):
        x, y = x + a[k, 0] * ca.cos(th) * p.dt, y + a[k, 0] * ca.sin(th) * p.dt
        th = th + a[k, 1] * p.dt
        out.append((x, y))
    return out


def _cost_and_curvature(a, x0, a_rl, points, p: FilterParams, t: int):
    """nmpc.cost_and_curvature: the objective and the state terms' curvature h (T+1)."""
    pos = _positions(x0, a, p, t)
    j = p.r0[0] * (a_rl[0] - a[0, 0]) ** 2 + p.r0[1] * (a_rl[1] - a[0, 1]) ** 2
    for k in range(1, t):
        j = j + p.r[0] * a[k, 0] ** 2 + p.r[1] * a[k, 1] ** 2
    h = []
    for k, (x, y) in enumerate(pos):
        close = 0
        for i in range(3):
            d = ca.sqrt((x - points[2 * i]) ** 2 + (y - points[2 * i + 1]) ** 2 + 1e-12)
            close = close + p.d * ca.exp(-2.0 * p.exp_scale * d)
        j = j + close
        if k > 0:
            for c in (x, y):
                j = j + p.box_weight * ca.fmax(ca.fabs(c) - p.state_box, 0.0) ** 2
        near = ca.logic_or(ca.fabs(x) > p.state_box - 0.1, ca.fabs(y) > p.state_box - 0.1)
        h.append((2.0 * p.exp_scale) ** 2 * close + 2.0 * p.box_weight * near)
    return j, h


def _preconditioner(a, h, p: FilterParams, t: int):
    """nmpc.gauss_newton_diagonal with nmpc._reg_curvature: (T, 2)."""
    rows = []
    for k in range(t):
        later = range(k + 1, t + 1)
        hv = sum(h[j] for j in later) * p.dt ** 2
        lever = ca.fmax(a[k, 0], 0.1) * p.dt * p.dt
        hw = lever ** 2 * sum((j - k) ** 2 * h[j] for j in later)
        reg = [2.0 * p.r[0] + (2.0 * p.r0[0] if k == 0 else 0.0), 2.0 * p.r[1] + (2.0 * p.r0[1] if k == 0 else 0.0)]
        rows.append(ca.horzcat(reg[0] + hv + 1e-6, reg[1] + hw + 1e-6))
    return ca.vertcat(*rows)


def _clearance_bound(ranges, v, p: FilterParams, n_rays: int):
    """certify.clearance_bound for one speed v."""
    half = math.pi / n_rays
    reach = p.body_radius / math.sin(half)
    delta = ca.fmax(v, 0.0) * p.dt
    bearing = np.abs(np.pi - np.mod(np.pi - np.arange(n_rays) * 2.0 * half, 2.0 * np.pi))
    cosines = np.cos(np.clip(bearing - half, 0.0, np.pi))
    lowest = None
    for j in range(n_rays):
        r, c = ranges[j], float(cosines[j])
        across = r * math.sin(half)
        cap = ca.if_else(across < p.body_radius,
                         r * math.cos(half) + ca.sqrt(ca.fmax(p.body_radius ** 2 - across ** 2, 0.0)), 0.0)
        b = ca.if_else(r <= p.lidar_min, 0.0, ca.fmax(ca.fmin(r, reach), cap))
        s = ca.fmax(b, delta * c)
        d = ca.sqrt(ca.fmax(s * s - 2.0 * s * delta * c + delta * delta, 0.0))
        lowest = d if lowest is None else ca.fmin(lowest, d)
    return lowest - p.body_radius - p.corner_margin - p.other_speed * p.dt


def _certify(a, ranges, p: FilterParams, n_rays: int):
    """certify.certify: (action (2), fallback index)."""
    best, idx = ranges[0], 0
    for j in range(1, n_rays):  # argmin, ties to the lower index
        idx = ca.if_else(ranges[j] < best, j, idx)
        best = ca.fmin(best, ranges[j])
    turn = _clip(p.escape_gain * _wrap(idx * (2.0 * math.pi / n_rays) + math.pi), -p.w_max, p.w_max)
    ok0 = _clearance_bound(ranges, a[0], p, n_rays) >= p.collision_dist
    ok1 = _clearance_bound(ranges, 0.5 * a[0], p, n_rays) >= p.collision_dist
    v = ca.if_else(ok0, a[0], ca.if_else(ok1, 0.5 * a[0], 0.0))
    w = ca.if_else(ok0, a[1], ca.if_else(ok1, a[1], turn))
    return ca.vertcat(v, w), ca.if_else(ok0, 0, ca.if_else(ok1, 1, 2))


def certify_function(p: FilterParams, n_rays: int) -> ca.Function:
    """certify.certify as a casadi Function (a (2), ranges (R)) -> (a_safe (2), fallback): the C entry
    point `jaxform_certify`, which the deployed evasion's action goes through (deploy_filter.py)."""
    ranges, a0 = ca.SX.sym("ranges", n_rays), ca.SX.sym("a0", 2)
    return ca.Function("jaxform_certify_casadi", [a0, ranges], list(_certify(a0, ranges, p, n_rays)))


def filter_function(p: FilterParams, n_rays: int, check: ca.Function | None = None) -> ca.Function:
    """The filter of `p` (its mode, horizon, iterations, step) as a casadi Function (module docstring);
    `check`: certify_function's, to share one generated copy of it."""
    t = p.horizon
    x0, a_rl, points = ca.SX.sym("x0", 3), ca.SX.sym("a_rl", 2), ca.SX.sym("points", 6)
    lo, hi = ca.DM([[p.v_min, -p.w_max]]), ca.DM([[p.v_max, p.w_max]])
    as_rows = lambda v: ca.reshape(v, 2, t).T  # noqa: E731  (2T,) row-major -> (T, 2)
    # The gradient as its own Function: called K times, generated once.
    a_sym = ca.SX.sym("a", t, 2)
    j_sym, h_sym = _cost_and_curvature(a_sym, x0, a_rl, points, p, t)
    grad = ca.Function("grad", [a_sym, x0, a_rl, points], [ca.gradient(j_sym, a_sym)])
    curvature = ca.Function("curvature", [a_sym, x0, points], [ca.vertcat(*h_sym)])
    objective = ca.Function("objective", [a_sym, x0, a_rl, points], [j_sym])

    # The solver's loop in MX around them; the certified check (SX) as its own Function.
    check = certify_function(p, n_rays) if check is None else check
    x0, a_rl, points = ca.MX.sym("x0", 3), ca.MX.sym("a_rl", 2), ca.MX.sym("points", 6)
    warm_in, ranges = ca.MX.sym("warm", 2 * t), ca.MX.sym("ranges", n_rays)
    warm = _clip(as_rows(warm_in), ca.repmat(lo, t, 1), ca.repmat(hi, t, 1))
    h = curvature(warm, x0, points)
    scale = p.step / _preconditioner(warm, [h[k] for k in range(t + 1)], p, t)
    a, a_prev = warm, warm
    for i in range(p.iterations):
        y = a + (i / (i + 3.0)) * (a - a_prev)
        a, a_prev = _clip(y - scale * grad(y, x0, a_rl, points), ca.repmat(lo, t, 1), ca.repmat(hi, t, 1)), a
    g = grad(a, x0, a_rl, points)
    residual = ca.mmax(ca.fabs(a - _clip(a - g, ca.repmat(lo, t, 1), ca.repmat(hi, t, 1))))
    a_nmpc = a[0, :].T
    if p.mode == "certified":
        a_safe, fallback = check(a_nmpc, ranges)
    else:
        a_safe, fallback = a_nmpc, ca.MX(0)
    shifted = ca.vertcat(a[1:, :], a[t - 1, :])
    return ca.Function("jaxform_filter_casadi", [x0, a_rl, points, warm_in, ranges],
                       [a_nmpc, a_safe, ca.reshape(shifted.T, 2 * t, 1), objective(a, x0, a_rl, points),
                        residual, fallback],
                       ["x0", "a_rl", "points", "warm", "ranges"],
                       ["a_nmpc", "a_safe", "warm_next", "cost", "residual", "fallback"])


HEADER = """/* The jaxform safety filter, generated by jaxform.safety.codegen (casadi {casadi}).
   mode {mode}, horizon T = {t}, {k} projected Nesterov steps, {r} lidar rays. */
#ifndef JAXFORM_FILTER_H
#define JAXFORM_FILTER_H
#define JAXFORM_FILTER_T {t}
#define JAXFORM_FILTER_RAYS {r}
/* One robot, one control step. warm (2T, row k = v_k, w_k) is read and overwritten with the next
   step's warm start (zeros before the first step). points: neighbour i-1, neighbour i+1, the nearest
   obstacle point (x, y each, world frame). a_safe: the (v, omega) to apply. Returns the fallback taken
   (0 none, 1 half speed, 2 turn in place), or -1 if casadi's function failed. */
int jaxform_filter(const double x0[3], const double a_rl[2], const double points[6],
                   const double ranges[{r}], double warm[{t2}], double a_safe[2]);
{certify_decl}#endif
"""

API = """#include "jaxform_filter.h"
#include "jaxform_filter_casadi.h"

int jaxform_filter(const double x0[3], const double a_rl[2], const double points[6],
                   const double ranges[JAXFORM_FILTER_RAYS], double warm[2 * JAXFORM_FILTER_T],
                   double a_safe[2]) {{
  static casadi_real w[{sz_w}];
  static casadi_int iw[{sz_iw} + 1];
  double a_nmpc[2], next[2 * JAXFORM_FILTER_T], cost, residual, fallback;
  const casadi_real *arg[{sz_arg}] = {{x0, a_rl, points, warm, ranges}};
  casadi_real *res[{sz_res}] = {{a_nmpc, a_safe, next, &cost, &residual, &fallback}};
  if (jaxform_filter_casadi(arg, res, iw, w, 0)) return -1;
  for (int k = 0; k < 2 * JAXFORM_FILTER_T; ++k) warm[k] = next[k];
  return (int)fallback;
}}
"""

CERTIFY_DECL = """/* The certified check alone: a_safe = a if it is certified for this scan, else the first certified
   fallback; returns the fallback as above. The deployed evasion's action goes through it. */
int jaxform_certify(const double a[2], const double ranges[{r}], double a_safe[2]);
"""

CERTIFY_API = """
int jaxform_certify(const double a[2], const double ranges[JAXFORM_FILTER_RAYS], double a_safe[2]) {{
  static casadi_real w[{sz_w}];
  static casadi_int iw[{sz_iw} + 1];
  double fallback;
  const casadi_real *arg[{sz_arg}] = {{a, ranges}};
  casadi_real *res[{sz_res}] = {{a_safe, &fallback}};
  if (jaxform_certify_casadi(arg, res, iw, w, 0)) return -1;
  return (int)fallback;
}}
"""

MAKEFILE = """# Builds the safety filter as a shared library (jaxform.safety.codegen). `make CC=...` for a robot.
CFLAGS ?= -O2
libjaxform_filter.so: jaxform_filter_casadi.c jaxform_filter.c jaxform_filter.h
\t$(CC) $(CFLAGS) -fPIC -shared -o $@ jaxform_filter_casadi.c jaxform_filter.c -lm
"""


def load_c(library: str):
    """The built `jaxform_filter` entry point of `library` (libjaxform_filter.so) through ctypes: called
    with six float64 pointers (x0, a_rl, points, ranges, warm, a_safe), returns the fallback or -1."""
    fn = ctypes.CDLL(library).jaxform_filter
    fn.argtypes, fn.restype = [ctypes.POINTER(ctypes.c_double)] * 6, ctypes.c_int
    return fn


def c_args(x0, a_rl, points, ranges, warm, a_safe) -> list:
    """load_c's six arguments from contiguous float64 arrays; warm and a_safe are written in place."""
    ptr = ctypes.POINTER(ctypes.c_double)
    return [x.ctypes.data_as(ptr) for x in (x0, a_rl, points, ranges, warm, a_safe)]


def write_c(p: FilterParams, n_rays: int, out: str) -> list[str]:
    """Write the filter's C sources and Makefile into `out`; returns the paths written."""
    if p.mode == "off":
        raise ValueError("filter.mode: 'off' has no safety filter to export")
    check = certify_function(p, n_rays)
    f = filter_function(p, n_rays, check)
    os.makedirs(out, exist_ok=True)
    cwd = os.getcwd()
    try:  # casadi's CodeGenerator writes into the current directory
        os.chdir(out)
        gen = ca.CodeGenerator("jaxform_filter_casadi.c", {"with_header": True, "casadi_real": "double"})
        gen.add(f)
        if p.mode == "certified":
            gen.add(check)
        gen.generate()
    finally:
        os.chdir(cwd)
    sz_arg, sz_res, sz_iw, sz_w = f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w()
    files = {"jaxform_filter.h": HEADER.format(casadi=ca.__version__, mode=p.mode, t=p.horizon, k=p.iterations,
                                               r=n_rays, t2=2 * p.horizon,
                                               certify_decl=CERTIFY_DECL.format(r=n_rays) if p.mode == "certified" else ""),
             "jaxform_filter.c": API.format(sz_w=sz_w, sz_iw=sz_iw, sz_arg=sz_arg, sz_res=sz_res) + (
                 CERTIFY_API.format(sz_w=check.sz_w(), sz_iw=check.sz_iw(), sz_arg=check.sz_arg(), sz_res=check.sz_res())
                 if p.mode == "certified" else ""),
             "Makefile": MAKEFILE}
    for name, text in files.items():
        with open(os.path.join(out, name), "w") as fh:
            fh.write(text)
    return [os.path.join(out, n) for n in ("jaxform_filter_casadi.c", "jaxform_filter_casadi.h", *files)]
