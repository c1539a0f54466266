"""The DMPC baseline (paper V-B; Dawood et al. 2023): decentralized MPC, no learning.

Each robot solves its own MPC from its own observation, in its own frame (itself at the origin,
heading 0): it tracks the centroid's target as its own reference and keeps d_ref to its two
neighbours, with a quadratic penalty inside d_safe of the neighbours and of the nearest lidar point.

    min_a  sum_{k=1}^{T} q_goal |p_k - g|^2 + q_form sum_nbrs (|p_k - n_j| - d_ref)^2
           + sum_k |a_k|^2_R + q_avoid sum_{k=0}^{T} max(0, d_safe - d_k)^2   (neighbours, obstacle point)

Neighbours, target and obstacle are held fixed over the horizon (T = 30, the authors' DMPC).
It reuses the filter's solver (`safety.nmpc`): single shooting, projected Nesterov steps with the
diagonal Gauss-Newton preconditioner, started each step from "head for the target" held over T.

The paper's DMPC has collision constraints; a penalty alone collided in 7.6% of trials, because a
penalty summed over the horizon pays a robot to drive fast through a neighbour's zone and out of it
(the cost of standing inside it for 3 s is larger). So the first control is also held to a hard
constraint, `first_step_speed_limit`: toward every lidar return a robot may close at most half the
gap to the collision distance in one step. Two robots that both obey it close at most the whole gap,
so no robot-robot, wall or static-obstacle collision can happen between the rays' hits (a moving
obstacle does not obey it).
`controller(p, c)` returns act(obs (N, D)) -> (N, 2), the interface of a learned policy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from ..env.geometry import dot2
from ..env.observation import column
from ..env.params import EnvParams
from ..safety.nmpc import gauss_newton_diagonal, projected_nesterov, rollout


@struct.dataclass
class DMPCConfig:
    horizon: int = struct.field(pytree_node=False, default=30)
    iterations: int = struct.field(pytree_node=False, default=30)
    q_goal: float = 1.0
    q_form: float = 2.0
    r: tuple = struct.field(pytree_node=False, default=(0.01, 0.01))
    q_avoid: float = 10000.0
    d_safe: float = 0.5  # m between centres: the collision distance 0.255 + room to stop
    step: float = 0.5
    hard_margin: float = 0.01  # m kept beyond collision_dist by the first-step constraint


def local_points(obs, p: EnvParams):
    """From one robot's observation (D,): target (2,), neighbours (2, 2), obstacle point (2,), d_ref."""
    def at(d, a):
        r, ang = obs[column(p, d)], obs[column(p, a)]
        return r * jnp.stack([jnp.cos(ang), jnp.sin(ang)])

    nbrs = jnp.stack([at("d_nbr_prev", "a_nbr_prev"), at("d_nbr_next", "a_nbr_next")])
    return at("d_target", "a_target"), nbrs, at("d_obs", "a_obs"), obs[column(p, "d_ref")]


def cost(a, goal, nbrs, obstacle, d_ref, c: DMPCConfig, dt: float):
    xs = rollout(jnp.zeros(3), a, dt)[:, :2]  # (T+1, 2) in the robot's frame
    g = xs[1:] - goal
    j = c.q_goal * jnp.sum(dot2(g, g))
    for n in range(2):
        gap = xs[1:] - nbrs[n]
        j = j + c.q_form * jnp.sum((jnp.sqrt(dot2(gap, gap) + 1e-12) - d_ref) ** 2)
    return j + c.q_avoid * jnp.sum(intrusion(xs, nbrs, obstacle, c) ** 2) + jnp.sum(a ** 2 * jnp.asarray(c.r))


def intrusion(xs, nbrs, obstacle, c: DMPCConfig):
    """(3, T+1) how far each predicted position is inside d_safe of the neighbours and the obstacle."""
    pts = jnp.concatenate([nbrs, obstacle[None]])
    return jnp.stack([jnp.maximum(c.d_safe - jnp.sqrt(dot2(xs - q, xs - q) + 1e-12), 0.0) for q in pts])


def solve_one(obs, p: EnvParams, c: DMPCConfig):
    """(D,) -> the first control (2,) and the whole sequence (T, 2)."""
    goal, nbrs, obstacle, d_ref = local_points(obs, p)
    lo, hi = jnp.array([p.v_min, -p.w_max]), jnp.array([p.v_max, p.w_max])
    bearing = jnp.arctan2(goal[1], goal[0])
    a0 = jnp.broadcast_to(jnp.clip(jnp.stack([0.5 * p.v_max, bearing]), lo, hi), (c.horizon, 2))
    # Curvature per predicted position: 2 q of the tracking terms, 2 q_avoid where a penalty is active.
    inside = intrusion(rollout(jnp.zeros(3), a0, p.dt)[:, :2], nbrs, obstacle, c) > 0
    h = 2.0 * (c.q_goal + 2.0 * c.q_form) + 2.0 * c.q_avoid * jnp.sum(inside, 0)
    scale = c.step / gauss_newton_diagonal(a0, h, jnp.broadcast_to(2.0 * jnp.asarray(c.r), a0.shape), p.dt)
    grad = jax.grad(cost)
    a = projected_nesterov(lambda y: grad(y, goal, nbrs, obstacle, d_ref, c, p.dt), a0, scale, lo, hi,
                           c.iterations)
    first = a[0].at[0].set(jnp.minimum(a[0, 0], first_step_speed_limit(obs, p, c)))
    return first, a.at[0].set(first)


def first_step_speed_limit(obs, p: EnvParams, c: DMPCConfig):
    """The largest v for which no lidar return comes closer than half its gap to collision_dist.

    A robot moves v dt along its heading (Euler), so the distance to a point at range r and bearing phi
    becomes at least r - v dt cos(phi). Half the gap r - (collision_dist + margin) per robot keeps two
    robots that close in on each other apart; v = 0 is always allowed.
    """
    ranges = obs[: p.n_rays]  # (R,)
    cos = jnp.cos(jnp.arange(p.n_rays) * (2.0 * jnp.pi / p.n_rays))
    gap = jnp.maximum(ranges - (p.collision_dist + c.hard_margin), 0.0)
    cap = jnp.where(cos > 1e-6, 0.5 * gap / (p.dt * jnp.maximum(cos, 1e-6)), jnp.inf)
    return jnp.clip(jnp.min(cap), p.v_min, p.v_max)


def controller(p: EnvParams, c: DMPCConfig = DMPCConfig()):
    """act(obs (N, D)) -> (N, 2): every robot's DMPC, from its own observation only."""
    def act(obs):
        return jax.vmap(lambda o: solve_one(o, p, c)[0])(obs)

    return act
