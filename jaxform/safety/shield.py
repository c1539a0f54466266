"""The safety filter between the policy and a batch of environments: what each robot has, in, safe
actions out.

The filter reads no privileged information: the robot's own pose, its two neighbours' positions
(from the observation's relative distances and bearings) and the nearest obstacle point of its own
lidar scan (the observation's d_obs, a_obs), held fixed over the horizon as in the paper.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..env.observation import perceived_points
from ..env.params import EnvParams
from .certify import certify
from .nmpc import nmpc_filter_batch
from .params import FilterParams


def filter_actions(fp: FilterParams, p: EnvParams, pose, obs, a_rl, warm):
    """The filter for a batch of environments: pose (*B, N, 3), obs (*B, N, D), a_rl (*B, N, 2),
    warm (*B, N, T, 2), with any leading batch dims B (none for one environment). All B x N robots
    are solved as one batch, so the gated solver can compact its exact solves across environments.
    Returns (a_safe (*B, N, 2), warm (*B, N, T, 2), info)."""
    lead = pose.shape[:-1]  # (*B, N)
    flat = lambda v: v.reshape((-1,) + v.shape[len(lead):])  # noqa: E731
    pose, obs, a_rl, warm = flat(pose), flat(obs), flat(a_rl), flat(warm)
    if fp.mode == "off":
        zero = jnp.zeros(a_rl.shape[:1])
        a_safe, info = a_rl, {"changed": zero > 0, "delta": jnp.zeros_like(a_rl), "cost": zero, "residual": zero,
                              "horizon": jnp.broadcast_to(pose[:, None, :2], (pose.shape[0], fp.horizon + 1, 2)),
                              "exact": zero > 0, "overflow": zero > 0}
    else:
        n = lead[-1]  # perceived_points works per environment; robots in one env are consecutive rows
        nbrs, obstacle = jax.vmap(lambda o, x: perceived_points(o, x, p))(obs.reshape((-1, n) + obs.shape[1:]),
                                                                        pose.reshape(-1, n, 3))
        a_safe, warm, info = nmpc_filter_batch(fp, pose, nbrs.reshape(-1, 2, 2), obstacle.reshape(-1, 2), a_rl, warm)
        if fp.mode == "certified":
            a_safe, fallback = jax.vmap(lambda a, r: certify(a, r, fp))(a_safe, obs[:, : p.n_rays])
            delta = jnp.abs(a_safe - a_rl)
            info = {**info, "fallback": fallback, "delta": delta, "changed": jnp.max(delta, -1) > fp.changed_tol}
    unflat = lambda v: v.reshape(lead + v.shape[1:])  # noqa: E731
    return unflat(a_safe), unflat(warm), jax.tree.map(unflat, info)
