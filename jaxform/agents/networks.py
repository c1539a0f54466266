"""Networks of the attention MASAC (paper IV-A/B, fig. att) and its baselines.

One actor shared by every robot (so a policy trained with 3 robots runs on 8). Critics see every
robot's observation and action (CTDE) and give one Q per robot. Encoders are shared across robots,
so the critics take any N and are permutation-equivariant over the other agents.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = nn.relu(nn.Dense(h)(x))
        return nn.Dense(self.out)(x)


class Actor(nn.Module):
    """obs (..., D) -> mean and log_std (..., 2) of the pre-tanh Gaussian."""
    hidden: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs):
        out = MLP(self.hidden, 4)(obs)
        mean, log_std = out[..., :2], out[..., 2:]
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


def squash(u, lo, hi):
    """tanh-squash to the control box [lo, hi]."""
    return lo + (jnp.tanh(u) + 1.0) * 0.5 * (hi - lo)


def sample_action(actor_out, key, lo, hi):
    """Reparameterised sample and its log-probability (N, 2) -> (N, 2), (N,), with a stable tanh term."""
    mean, log_std = actor_out
    std = jnp.exp(log_std)
    eps = jax.random.normal(key, mean.shape)
    u = mean + std * eps
    logp = jnp.sum(-0.5 * eps ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), -1)
    # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)): no 0 inside the log.
    logp -= jnp.sum(2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u)), -1)
    logp -= jnp.sum(jnp.log(0.5 * (hi - lo)), -1)
    return squash(u, lo, hi), logp


class AttentionCritic(nn.Module):
    """obs (..., N, D), act (..., N, 2) -> Q (..., N). Per-agent encodings, multi-head attention of
    each agent over the others, [encoding, attention output] -> MLP -> Q_i."""
    hidden: int = 128
    heads: int = 4
    mlp: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs, act):
        x = jnp.concatenate([obs, act], -1)
        e = nn.relu(nn.Dense(self.hidden)(x))  # (..., N, H) encodings
        n = e.shape[-2]
        dh = self.hidden // self.heads
        q = nn.Dense(self.hidden, use_bias=False)(e).reshape(*e.shape[:-1], self.heads, dh)
        k = nn.Dense(self.hidden, use_bias=False)(e).reshape(*e.shape[:-1], self.heads, dh)
        v = nn.relu(nn.Dense(self.hidden)(e)).reshape(*e.shape[:-1], self.heads, dh)
        logits = jnp.einsum("...ihd,...jhd->...hij", q, k) / jnp.sqrt(dh)  # (..., heads, N, N)
        logits = jnp.where(jnp.eye(n, dtype=bool), -1e9, logits)  # attend to the others only
        w = jax.nn.softmax(logits, -1)
        z = jnp.einsum("...hij,...jhd->...ihd", w, v).reshape(*e.shape)  # (..., N, H)
        return MLP(self.mlp, 1)(jnp.concatenate([e, z], -1))[..., 0]


class CentralCritic(nn.Module):
    """The MASAC/MADDPG baseline: Q_i from [own obs, own action, all obs and actions] by an MLP."""
    mlp: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs, act):
        n = obs.shape[-2]
        joint = jnp.concatenate([obs, act], -1).reshape(*obs.shape[:-2], -1)  # (..., N (D + 2))
        joint = jnp.broadcast_to(joint[..., None, :], (*obs.shape[:-2], n, joint.shape[-1]))
        own = jnp.concatenate([obs, act], -1)
        return MLP(self.mlp, 1)(jnp.concatenate([own, joint], -1))[..., 0]


class TwinCritic(nn.Module):
    """Two independent critics of the same kind: Q (2, ..., N)."""
    kind: str = "attention"
    hidden: int = 128
    heads: int = 4
    mlp: Sequence[int] = (256, 256)

    @nn.compact
    def __call__(self, obs, act):
        make = (lambda: AttentionCritic(self.hidden, self.heads, self.mlp)) if self.kind == "attention" \
            else (lambda: CentralCritic(self.mlp))
        return jnp.stack([make()(obs, act), make()(obs, act)])
