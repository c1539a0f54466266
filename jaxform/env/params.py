"""Every constant of the formation world (paper sections III and V; ../shared/spec.md).

`EnvParams` is a frozen pytree. Fields that fix array shapes or Python branches are static
(`pytree_node=False`); the rest are leaves, so a batch of params can be vmapped (domain
randomisation, evaluation over path/start ids) without recompiling.
"""

from __future__ import annotations

from typing import Tuple

from flax import struct

MODES = ("train", "single", "path")
STARTS = ("random", "in_formation", "three_corners", "centerline", "collinear", "face_to_face")
STATIC_KINDS = ("cylinder", "box", "wall")

static = lambda default: struct.field(pytree_node=False, default=default)  # noqa: E731


@struct.dataclass
class EnvParams:
    # --- shapes and branches (static) ---
    n_robots: int = static(3)
    n_rays: int = static(40)
    mode: str = static("train")  # train: respawn target on goal; single: end on goal; path: next target
    start: str = static("random")  # one of STARTS
    n_static_max: int = static(0)  # static obstacle slots
    static_kinds: Tuple[str, ...] = static(("cylinder",))
    n_dynamic_max: int = static(0)  # dynamic obstacle slots
    path_len: int = static(6)  # targets per S-path (mode "path")
    d_ref_choices: Tuple[float, ...] = static((1.0, 1.25, 1.5))
    reset_candidates: int = static(16)  # rejection-sampling candidates per placed body

    # --- world geometry (m, s, rad) ---
    dt: float = 0.1
    robot_radius: float = 0.105
    collision_dist: float = 0.15  # body surface closer than this to a robot's centre = collision
    arena_half: float = 5.0  # walls at +-arena_half
    goal_half: float = 3.5  # targets drawn in [-goal_half, goal_half]^2
    state_box: float = 4.65  # safety-filter x, y box
    v_min: float = 0.0
    v_max: float = 0.75
    w_max: float = 0.75
    lidar_min: float = 0.12
    lidar_max: float = 3.5
    neighbour_skip: float = 0.2  # scan hits this close to a neighbour's centre are the neighbour
    goal_radius: float = 0.2
    stuck_dist: float = 0.01
    stuck_steps: int = 30
    # A stuck robot ends the episode (training, single-goal tests); S-paths go on to the next target
    # after target_steps instead, as in the paper's S-path test (evaluate.cases).
    stuck_ends: bool = static(True)
    # Not in the paper: each robot also observes its stuck counter (steps below stuck_dist / stuck_steps,
    # the last column). The stuck rule ends episodes on a count the paper's observation does not hold.
    observe_stuck: bool = static(False)
    max_steps: int = 1500
    target_steps: int = 200  # path mode: steps allowed per target
    min_goal_dist: float = 1.0  # new targets at least this far from the centroid
    reset_margin: float = 0.1  # extra clearance over collision_dist at reset

    # --- obstacles ---
    n_static_min: int = 0
    cylinder_r_min: float = 0.15
    cylinder_r_max: float = 0.3
    box_side_min: float = 0.3
    box_side_max: float = 0.6
    wall_len_min: float = 1.0
    wall_len_max: float = 2.0
    wall_thickness: float = 0.22  # at least twice the body radius (docs/safety.md)
    n_dynamic_min: int = 0
    dynamic_r_min: float = 0.15
    dynamic_r_max: float = 0.25
    dynamic_speed_max: float = 0.3
    # Adversarial, not in the paper: each dynamic obstacle heads for the nearest robot at its own speed
    # (pure pursuit), to test the safety filter beyond its assumptions (benchmarks/evade.py).
    dynamic_chase: bool = static(False)
    passage: float = 0.6  # free gap kept between obstacles at reset

    # --- scenario selection (-1 = draw at random) ---
    path_id: int = -1  # 0..7
    start_id: int = -1  # 0..14 start configuration of an S-path

    # --- reward (paper IV-A, weights from the authors' code) ---
    r_goal: float = 300.0
    r_collision: float = -7000.0
    w_formation: float = 2.0
    formation_tol: float = 0.05
    w_centroid: float = 3.5
    # Progress of the centroid towards the target, w (d_prev - d). Not in the paper (default 0): with
    # r_centroid it is potential-based shaping (Ng et al. 1999), see docs/env.md.
    w_progress: float = 0.0
    # The same shaping for the formation: w (Σ_nbrs |d_ij − d_ref| before − after). Not in the paper
    # (default 0); it gives the formation the per-step credit that w_progress gives the centroid.
    w_formation_progress: float = 0.0
    w_filter: float = 5.0
    w_obstacle: float = 1.0
    obstacle_safe: float = 0.5  # the obstacle term penalises d_obs below this
    reward_scale: float = 2.0

    @property
    def n_circles(self) -> int:
        return self.n_static_max if "cylinder" in self.static_kinds else 0

    @property
    def n_boxes(self) -> int:
        return self.n_static_max if "box" in self.static_kinds else 0

    @property
    def n_walls(self) -> int:
        return self.n_static_max if "wall" in self.static_kinds else 0

    @property
    def n_segments(self) -> int:
        return 4 * (self.n_boxes + self.n_walls)


class ParamsError(ValueError):
    """An invalid parameter, named by its key."""

    def __init__(self, key: str, reason: str):
        super().__init__(f"{key}: {reason}")
        self.key = key
        self.reason = reason


def check_env_params(p: EnvParams, prefix: str = "env.") -> EnvParams:
    """Raise ParamsError naming the first impossible value; return p unchanged otherwise.

    Runs on concrete Python values, before anything is traced or compiled.
    """

    def req(ok: bool, key: str, reason: str):
        if not ok:
            raise ParamsError(prefix + key, reason)

    req(isinstance(p.n_robots, int) and p.n_robots >= 3, "n_robots", "needs at least 3 robots (a ring of neighbours)")
    req(isinstance(p.n_rays, int) and p.n_rays >= 4, "n_rays", "needs at least 4 lidar rays")
    req(p.mode in MODES, "mode", f"must be one of {MODES}, got {p.mode!r}")
    req(p.start in STARTS, "start", f"must be one of {STARTS}, got {p.start!r}")
    req(all(k in STATIC_KINDS for k in p.static_kinds) and len(p.static_kinds) > 0,
        "static_kinds", f"each kind must be one of {STATIC_KINDS}, got {p.static_kinds!r}")
    req(0 <= p.n_static_min <= p.n_static_max, "n_static_min", "must satisfy 0 <= n_static_min <= n_static_max")
    req(0 <= p.n_dynamic_min <= p.n_dynamic_max, "n_dynamic_min", "must satisfy 0 <= n_dynamic_min <= n_dynamic_max")
    req(p.n_static_max <= 12, "n_static_max", "at most 12 static obstacles fit the arena")
    req(p.n_dynamic_max <= 8, "n_dynamic_max", "at most 8 dynamic obstacles")
    req(p.path_len >= 2, "path_len", "an S-path needs at least 2 targets")
    req(len(p.d_ref_choices) >= 1 and all(d > 2 * p.robot_radius + p.collision_dist for d in p.d_ref_choices),
        "d_ref_choices", "every d_ref must exceed the collision distance between two robots")
    req(p.reset_candidates >= 4, "reset_candidates", "needs at least 4 candidates")
    for key in ("dt", "robot_radius", "collision_dist", "arena_half", "goal_half", "lidar_max", "goal_radius",
                "v_max", "w_max", "cylinder_r_min", "box_side_min", "wall_len_min", "dynamic_r_min", "wall_thickness"):
        req(float(getattr(p, key)) > 0, key, "must be positive")
    req(p.collision_dist >= p.robot_radius, "collision_dist", "must be at least the body radius")
    req(p.goal_half + 1.0 <= p.arena_half, "goal_half", "targets must leave 1 m to the walls")
    req(p.goal_half >= 2.0, "goal_half", "random starts need a goal box of at least 4 x 4 m")
    req(p.n_robots <= 49, "n_robots", "at most 49 robots fit the random start grid")
    req(p.state_box < p.arena_half - p.collision_dist, "state_box", "the state box must keep robots off the walls")
    req(p.v_min <= p.v_max, "v_min", "must not exceed v_max")
    req(0 <= p.lidar_min < p.lidar_max, "lidar_min", "must satisfy 0 <= lidar_min < lidar_max")
    req(p.lidar_min <= p.collision_dist, "lidar_min", "the lidar must see bodies at the collision distance")
    req(p.cylinder_r_min <= p.cylinder_r_max, "cylinder_r_max", "must be at least cylinder_r_min")
    req(p.box_side_min <= p.box_side_max, "box_side_max", "must be at least box_side_min")
    req(p.wall_len_min <= p.wall_len_max, "wall_len_max", "must be at least wall_len_min")
    req(p.dynamic_r_min <= p.dynamic_r_max, "dynamic_r_max", "must be at least dynamic_r_min")
    req(p.dynamic_speed_max >= 0, "dynamic_speed_max", "must be non-negative")
    req(p.stuck_steps >= 1, "stuck_steps", "must be at least 1")
    req(p.max_steps >= 1, "max_steps", "must be at least 1")
    req(p.target_steps >= 1, "target_steps", "must be at least 1")
    req(-1 <= p.path_id < 8, "path_id", "must be -1 (random) or 0..7")
    req(-1 <= p.start_id < 15, "start_id", "must be -1 (random) or 0..14")
    req(p.w_progress >= 0, "w_progress", "must be non-negative")
    req(p.w_formation_progress >= 0, "w_formation_progress", "must be non-negative")
    req(p.reward_scale > 0, "reward_scale", "must be positive")
    return p
