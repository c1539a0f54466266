"""PettingZoo's ParallelEnv over jaxform's env: `parallel_env(**env_config)`.

    from jaxform.interop.pettingzoo import parallel_env
    e = parallel_env(n_robots=3, safety_filter="certified", render_mode="rgb_array")
    obs, infos = e.reset(seed=0)
    obs, rewards, terminations, truncations, infos = e.step({a: e.action_space(a).sample() for a in e.agents})

One environment, numpy in and out; reset and step are jitted once. The episode ends for every robot at
once (a collision, a stuck robot, the goal in `mode: single`, or `max_steps`), after which `agents` is
empty, as PettingZoo's API asks. A seeded reset gives the JAX env's rollout: the key is PRNGKey(seed),
split once for the reset and once per step.
"""

from __future__ import annotations

import functools

import gymnasium
import jax
import numpy as np
from pettingzoo import ParallelEnv

from .core import FilteredEnv


def parallel_env(render_mode: str | None = None, safety_filter: str = "off", filter_config: dict | None = None,
                 **env_config) -> "FormationParallelEnv":
    return FormationParallelEnv(render_mode, safety_filter, filter_config, **env_config)


class FormationParallelEnv(ParallelEnv):
    metadata = {"name": "jaxform_formation_v0", "render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(self, render_mode=None, safety_filter="off", filter_config=None, **env_config):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: must be None or 'rgb_array', got {render_mode!r}")
        self.core = FilteredEnv(safety_filter, filter_config, **env_config)
        self.render_mode = render_mode
        self.possible_agents = list(self.core.agents)
        self.agents: list[str] = []
        self._reset, self._step = jax.jit(self.core.reset), jax.jit(self.core.step)
        self._key = None
        self._state = None

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        return gymnasium.spaces.Box(-np.inf, np.inf, (self.core.obs_dim,), np.float32)

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return gymnasium.spaces.Box(self.core.action_low, self.core.action_high, dtype=np.float32)

    def reset(self, seed=None, options=None):
        if seed is not None or self._key is None:
            self._key = jax.random.PRNGKey(np.random.SeedSequence().entropy % 2**32 if seed is None else seed)
        self._key, k = jax.random.split(self._key)
        obs, self._state = self._reset(k)
        self.agents = list(self.possible_agents)
        return self._per_agent(np.asarray(obs, np.float32)), {a: {} for a in self.agents}

    def step(self, actions):
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise KeyError(f"actions: no action for {', '.join(missing)}")
        a = np.stack([np.asarray(actions[ag], np.float32).reshape(2) for ag in self.possible_agents])
        self._key, k = jax.random.split(self._key)
        obs, self._state, reward, term, trunc, info = self._step(k, self._state, a)
        term, trunc = bool(term), bool(trunc)
        info = jax.tree.map(np.asarray, info)
        obs = self._per_agent(np.asarray(obs, np.float32))
        rewards = {ag: float(r) for ag, r in zip(self.possible_agents, np.asarray(reward))}
        infos = {ag: {"goal_reached": bool(info["goal_reached"]), "collision": bool(info["collision"]),
                      "formation_error": float(info["formation_error"]),
                      "applied_action": info["applied_action"][i]} for i, ag in enumerate(self.possible_agents)}
        terminations = {ag: term for ag in self.possible_agents}
        truncations = {ag: trunc for ag in self.possible_agents}
        if term or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() without a render_mode: pass render_mode='rgb_array'")
            return None
        from ..render import rgb_array

        return rgb_array(self._state.env, self.core.params)

    def close(self):
        pass

    def _per_agent(self, x):
        return {ag: x[i] for i, ag in enumerate(self.possible_agents)}
