"""The formation environment: gymnax-style pure `reset` and `step` (paper sections III-V).

    obs, state = reset(key, params)
    obs, state, reward, terminated, truncated, info = step(key, state, action, params)

Robots sit on the leading axis: obs (N, obs_dim), action (N, 2) = (v, w) in m/s and rad/s,
reward (N,). `step` auto-resets; the observation before the reset is `info["final_obs"]`.
`step_env` is the same transition without the reset.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from . import scenarios
from .draws import Draws
from .geometry import point_arena_dist, point_circle_dist, safe_norm, wrap_angle
from .observation import centroid, neighbours, observe, scan
from .params import EnvParams
from .state import EnvState

REWARD_TERMS = ("r_goal", "r_collision", "r_formation", "r_centroid", "r_progress", "r_formation_progress", "r_filter", "r_obstacle")


def _pair_sum(x: jax.Array) -> jax.Array:
    """(N, 2) -> (N,); explicit, since XLA CPU reduces size-2 axes slowly under vmap."""
    return x[:, 0] + x[:, 1]


def unicycle(pose: jax.Array, action: jax.Array, dt: float) -> jax.Array:
    """Paper eq. (model): one Euler step of x' = v cos(theta), y' = v sin(theta), theta' = w."""
    v, w = action[..., 0], action[..., 1]
    th = pose[..., 2]
    return jnp.stack([pose[..., 0] + v * jnp.cos(th) * dt,
                      pose[..., 1] + v * jnp.sin(th) * dt,
                      wrap_angle(th + w * dt)], -1)


def action_bounds(p: EnvParams):
    """(lo, hi), each (2,): the control box [v_min, v_max] x [-w_max, w_max]."""
    return jnp.array([p.v_min, -p.w_max]), jnp.array([p.v_max, p.w_max])


def clip_action(action: jax.Array, p: EnvParams) -> jax.Array:
    return jnp.clip(action, *action_bounds(p))


def clearances(state: EnvState, p: EnvParams) -> dict:
    """(N,) exact distance from each robot's centre to the nearest surface of each kind."""
    xy = state.pose[:, :2]
    o = state.obstacles
    wall = jax.vmap(point_arena_dist, (0, None))(xy, p.arena_half)

    def obstacle(q):
        d = scenarios.static_clearance(q, o)
        if o.dyn_pos.shape[0]:
            d = jnp.minimum(d, jnp.min(jax.vmap(point_circle_dist, (None, 0, 0, 0))(
                q, o.dyn_pos, o.dyn_r, o.dyn_mask)))
        return d

    centre = safe_norm(xy[:, None, :] - xy[None, :, :])  # (N, N)
    centre = jnp.where(jnp.eye(p.n_robots, dtype=bool), jnp.inf, centre)
    return {"wall": wall, "obstacle": jax.vmap(obstacle)(xy),
            "robot": jnp.min(centre, axis=1) - p.robot_radius}


def reset(key: chex.PRNGKey, params: EnvParams):
    """A new valid episode: robots, target(s), obstacles; returns (obs (N, D), state)."""
    state = reset_state(key, params)
    obs, _ = observe(state, params, scan(state, params))
    return obs, state


def reset_state(key: chex.PRNGKey, params: EnvParams) -> EnvState:
    return _reset_from(Draws(key, scenarios.reset_draws(params)), params)


def _reset_from(u: Draws, params: EnvParams) -> EnvState:
    p = params
    d_ref = jnp.asarray(p.d_ref_choices)[u.randint((), 0, len(p.d_ref_choices))]
    if p.mode == "path":
        path_id = jnp.where(p.path_id >= 0, p.path_id, u.randint((), 0, scenarios.N_PATHS))
        start_id = jnp.where(p.start_id >= 0, p.start_id, u.randint((), 0, scenarios.N_PATH_STARTS))
        # The 15 start configurations are fixed layouts: the same for every path and episode.
        fixed = Draws(jax.random.fold_in(jax.random.PRNGKey(15), start_id), scenarios.reset_draws(p))
        pose = scenarios.sample_robots_by_id(fixed, p, d_ref, scenarios.path_start_config(start_id))
        scale = jnp.minimum(1.0, scenarios.target_half(p, d_ref) / 3.0)
        targets = scenarios.s_path(p, path_id) * scale
    else:
        pose = scenarios.sample_robots(u, p, d_ref, p.start)
        targets = scenarios.sample_target(u, p, None, centroid(pose), d_ref)[None]
    obstacles = scenarios.sample_obstacles(u, p, pose[:, :2], targets, d_ref)
    n = p.n_robots
    zero = jnp.zeros((), jnp.int32)
    return EnvState(pose=pose, prev_action=jnp.zeros((n, 2)), d_ref=d_ref, targets=targets,
                    target_idx=zero, obstacles=obstacles, step=zero, target_step=zero,
                    stuck=jnp.zeros((n,), jnp.int32), goals=zero, timeouts=zero)


def step(key: chex.PRNGKey, state: EnvState, action: jax.Array, params: EnvParams,
         action_rl: jax.Array | None = None):
    """Apply `action` (N, 2), the one sent to the motors (after any safety filter), and auto-reset.

    `action_rl` is the policy's proposal before the filter; the reward penalises the gap
    (paper III-C). Without it the gap is zero.
    """
    p = params
    # One draw serves the respawned target (2 uniforms) and the auto-reset: each jax.random call
    # costs about 150 ns per environment on CPU.
    u = Draws(key, 2 + scenarios.reset_draws(p))
    obs, s, reward, terminated, truncated, info = _transition(u, state, action, p, action_rl)
    done = terminated | truncated
    if p.mode != "train":
        u.uniform((2,))  # keep the reset's draws the same in every mode
    s = jax.tree.map(lambda a, b: jnp.where(done, a, b), _reset_from(u, p), s)
    obs = jnp.where(done, observe(s, p, scan(s, p))[0], obs)
    return obs, s, reward, terminated, truncated, info


def step_env(key: chex.PRNGKey, state: EnvState, action: jax.Array, params: EnvParams,
             action_rl: jax.Array | None = None):
    """`step` without the auto-reset: an ended episode's state and observation are returned as they
    are. For batch-level resets (`jaxform.env.vec.optimistic_step`), which share a few resets among
    the environments that ended instead of computing one per environment."""
    return _transition(Draws(key, 2), state, action, params, action_rl)


def _transition(u: Draws, state: EnvState, action: jax.Array, params: EnvParams, action_rl):
    p = params
    n = p.n_robots
    chex.assert_shape(action, (n, 2))
    chex.assert_type(action, float)
    applied = clip_action(action, p)
    proposed = applied if action_rl is None else clip_action(action_rl, p)
    pose = unicycle(state.pose, applied, p.dt)
    moved = safe_norm(pose[:, :2] - state.pose[:, :2])
    s = state.replace(
        pose=pose, prev_action=applied, obstacles=scenarios.move_dynamic(state.obstacles, p, state.pose[:, :2]),
        step=state.step + 1, target_step=state.target_step + 1,
        stuck=jnp.where(moved < p.stuck_dist, state.stuck + 1, 0))

    # --- events ---
    clear = clearances(s, p)
    hit = {k: v < p.collision_dist for k, v in clear.items()}  # (N,) each
    collided = hit["wall"] | hit["obstacle"] | hit["robot"]
    stuck = s.stuck >= p.stuck_steps
    failed = (collided | stuck) if p.stuck_ends else collided  # (N,)
    c = centroid(pose)
    d_ct = safe_norm(c - s.target)
    d_ct_prev = safe_norm(centroid(state.pose) - state.target)  # same target: it respawns below
    goal = d_ct < p.goal_radius

    # --- targets and termination ---
    target_timeout = jnp.zeros((), bool)
    finished = jnp.zeros((), bool)
    if p.mode == "train":
        respawn = scenarios.sample_target(u, p, s.obstacles, c, s.d_ref)
        s = s.replace(targets=jnp.where(goal, respawn[None], s.targets),
                      target_step=jnp.where(goal, 0, s.target_step))
    elif p.mode == "path":
        target_timeout = ~goal & (s.target_step >= p.target_steps)
        advance = goal | target_timeout
        finished = advance & (s.target_idx + 1 >= p.path_len)
        s = s.replace(target_idx=jnp.where(advance & ~finished, s.target_idx + 1, s.target_idx),
                      target_step=jnp.where(advance, 0, s.target_step),
                      timeouts=s.timeouts + target_timeout)
    s = s.replace(goals=s.goals + goal)
    terminated = jnp.any(failed) | finished | (goal & (p.mode == "single"))
    truncated = (s.step >= p.max_steps) & ~terminated

    # --- reward (paper IV-A) ---
    # The target may have moved on; d_obs does not depend on it, so one observation serves both.
    obs, d_obs = observe(s, p, scan(s, p))
    d_nbr = safe_norm(pose[:, None, :2] - pose[neighbours(n), :2])  # (N, 2)
    dev = jnp.abs(d_nbr - s.d_ref)
    d_nbr_prev = safe_norm(state.pose[:, None, :2] - state.pose[neighbours(n), :2])  # (N, 2)
    dev_prev = jnp.abs(d_nbr_prev - s.d_ref)  # d_ref is fixed within an episode
    dense = {
        "r_formation": -p.w_formation * _pair_sum(jnp.where(dev > p.formation_tol, dev, 0.0)),
        "r_centroid": -p.w_centroid * jnp.broadcast_to(d_ct, (n,)),
        "r_progress": p.w_progress * jnp.broadcast_to(d_ct_prev - d_ct, (n,)),
        "r_formation_progress": p.w_formation_progress * _pair_sum(dev_prev - dev),
        "r_filter": -p.w_filter * _pair_sum(jnp.abs(proposed - applied)),
        "r_obstacle": -p.w_obstacle * jnp.maximum(p.obstacle_safe - d_obs, 0.0),
    }
    otherwise = ~goal & ~failed
    terms = {k: jnp.where(otherwise, v, 0.0) for k, v in dense.items()}
    terms["r_goal"] = jnp.where(goal, p.r_goal, 0.0) * jnp.ones(n)
    terms["r_collision"] = jnp.where(failed, p.r_collision, 0.0)
    reward = p.reward_scale * sum(terms[k] for k in REWARD_TERMS)

    # --- metrics ---
    info = {k: terms[k] for k in REWARD_TERMS}
    info.update({
        "formation_error": jnp.mean(dev),  # mean |d_ij - d_ref| over each robot's two neighbours
        "clearance_wall": clear["wall"], "clearance_obstacle": clear["obstacle"],
        "clearance_robot": clear["robot"],
        "min_clearance": jnp.minimum(jnp.minimum(clear["wall"], clear["obstacle"]), clear["robot"]),
        "collision_wall": hit["wall"], "collision_obstacle": hit["obstacle"], "collision_robot": hit["robot"],
        "collision": jnp.any(collided), "stuck": jnp.any(stuck), "goal_reached": goal,
        "timeout": truncated | target_timeout, "goals": s.goals, "path_timeouts": s.timeouts,
        "clipped": applied != action, "d_centroid_target": d_ct, "final_obs": obs,
    })
    return obs, s, reward, terminated, truncated, info
