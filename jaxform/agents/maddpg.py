"""MADDPG (Lowe et al. 2017), the paper's second learning baseline: deterministic actors, one
centralized critic per robot output, target actor and critic, Gaussian exploration noise, and the
reference code's penalty on the pre-tanh action, which keeps the actor out of tanh's flat tails.

Same interface as masac: init, explore, update; the actor network is masac's (its mean is the
deterministic action), so policy.load and evaluation work unchanged.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from .masac import AgentConfig
from .networks import Actor, CentralCritic, squash


@struct.dataclass
class Learner:
    actor: Any
    critic: Any
    actor_target: Any
    critic_target: Any
    actor_opt: Any
    critic_opt: Any


def networks(c: AgentConfig):
    return Actor(c.actor_hidden), CentralCritic(c.critic_mlp)


def init(key, c: AgentConfig, n_robots: int, obs_dim: int) -> Learner:
    actor, critic = networks(c)
    k_a, k_c = jax.random.split(key)
    pa = actor.init(k_a, jnp.zeros((n_robots, obs_dim)))
    pc = critic.init(k_c, jnp.zeros((n_robots, obs_dim)), jnp.zeros((n_robots, 2)))
    opt = optax.adam(c.lr)
    copy = lambda t: jax.tree.map(jnp.copy, t)  # noqa: E731  own buffers: the state is donated
    return Learner(pa, pc, copy(pa), copy(pc), opt.init(pa), opt.init(pc))


def _act(actor, params, obs, bounds):
    mean, _ = actor.apply(params, obs)
    return squash(mean, *bounds)


def explore(learner: Learner, obs, key, c: AgentConfig, bounds):
    actor, _ = networks(c)
    lo, hi = bounds
    a = _act(actor, learner.actor, obs, bounds)
    return jnp.clip(a + c.explore_std * (hi - lo) * jax.random.normal(key, a.shape), lo, hi)


def update(learner: Learner, batch, key, c: AgentConfig, bounds, iteration=0):  # iteration: SAC's schedule only
    actor, critic = networks(c)
    opt = optax.adam(c.lr)

    def critic_loss(pc):
        a2 = _act(actor, learner.actor_target, batch["next_obs"], bounds)
        y = batch["reward"] + c.gamma * (1.0 - batch["done"][:, None]) * critic.apply(learner.critic_target, batch["next_obs"], a2)
        q = critic.apply(pc, batch["obs"], batch["action"])
        return jnp.mean((q - jax.lax.stop_gradient(y)) ** 2)

    lc, gc = jax.value_and_grad(critic_loss)(learner.critic)
    upd, critic_opt = opt.update(gc, learner.critic_opt, learner.critic)
    pc = optax.apply_updates(learner.critic, upd)

    def actor_loss(pa):
        u, _ = actor.apply(pa, batch["obs"])  # pre-tanh (B, N, 2)
        q = critic.apply(pc, batch["obs"], squash(u, *bounds))
        return -jnp.mean(q) + c.preact_reg * jnp.mean(u ** 2)

    la, ga = jax.value_and_grad(actor_loss)(learner.actor)
    upd, actor_opt = opt.update(ga, learner.actor_opt, learner.actor)
    pa = optax.apply_updates(learner.actor, upd)
    learner = Learner(pa, pc, optax.incremental_update(pa, learner.actor_target, c.tau),
                      optax.incremental_update(pc, learner.critic_target, c.tau), actor_opt, critic_opt)
    return learner, {"critic_loss": lc, "actor_loss": la, "alpha": jnp.zeros(())}
