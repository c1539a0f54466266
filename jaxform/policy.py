"""Deployment: `jaxform.policy.load(RUN)` returns a jitted act(obs (N, D)) -> (N, 2), the mean action."""

from __future__ import annotations

import os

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


def load_params(run_dir: str, seed: int = 0, checkpoint: int | None = None):
    """The actor parameters of `seed` at the latest checkpoint (or the one saved at iteration `checkpoint`)."""
    from . import train

    sections = train.load_sections(run_dir)
    path = train.latest_checkpoint(run_dir) if checkpoint is None else os.path.join(train.checkpoint_dir(run_dir),
                                                                                   str(checkpoint))
    if path is None or not os.path.isdir(path):
        raise FileNotFoundError(f"no checkpoint {'' if checkpoint is None else checkpoint} in {run_dir}")
    ts = train.restore(path, train.init_seeds(sections))
    return jax.tree.map(lambda x: x[seed], ts.learner.actor), sections


def load(run_dir: str, seed: int = 0):
    """The trained actor of `seed` as a jitted act(obs) -> action; works for any number of robots."""
    params, sections = load_params(run_dir, seed)
    return jax.jit(actor_fn(params, sections))
