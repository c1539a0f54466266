"""Scanned episodes for rendering, demos and checks: one compiled loop, states stacked on time."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from . import env
from .env.observation import column


def heuristic_policy(p: env.EnvParams) -> Callable:
    """A scripted, observation-only controller: steer each robot at the centroid's target.

    Not a learned policy; it gives demos, tests and evaluation bookkeeping a known behaviour.
    """
    i_d, i_a = column(p, "d_target"), column(p, "a_target")

    def act(obs):  # (N, D) -> (N, 2)
        bearing = obs[:, i_a]
        v = p.v_max * jnp.clip(obs[:, i_d], 0.0, 1.0) * jnp.cos(bearing).clip(0.0, 1.0)
        return jnp.stack([v, jnp.clip(2.0 * bearing, -p.w_max, p.w_max)], -1)

    return act


def rollout(key, p: env.EnvParams, act: Callable, n_steps: int):
    """Run `act(obs) -> action` for n_steps from a reset. Returns (states, infos, dones), time-major.

    The first entry is the reset state; the episode auto-resets after a done, so callers that
    want one episode cut at the first done.
    """
    k_reset, k_steps = jax.random.split(key)
    obs, state = env.reset(k_reset, p)

    def body(carry, k):
        obs, state = carry
        obs2, state2, reward, term, trunc, info = env.step(k, state, act(obs), p)
        return (obs2, state2), (state2, info, term | trunc)

    _, (states, infos, dones) = jax.lax.scan(body, (obs, state), jax.random.split(k_steps, n_steps))
    states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), state, states)
    return states, infos, dones
