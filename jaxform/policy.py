"""Deployment: `jaxform.policy.load(RUN)` returns a jitted act(obs (N, D)) -> (N, 2), the mean action."""

from __future__ import annotations

import jax

from .agents import masac
from .agents.networks import squash
from .env import action_bounds


def actor_fn(actor_params, sections):
    """A deterministic policy: the tanh-squashed mean of the shared actor, per robot."""
    p = sections["env"]
    actor, _ = masac.networks(sections["agent"])
    lo, hi = action_bounds(p)

    def act(obs):
        mean, _ = actor.apply(actor_params, obs)
        return squash(mean, lo, hi)

    return act


def load_params(run_dir: str, seed: int = 0):
    from . import train

    sections = train.load_sections(run_dir)
    path = train.latest_checkpoint(run_dir)
    if path is None:
        raise FileNotFoundError(f"no checkpoint in {run_dir}")
    ts = train.restore(path, train.init_seeds(sections))
    return jax.tree.map(lambda x: x[seed], ts.learner.actor), sections


def load(run_dir: str, seed: int = 0):
    """The trained actor of `seed` as a jitted act(obs) -> action; works for any number of robots."""
    params, sections = load_params(run_dir, seed)
    return jax.jit(actor_fn(params, sections))
