"""Batch-level auto-reset: a few resets per step, shared by the environments that ended.

Under vmap, `step`'s auto-reset is a select, so every environment pays for a reset (its random
draws and a second lidar scan) at every step, although only a few end. `optimistic_step` steps B
environments without resetting them, computes M = B // reset_ratio resets, and hands them to the
environments that ended, in order (the technique of Craftax's OptimisticResetVecEnvWrapper).
When more than M end in one step, some of them start from the same reset; `info["reset_shared"]`
says when. Each environment still gets a valid, freshly sampled start.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from .formation import reset, step_env
from .params import EnvParams
from .state import EnvState


def optimistic_step(key: chex.PRNGKey, state: EnvState, action: jax.Array, params: EnvParams, reset_ratio: int,
                    action_rl: jax.Array | None = None):
    """`step` for a batch: state has a leading (B,) axis, action is (B, N, 2). Returns the batched
    (obs (B, N, D), state, reward (B, N), terminated (B,), truncated (B,), info)."""
    b = action.shape[0]
    if reset_ratio < 1 or b % reset_ratio:
        raise ValueError(f"reset_ratio: must divide the batch size {b}, got {reset_ratio}")
    m = b // reset_ratio
    k_step, k_reset = jax.random.split(key)
    rl = None if action_rl is None else 0
    obs, s, reward, term, trunc, info = jax.vmap(step_env, (0, 0, 0, None, rl))(
        jax.random.split(k_step, b), state, action, params, action_rl)
    done = term | trunc  # (B,)
    obs_new, s_new = jax.vmap(reset, (0, None))(jax.random.split(k_reset, m), params)
    which = (jnp.cumsum(done) - 1) % m  # (B,) the k-th environment to end takes reset k mod M

    def pick(fresh, old):
        keep = done.reshape((b,) + (1,) * (old.ndim - 1))
        return jnp.where(keep, fresh[which], old)

    s = jax.tree.map(pick, s_new, s)
    obs = pick(obs_new, obs)
    info = {**info, "reset_shared": jnp.sum(done) > m}
    return obs, s, reward, term, trunc, info
