"""The safety filter between the policy and one environment: what each robot has, in, safe actions out.

The filter reads no privileged information: the robot's own pose, its two neighbours' positions
(from the observation's relative distances and bearings) and the nearest obstacle point of its
own lidar scan (the observation's d_obs, a_obs).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..env.observation import column
from ..env.params import EnvParams
from .certify import certify
from .nmpc import nmpc_filter
from .params import FilterParams


def perceived_points(obs: jax.Array, pose: jax.Array, p: EnvParams):
    """(N, 2, 2) neighbour positions and (N, 2) nearest obstacle point, from each robot's observation."""
    def at(d, a):
        ang = pose[:, 2] + obs[:, column(p, a)]
        r = obs[:, column(p, d)]
        return pose[:, :2] + r[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)

    nbrs = jnp.stack([at("d_nbr_prev", "a_nbr_prev"), at("d_nbr_next", "a_nbr_next")], 1)
    return nbrs, at("d_obs", "a_obs")


def filter_actions(fp: FilterParams, p: EnvParams, pose, obs, a_rl, warm):
    """Per-robot filter for one environment: pose (N, 3), obs (N, D), a_rl (N, 2), warm (N, T, 2)."""
    if fp.mode == "off":
        zero = jnp.zeros(a_rl.shape[:1])
        return a_rl, warm, {"changed": zero > 0, "delta": jnp.zeros_like(a_rl), "cost": zero, "residual": zero,
                            "horizon": jnp.broadcast_to(pose[:, None, :2], (pose.shape[0], fp.horizon + 1, 2))}
    nbrs, obstacle = perceived_points(obs, pose, p)
    a_safe, warm, info = jax.vmap(lambda x, n, o, a, w: nmpc_filter(fp, x, n, o, a, w))(pose, nbrs, obstacle, a_rl, warm)
    if fp.mode == "certified":
        a_safe, fallback = jax.vmap(lambda a, r: certify(a, r, fp))(a_safe, obs[:, : p.n_rays])
        delta = jnp.abs(a_safe - a_rl)
        info = {**info, "fallback": fallback, "delta": delta, "changed": jnp.max(delta, -1) > fp.changed_tol}
    return a_safe, warm, info
