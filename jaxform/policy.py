"""Deployment: `jaxform.policy.load(RUN)` returns a jitted act(obs (N, D)) -> (N, 2), the mean action."""

from __future__ import annotations

import os

import jax

from .agents import masac
from .agents.networks import squash
from .config import ConfigError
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
    """The actor parameters of `seed`: from the latest full checkpoint, or from the actors saved at
    iteration `checkpoint` (`RUN/policies/<iteration>`, one per segment)."""
    import orbax.checkpoint as ocp

    from . import train

    sections = train.load_sections(run_dir)
    n = sections["train"].seeds
    if not 0 <= seed < n:
        has = f"{n} trained seeds (0 to {n - 1})" if n > 1 else "1 trained seed (0)"
        raise ConfigError("seed", f"{run_dir} has {has}, got {seed}")
    if checkpoint is None:
        path = train.latest_checkpoint(run_dir)
        if path is None:
            raise FileNotFoundError(f"no checkpoint in {run_dir}")
        # The learner alone: neither the replay buffers (GBs at the paper's budget) nor the environments
        # are read or built.
        actors = train.restore_learner(path, sections).actor
    else:
        path = os.path.join(train.policy_dir(run_dir), str(checkpoint))
        if not os.path.isdir(path):
            raise FileNotFoundError(f"no policy saved at iteration {checkpoint} in {run_dir}")
        like = jax.eval_shape(lambda: train.init_seeds(sections)).learner.actor  # shapes only
        with ocp.StandardCheckpointer() as ck:
            actors = ck.restore(path, like)
    return jax.tree.map(lambda x: x[seed], actors), sections


def load(run_dir: str, seed: int = 0):
    """The trained actor of `seed` as a jitted act(obs) -> action; works for any number of robots."""
    params, sections = load_params(run_dir, seed)
    return jax.jit(actor_fn(params, sections))
