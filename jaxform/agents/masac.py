"""Multi-agent SAC with attention critics (paper IV): losses and one gradient update.

Top-down: the learner state, its init, the three losses (critics, actor, temperature), then the
update that applies them. CTDE: critics take every robot's observation and action; the actor
takes one robot's observation. Per-robot rewards; a robot's Q bootstraps through its own critic.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from .networks import Actor, TwinCritic, sample_action


@struct.dataclass
class AgentConfig:
    algorithm: str = struct.field(pytree_node=False, default="masac")  # masac | maddpg (baseline)
    critic: str = struct.field(pytree_node=False, default="attention")  # attention | central
    actor_hidden: tuple = struct.field(pytree_node=False, default=(256, 256))
    critic_hidden: int = struct.field(pytree_node=False, default=128)
    heads: int = struct.field(pytree_node=False, default=4)
    critic_mlp: tuple = struct.field(pytree_node=False, default=(256, 256))
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = struct.field(pytree_node=False, default=128)
    init_alpha: float = 0.2
    target_entropy: float = -2.0  # per robot: minus the action dimension
    # A schedule: linear from target_entropy to target_entropy_end over the run's first
    # target_entropy_iterations iterations, then held (0: constant). A low target late in training
    # brings the sampled actions close to the mean action the robots execute (docs/training.md).
    target_entropy_end: float = -2.0
    target_entropy_iterations: int = struct.field(pytree_node=False, default=0)
    explore_std: float = 0.1  # MADDPG: Gaussian exploration noise, as a fraction of the control range
    # MADDPG: weight of the mean squared pre-tanh action in the actor loss (Lowe et al.'s code: 1e-3).
    # Without it the deterministic actor saturates (|u| of 11-36 on v after stage 1), where tanh passes no
    # gradient: two of three seeds never moved (3.4% mean success after stage 2; docs/reproduction.md).
    preact_reg: float = 1e-3


@struct.dataclass
class Learner:
    actor: Any
    critic: Any
    critic_target: Any
    log_alpha: jax.Array
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any


def networks(c: AgentConfig):
    return Actor(c.actor_hidden), TwinCritic(c.critic, c.critic_hidden, c.heads, c.critic_mlp)


def optimiser(c: AgentConfig):
    return optax.adam(c.lr)


def init(key, c: AgentConfig, n_robots: int, obs_dim: int) -> Learner:
    actor, critic = networks(c)
    k_a, k_c = jax.random.split(key)
    obs = jnp.zeros((n_robots, obs_dim))
    act = jnp.zeros((n_robots, 2))
    pa = actor.init(k_a, obs)
    pc = critic.init(k_c, obs, act)
    log_alpha = jnp.log(jnp.asarray(c.init_alpha, jnp.float32))  # strong dtype: a weak one retraces
    opt = optimiser(c)
    target = jax.tree.map(jnp.copy, pc)  # its own buffers: the training state is donated
    return Learner(pa, pc, target, log_alpha, opt.init(pa), opt.init(pc), opt.init(log_alpha))


def entropy_target(c: AgentConfig, iteration) -> jax.Array:
    """SAC's entropy target at training iteration `iteration` (counted from this run's start)."""
    if c.target_entropy_iterations == 0:
        return jnp.asarray(c.target_entropy, jnp.float32)
    f = jnp.clip(iteration / c.target_entropy_iterations, 0.0, 1.0)
    return c.target_entropy + f * (c.target_entropy_end - c.target_entropy)


def critic_loss(pc, learner: Learner, batch, key, c: AgentConfig, bounds):
    """Soft Bellman error of both critics; next actions from the current actor (no gradient)."""
    actor, critic = networks(c)
    alpha = jnp.exp(learner.log_alpha)
    keys = jax.random.split(key, batch["obs"].shape[0])
    a2, logp2 = jax.vmap(lambda o, k: sample_action(actor.apply(learner.actor, o), k, *bounds))(batch["next_obs"], keys)
    q_next = critic.apply(learner.critic_target, batch["next_obs"], a2)  # (2, B, N)
    v_next = jnp.min(q_next, 0) - alpha * logp2
    y = batch["reward"] + c.gamma * (1.0 - batch["done"][:, None]) * v_next  # (B, N)
    q = critic.apply(pc, batch["obs"], batch["action"])
    return jnp.mean((q - jax.lax.stop_gradient(y)[None]) ** 2), {"q": jnp.mean(q)}


def actor_loss(pa, learner: Learner, batch, key, c: AgentConfig, bounds):
    """E[alpha log pi(a_i|o_i) - min Q_i(o, a)] with every robot's action from the current actor."""
    actor, critic = networks(c)
    alpha = jnp.exp(learner.log_alpha)
    keys = jax.random.split(key, batch["obs"].shape[0])
    a, logp = jax.vmap(lambda o, k: sample_action(actor.apply(pa, o), k, *bounds))(batch["obs"], keys)
    q = jnp.min(critic.apply(learner.critic, batch["obs"], a), 0)
    return jnp.mean(alpha * logp - q), {"entropy": -jnp.mean(logp)}


def alpha_loss(log_alpha, entropy, target):
    return log_alpha * (entropy - target)


def explore(learner: Learner, obs, key, c: AgentConfig, bounds):
    """Behaviour actions (E, N, 2) for collecting data: samples of the stochastic actor."""
    actor, _ = networks(c)
    return sample_action(actor.apply(learner.actor, obs), key, *bounds)[0]


def update(learner: Learner, batch, key, c: AgentConfig, bounds, iteration=0):
    """One SAC update of critics, actor, temperature and targets at training iteration `iteration` (the
    entropy target's schedule). batch: obs (B, N, D), action (B, N, 2), reward (B, N), next_obs (B, N, D),
    done (B,)."""
    k_c, k_a = jax.random.split(key)
    opt = optimiser(c)
    (lc, aux_c), gc = jax.value_and_grad(critic_loss, has_aux=True)(learner.critic, learner, batch, k_c, c, bounds)
    upd, critic_opt = opt.update(gc, learner.critic_opt, learner.critic)
    learner = learner.replace(critic=optax.apply_updates(learner.critic, upd), critic_opt=critic_opt)
    (la, aux_a), ga = jax.value_and_grad(actor_loss, has_aux=True)(learner.actor, learner, batch, k_a, c, bounds)
    upd, actor_opt = opt.update(ga, learner.actor_opt, learner.actor)
    learner = learner.replace(actor=optax.apply_updates(learner.actor, upd), actor_opt=actor_opt)
    target = entropy_target(c, iteration)
    lal, gal = jax.value_and_grad(alpha_loss)(learner.log_alpha, jax.lax.stop_gradient(aux_a["entropy"]), target)
    upd, alpha_opt = opt.update(gal, learner.alpha_opt, learner.log_alpha)
    critic_target = optax.incremental_update(learner.critic, learner.critic_target, c.tau)
    learner = learner.replace(log_alpha=optax.apply_updates(learner.log_alpha, upd), alpha_opt=alpha_opt,
                              critic_target=critic_target)
    return learner, {"critic_loss": lc, "actor_loss": la, "alpha": jnp.exp(learner.log_alpha),
                     "target_entropy": target, **aux_c, **aux_a}
