"""Safety-filter constants (paper III-C, eq. mpc; weights from the authors' code)."""

from __future__ import annotations

from typing import Tuple

from flax import struct

from ..env.params import ParamsError

N_ESCAPE_STARTS = 13  # nmpc.escape_starts' C
MIN_GATE_SLOTS = 8  # the gated solver's exact slots per group, at least (nmpc.gate_slots)
MODES = ("paper", "certified", "off")
SOLVERS = ("fast", "exact", "gated")


@struct.dataclass
class FilterParams:
    mode: str = struct.field(pytree_node=False, default="paper")  # paper | certified | off
    horizon: int = struct.field(pytree_node=False, default=20)  # T steps
    iterations: int = struct.field(pytree_node=False, default=20)  # K projected-gradient steps
    solver: str = struct.field(pytree_node=False, default="fast")  # fast | exact | gated (nmpc.solve_batch)
    # --- the exact solver (and gated's exact lane) only ---
    screened: int = struct.field(pytree_node=False, default=4)  # escape starts screened: the cheapest as they are
    screen: int = struct.field(pytree_node=False, default=3)  # steps each screened start gets before ranking
    starts: int = struct.field(pytree_node=False, default=1)  # best starts that get the remaining steps
    newton: int = struct.field(pytree_node=False, default=2)  # projected Newton-CG steps at the end
    cg_iterations: int = struct.field(pytree_node=False, default=5)  # CG iterations per Newton step
    polish: int = struct.field(pytree_node=False, default=2)  # steps on the +-1-step time shifts (nmpc.shift_polish)
    # --- the gated solver only: exact where a point is within `gate`, fast (clear_*) elsewhere ---
    gate: float = 0.5  # m: a neighbour or the obstacle point this close routes the robot to the exact lane
    clear_iterations: int = struct.field(pytree_node=False, default=4)  # fast steps for the clear robots
    clear_step: float = 1.0  # their step size: far from every point the cost is nearly the R terms' quadratic
    gate_group: int = struct.field(pytree_node=False, default=256)  # robots compacted together (static shapes)
    gate_share: float = struct.field(pytree_node=False, default=0.125)  # exact slots per group, as a share of it
    max_step: float = 0.1  # per-step trust region on each control
    dt: float = 0.1
    r0: Tuple[float, float] = struct.field(pytree_node=False, default=(10.0, 10.0))  # deviation from a_RL
    r: Tuple[float, float] = struct.field(pytree_node=False, default=(0.001, 0.001))  # later controls
    d: float = 4.0  # closeness weight D
    exp_scale: float = 10.0  # the x10 inside e^(-10 d)
    v_min: float = 0.0
    v_max: float = 0.75
    w_max: float = 0.75
    state_box: float = 4.65  # |x|, |y| bound, as an exterior quadratic penalty
    box_weight: float = 1000.0
    step: float = 0.5  # preconditioned step size (1 = Newton on the diagonal model)
    changed_tol: float = 1e-3  # |a_safe - a_RL| above this counts as an intervention
    # --- the certified check (docs/safety.md): assumptions on the world, as bounds ---
    collision_dist: float = 0.15
    body_radius: float = 0.105  # every body is a union of discs of this radius (up to corner_margin)
    corner_margin: float = 0.0435  # (sqrt 2 - 1) body_radius: 90-degree corners of boxes and walls
    other_speed: float = 0.75  # bound on the speed of any other body (robots 0.75, obstacles 0.3)
    lidar_min: float = 0.12
    escape_gain: float = 2.0  # rad/s per rad: the last fallback's turn away from the nearest return
    # --- the certified mode's evasion of moving obstacles (evade.py, docs/safety.md) ---
    evade: bool = struct.field(pytree_node=False, default=True)  # acts in the certified mode only (deployed: numpy, deploy_filter.py)
    track_steps: int = struct.field(pytree_node=False, default=5)  # the old scan is this many steps back
    track_threshold: float = 0.04  # m nearer than the old scan saw: a moving return
    obstacle_speed: float = 0.3  # m/s: the assumed bound on a moving obstacle's speed
    evade_horizon: float = 3.0  # s: how far ahead the proposed action must stay clear of every threat
    evade_turn_speed: float = 0.12  # m/s while an escape turns: above env.stuck_dist per step


def check_filter_params(p: FilterParams, prefix: str = "filter.") -> FilterParams:
    def req(ok, key, reason):
        if not ok:
            raise ParamsError(prefix + key, reason)

    req(p.mode in MODES, "mode", f"must be one of {MODES}, got {p.mode!r}")
    req(p.horizon >= 1, "horizon", "must be at least 1")
    req(p.iterations >= 1, "iterations", "must be at least 1")
    req(p.solver in SOLVERS, "solver", f"must be one of {SOLVERS}, got {p.solver!r}")
    req(1 <= p.screened <= N_ESCAPE_STARTS, "screened", f"must be in 1..{N_ESCAPE_STARTS} (the escape starts)")
    req(1 <= p.starts <= p.screened, "starts", "must be in 1..screened")
    req(p.solver == "fast" or 0 <= p.screen < p.iterations, "screen", "must be in 0..iterations - 1 (solvers exact, gated)")
    req(p.gate >= 0, "gate", "must be non-negative")
    req(p.clear_iterations >= 1, "clear_iterations", "must be at least 1")
    req(0 < p.clear_step <= 1.0, "clear_step", "must be in (0, 1]")
    req(p.gate_group >= 1, "gate_group", "must be at least 1")
    req(0 < p.gate_share <= 1.0, "gate_share", "must be in (0, 1]")
    req(p.max_step > 0, "max_step", "must be positive")
    req(p.newton >= 0, "newton", "must be non-negative")
    req(p.cg_iterations >= 1, "cg_iterations", "must be at least 1")
    req(p.polish >= 0, "polish", "must be non-negative (0: no time-shift polish)")
    req(p.dt > 0, "dt", "must be positive")
    req(len(p.r0) == 2 and min(p.r0) > 0, "r0", "two positive weights (v, w)")
    req(len(p.r) == 2 and min(p.r) >= 0, "r", "two non-negative weights (v, w)")
    req(p.d >= 0, "d", "must be non-negative")
    req(p.v_min <= p.v_max, "v_min", "must not exceed v_max")
    req(p.w_max > 0, "w_max", "must be positive")
    req(0 < p.step <= 1.0, "step", "must be in (0, 1]")
    req(p.state_box > 0, "state_box", "must be positive")
    req(p.body_radius > 0, "body_radius", "must be positive")
    req(p.corner_margin >= 0 and p.other_speed >= 0, "corner_margin", "margins must be non-negative")
    req(p.escape_gain >= 0, "escape_gain", "must be non-negative")
    req(isinstance(p.evade, bool), "evade", "must be true or false")
    req(p.track_steps >= 1, "track_steps", "must be at least 1")
    req(p.track_threshold > 0, "track_threshold", "must be positive")
    req(0 <= p.obstacle_speed < p.v_max, "obstacle_speed", "must be in [0, v_max): a robot must outrun the obstacles")
    req(p.evade_horizon >= 2 * p.dt, "evade_horizon", "must be at least 2 dt")
    req(0 <= p.evade_turn_speed <= p.v_max, "evade_turn_speed", "must be in [0, v_max]")
    return p
