"""Deployment: `jaxform.policy.load(RUN)` returns a jitted act(obs (N, D)) -> (N, 2), the mean action.

Only the actor's weights are read from the run (`checkpoint.load_actor`); no training state is built.
"""

from __future__ import annotations

import jax

from . import checkpoint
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


def load(run_dir: str, seed: int = 0, checkpoint_iteration: int | None = None):
    """The trained actor of `seed` as a jitted act(obs) -> action; works for any number of robots."""
    params, sections = checkpoint.load_actor(run_dir, seed, checkpoint_iteration)
    return jax.jit(actor_fn(params, sections))
