"""Reset sampling: start configurations, obstacles, targets and S-paths (paper section V).

Every placement is valid by construction or by rejection among a fixed number of candidates,
so a reset has static shapes and a bounded cost under jit and vmap:
- robots come from the chosen start configuration (random starts use distinct jittered cells);
- targets keep room for the formation (its circumradius plus the collision margin) to the walls;
- obstacles are placed last, clear of every robot and of the formation's room around each target.
An obstacle slot with no valid candidate stays empty, which is always safe.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from .draws import Draws
from .geometry import dot2, inside_rectangle, point_circle_dist, point_segment_dist, safe_norm
from .params import EnvParams, STARTS
from .state import Obstacles

CONFIGS = STARTS[1:]  # the five named start configurations (paper fig. configs)
N_PATHS = 8
N_PATH_STARTS = 15


def path_start_config(start_id):
    """The index into CONFIGS of S-path start `start_id` (0..14; an int or a traced array)."""
    return start_id % len(CONFIGS)


def first_true(valid: jax.Array, values: jax.Array) -> jax.Array:
    """values[i] for the first i with valid[i] (values[0] if none), without argmax or gather."""
    k = valid.shape[0]
    first = jnp.min(jnp.where(valid, jnp.arange(k), k))
    onehot = jnp.arange(k) == jnp.minimum(first, k - 1) * jnp.any(valid)
    return jnp.sum(jnp.where(onehot[:, None], values, 0.0), axis=0)


def formation_radius(d_ref: jax.Array, n: int) -> jax.Array:
    """Circumradius of the regular N-gon whose edges are d_ref."""
    return d_ref / (2.0 * math.sin(math.pi / n))


def _clearance(p: EnvParams) -> float:
    return p.collision_dist + p.reset_margin


def reset_draws(p: EnvParams) -> int:
    """Upper bound on the uniforms one reset takes from its Draws stream."""
    robots = 3 * p.n_robots + 8  # cells, jitter, headings, configuration extras
    if p.mode == "path":
        robots *= len(CONFIGS)
    return 4 + robots + 2 + (1 + 5 * p.n_static_max) + (1 + 5 * p.n_dynamic_max)


# --- robots ------------------------------------------------------------------------------

def _random_cells(u: Draws, p: EnvParams):
    """N distinct cells of a 7 x 7 grid over the goal box, jittered by a quarter cell.

    Robots end up at least half a cell (0.5 m for goal_half 3.5) apart, with no rejection.
    Robot r takes the j-th still-free cell, j uniform in [0, 49 - r): a partial shuffle with
    static shapes (a prefix sum per robot), much cheaper on CPU than a sort or a ranking.
    """
    n_side = 7
    n_cells = n_side * n_side
    cell_size = 2.0 * p.goal_half / n_side
    free = jnp.ones((n_cells,), jnp.int32)
    j = jnp.floor(u.uniform((p.n_robots,)) * (n_cells - jnp.arange(p.n_robots))).astype(jnp.int32)
    cells = []
    for r in range(p.n_robots):
        c = jnp.sum(jnp.cumsum(free) <= j[r])  # index of the (j+1)-th free cell
        cells.append(c)
        free = jnp.where(jnp.arange(n_cells) == c, 0, free)
    cell = jnp.stack(cells)
    centre = (jnp.stack([cell % n_side, cell // n_side], -1) + 0.5 - n_side / 2.0) * cell_size  # (N, 2)
    return centre + u.uniform((p.n_robots, 2), -0.25, 0.25) * cell_size


def candidates(u: Draws, k: int, half) -> jax.Array:
    """(K, 2) candidate points in [-half, half]^2: a randomly shifted R2 low-discrepancy sequence.

    Each candidate is uniform on its own, the K of them cover the box evenly, and they cost two
    uniforms instead of 2K.
    """
    alpha = jnp.array([0.7548776662466927, 0.5698402909980532])  # 1/g, 1/g^2 for the plastic number g
    pts = jnp.mod(u.uniform((2,)) + jnp.arange(k)[:, None] * alpha, 1.0)
    return (2.0 * pts - 1.0) * half


def _rotate(xy, phi):
    c, s = jnp.cos(phi), jnp.sin(phi)
    return jnp.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], -1)


def _config_positions(u: Draws, p: EnvParams, d_ref, name: str):
    """(N, 2) positions and (N,) headings (nan = draw at random) for a named start."""
    n = p.n_robots
    phi = u.uniform((), -jnp.pi, jnp.pi)
    idx = jnp.arange(n)
    nan = jnp.full((n,), jnp.nan)
    if name == "in_formation":
        r_f = formation_radius(d_ref, n)
        ang = phi + 2.0 * jnp.pi * idx / n
        local = r_f * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)
        half = jnp.minimum(p.goal_half, p.state_box - r_f - _clearance(p))
        centre = u.uniform((2,), -1.0, 1.0) * half
        return centre + local, nan
    if name == "three_corners":
        # Arena corners first, then edge midpoints, starting at a random corner.
        c = p.goal_half
        slots = jnp.array([[c, c], [-c, c], [-c, -c], [c, -c], [0, c], [-c, 0], [0, -c], [c, 0]])
        if n > 8:
            raise ValueError("env.n_robots: three_corners places at most 8 robots")
        first = u.randint((), 0, 4)
        order = jnp.concatenate([(first + jnp.arange(4)) % 4, 4 + (first + jnp.arange(4)) % 4])
        jit = u.uniform((n, 2), -0.2, 0.2)
        return slots[order[:n]] + jit, nan
    if name == "centerline":
        # Evenly along a centre line of the arena (random one of the two axes and direction).
        s = jnp.linspace(-(p.goal_half - 0.5), p.goal_half - 0.5, n)
        axis = u.randint((), 0, 4) * (jnp.pi / 2)
        return _rotate(jnp.stack([s, jnp.zeros(n)], -1), axis), nan
    if name == "collinear":
        # In a line at spacing d_ref (shrunk if N robots would not fit), all facing along it.
        spacing = jnp.minimum(d_ref, 2.0 * (p.goal_half - 0.5) / (n - 1))
        local = _rotate(jnp.stack([(idx - (n - 1) / 2.0) * spacing, jnp.zeros(n)], -1), phi)
        ext = jnp.max(jnp.abs(local), axis=0)  # (2,)
        centre = u.uniform((2,), -1.0, 1.0) * jnp.maximum(p.goal_half - ext, 0.0)
        return centre + local, jnp.full((n,), phi)
    if name == "face_to_face":
        # Two rows 2 m apart facing each other; each row spaced at d_ref.
        side = idx % 2
        rank = idx // 2
        n_row = (n + 1) // 2
        spacing = jnp.minimum(d_ref, 2.0 * (p.goal_half - 0.5) / max(n_row - 1, 1))
        along = (rank - (jnp.where(side == 0, n_row, n // 2) - 1) / 2.0) * spacing
        local = _rotate(jnp.stack([jnp.where(side == 0, -1.0, 1.0), along], -1), phi)
        ext = jnp.max(jnp.abs(local), axis=0)
        centre = u.uniform((2,), -1.0, 1.0) * jnp.maximum(p.goal_half - ext, 0.0)
        heading = phi + jnp.where(side == 0, 0.0, jnp.pi)
        return centre + local, heading
    raise ValueError(f"env.start: unknown start configuration {name!r}")


def sample_robots(u: Draws, p: EnvParams, d_ref, start: str):
    """(N, 3) start poses for a static start name."""
    if start == "random":
        pos, heading = _random_cells(u, p), jnp.full((p.n_robots,), jnp.nan)
    else:
        pos, heading = _config_positions(u, p, d_ref, start)
    rand_heading = u.uniform((p.n_robots,), -jnp.pi, jnp.pi)
    heading = jnp.where(jnp.isnan(heading), rand_heading, heading)
    return jnp.concatenate([pos, heading[:, None]], -1)


def sample_robots_by_id(u: Draws, p: EnvParams, d_ref, config_id):
    """Poses for a (possibly traced) configuration index into CONFIGS."""
    all_poses = jnp.stack([sample_robots(u, p, d_ref, name) for name in CONFIGS])
    return all_poses[config_id]


# --- targets -----------------------------------------------------------------------------

def s_path(p: EnvParams, path_id) -> jax.Array:
    """(P, 2) targets of S-path `path_id` (0..7): one S, four rotations, mirrored or not."""
    s = jnp.linspace(0.0, 1.0, p.path_len)
    base = jnp.stack([-3.0 + 6.0 * s, 2.0 * jnp.sin(2.0 * jnp.pi * s)], -1)
    mirror = jnp.where(path_id >= 4, -1.0, 1.0)
    base = base * jnp.stack([jnp.ones(()), mirror])
    return _rotate(base, (path_id % 4) * (jnp.pi / 2))


def static_clearance(point, obs: Obstacles) -> jax.Array:
    """Signed distance from a point to the nearest static obstacle surface (negative inside a body; inf
    when none)."""
    d = jnp.inf
    if obs.circle_pos.shape[0]:
        d = jnp.minimum(d, jnp.min(jax.vmap(point_circle_dist, (None, 0, 0, 0))(
            point, obs.circle_pos, obs.circle_r, obs.circle_mask)))
    if obs.seg_a.shape[0]:
        sides = jnp.min(jax.vmap(point_segment_dist, (None, 0, 0, 0))(point, obs.seg_a, obs.seg_b, obs.seg_mask))
        # Bodies never overlap, so inside a rectangle its own side is the nearest surface.
        inside = inside_rectangle(point, obs.seg_a, obs.seg_b, obs.seg_rect & obs.seg_mask)
        d = jnp.minimum(d, jnp.where(inside, -sides, sides))
    return d


def target_half(p: EnvParams, d_ref) -> jax.Array:
    """Half-width of the box where a target leaves the formation room to the walls."""
    return jnp.minimum(p.goal_half, p.state_box - formation_radius(d_ref, p.n_robots) - _clearance(p))


def sample_target(u: Draws, p: EnvParams, obs: Obstacles | None, centroid, d_ref) -> jax.Array:
    """A target with room for the formation, at least min_goal_dist from the centroid."""
    half = target_half(p, d_ref)
    cand = candidates(u, p.reset_candidates, half)
    room = formation_radius(d_ref, p.n_robots) + _clearance(p)
    # obs=None: no obstacles yet (at reset they are placed around the target afterwards).
    clear = jnp.full((p.reset_candidates,), jnp.inf) if obs is None else jax.vmap(static_clearance, (0, None))(cand, obs)
    far = safe_norm(cand - centroid) >= p.min_goal_dist
    valid = (clear >= room) & far
    # The first valid candidate; else one far from the centroid with the most room.
    fallback = far & (clear >= jnp.max(jnp.where(far, clear, -jnp.inf)))
    return first_true(jnp.where(jnp.any(valid), valid, fallback), cand)


# --- obstacles ---------------------------------------------------------------------------

def _place(u: Draws, radius, half, active, fixed_pos, fixed_room, gap, n_cand):
    """Sequentially place discs of `radius` (n,) in boxes of `half` (n,) by rejection.

    A disc must clear each fixed body j by fixed_room[j] and each earlier disc by `gap`.
    Returns centres (n, 2) and whether each slot found a place (n,). The slot loop is unrolled
    (n is small and static), so every index is static: no gather or scatter.
    """
    n = radius.shape[0]
    pos, ok = [], []
    for k in range(n):
        c = candidates(u, n_cand, half[k])  # (K, 2)
        off = c[:, None, :] - fixed_pos[None, :, :]
        d2 = dot2(off, off)  # (K, F)
        good = jnp.all(d2 >= (radius[k] + fixed_room[None, :]) ** 2, axis=1)
        for j in range(k):
            d2 = dot2(c - pos[j], c - pos[j])
            good &= (d2 >= (radius[k] + radius[j] + gap) ** 2) | ~ok[j]
        pos.append(first_true(good, c))
        ok.append(jnp.any(good) & active[k])
    if n == 0:
        return jnp.zeros((0, 2)), jnp.zeros((0,), bool)
    return jnp.stack(pos), jnp.stack(ok)


def _rect_segments(c, length, width, phi):
    """(4, 2) start and end corners of a rectangle's sides (length along phi)."""
    corners = jnp.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]]) * jnp.stack([length, width]) / 2.0
    a = c + _rotate(corners, phi)
    return a, jnp.roll(a, -1, axis=0)


def sample_obstacles(u: Draws, p: EnvParams, robots_xy, targets, d_ref) -> Obstacles:
    """Static and dynamic obstacles clear of the robots and of each target's formation room."""
    n = p.n_static_max
    clear = _clearance(p)
    room = formation_radius(d_ref, p.n_robots) + clear
    fixed_pos = jnp.concatenate([robots_xy, targets], 0)
    fixed_room = jnp.concatenate([jnp.full((robots_xy.shape[0],), clear), jnp.full((targets.shape[0],), room)])

    # Static: each slot draws a kind among static_kinds and a size; bounding radius for spacing.
    n_active = u.randint((), p.n_static_min, p.n_static_max + 1)
    kind = u.randint((n,), 0, len(p.static_kinds))
    kinds = jnp.array(["cylinder box wall".split().index(k) for k in p.static_kinds])[kind]  # (n,) 0/1/2
    size = u.uniform((n,))
    cyl_r = p.cylinder_r_min + size * (p.cylinder_r_max - p.cylinder_r_min)
    side = p.box_side_min + size * (p.box_side_max - p.box_side_min)
    length = p.wall_len_min + size * (p.wall_len_max - p.wall_len_min)
    phi = u.uniform((n,), 0.0, jnp.pi)
    bound = jnp.select([kinds == 0, kinds == 1], [cyl_r, side / jnp.sqrt(2.0)],
                       jnp.hypot(length, p.wall_thickness) / 2.0)
    half = p.arena_half - bound - p.passage
    pos, ok = _place(u, bound, half, jnp.arange(n) < n_active, fixed_pos, fixed_room, p.passage,
                     p.reset_candidates)

    sel = lambda kind_id, want: ok & (kinds == kind_id) if want else jnp.zeros((0,), bool)  # noqa: E731
    circle_mask = sel(0, p.n_circles > 0)
    seg_a = jnp.zeros((0, 2))
    seg_b = jnp.zeros((0, 2))
    seg_mask = jnp.zeros((0,), bool)
    # Boxes and wall sections are rectangles, four segments each; wall sections have a thickness
    # (real walls do, and the certified filter's proof needs bodies a ray cannot miss).
    for kind_id, want, length_, width_ in ((1, p.n_boxes, side, side),
                                           (2, p.n_walls, length, jnp.full_like(length, p.wall_thickness))):
        if want:
            a, b = jax.vmap(_rect_segments)(pos, length_, width_, phi)  # (n, 4, 2)
            seg_a = jnp.concatenate([seg_a, a.reshape(-1, 2)], 0)
            seg_b = jnp.concatenate([seg_b, b.reshape(-1, 2)], 0)
            seg_mask = jnp.concatenate([seg_mask, jnp.repeat(sel(kind_id, True), 4)], 0)

    # Dynamic: discs that start well clear (1 m) of the robots, moving in a random direction.
    m = p.n_dynamic_max
    m_active = u.randint((), p.n_dynamic_min, p.n_dynamic_max + 1)
    dyn_r = u.uniform((m,), p.dynamic_r_min, p.dynamic_r_max)
    dyn_pos, dyn_ok = _place(u, dyn_r, jnp.full((m,), p.goal_half), jnp.arange(m) < m_active,
                             robots_xy, jnp.full((robots_xy.shape[0],), clear + 1.0), p.passage,
                             p.reset_candidates)
    ang = u.uniform((m,), -jnp.pi, jnp.pi)
    speed = p.dynamic_speed_max * u.uniform((m,), 0.5, 1.0)
    dyn_vel = speed[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)

    return Obstacles(
        circle_pos=pos[: p.n_circles], circle_r=cyl_r[: p.n_circles], circle_mask=circle_mask,
        seg_a=seg_a, seg_b=seg_b, seg_mask=seg_mask, seg_rect=jnp.ones_like(seg_mask),
        dyn_pos=dyn_pos, dyn_vel=dyn_vel, dyn_r=dyn_r, dyn_mask=dyn_ok,
    )


def move_dynamic(obs: Obstacles, p: EnvParams, robots_xy: jax.Array) -> Obstacles:
    """Constant-velocity step; bounce elastically off the arena walls. With `dynamic_chase` each obstacle
    first turns its velocity, at the same speed, toward the nearest of robots_xy (N, 2)."""
    vel = obs.dyn_vel
    if p.dynamic_chase:
        gap = robots_xy[None, :, :] - obs.dyn_pos[:, None, :]  # (M, N, 2)
        dist = safe_norm(gap)  # (M, N)
        aim = jnp.take_along_axis(gap, jnp.argmin(dist, 1)[:, None, None], 1)[:, 0]  # (M, 2)
        vel = safe_norm(vel)[:, None] * aim / jnp.maximum(safe_norm(aim), 1e-6)[:, None]
    pos = obs.dyn_pos + vel * p.dt
    lim = p.arena_half - obs.dyn_r[:, None]  # (M, 1)
    out = jnp.abs(pos) > lim
    vel = jnp.where(out, -vel, vel)
    pos = jnp.clip(pos, -lim, lim)
    return obs.replace(dyn_pos=pos, dyn_vel=vel)
