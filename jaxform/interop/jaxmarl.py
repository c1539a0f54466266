"""JaxMARL's MultiAgentEnv over jaxform's env: `make(**env_config)`, jittable and vmappable.

    from jaxform.interop.jaxmarl import make
    e = make(n_robots=3, safety_filter="certified")
    obs, state = e.reset(key)                                   # {"robot_0": (D,), ...}
    obs, state, rewards, dones, infos = e.step(key, state, actions)   # dones["__all__"]; auto-reset

`step` is JaxMARL's own: `step_env` then a reset where `dones["__all__"]`. The robots end an episode
together, so every robot's done equals `__all__`.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxmarl.environments import spaces
from jaxmarl.environments.multi_agent_env import MultiAgentEnv

from .core import FilteredEnv


def make(safety_filter: str = "off", filter_config: dict | None = None, **env_config) -> "FormationMARL":
    return FormationMARL(safety_filter, filter_config, **env_config)


class FormationMARL(MultiAgentEnv):
    def __init__(self, safety_filter="off", filter_config=None, **env_config):
        self.core = FilteredEnv(safety_filter, filter_config, **env_config)
        super().__init__(num_agents=self.core.n)
        self.agents = list(self.core.agents)
        obs_space = spaces.Box(-jnp.inf, jnp.inf, (self.core.obs_dim,), jnp.float32)
        act_space = spaces.Box(self.core.action_low, self.core.action_high, (2,), jnp.float32)
        self.observation_spaces = {a: obs_space for a in self.agents}
        self.action_spaces = {a: act_space for a in self.agents}

    @property
    def name(self) -> str:
        return "jaxform_formation"

    @property
    def agent_classes(self) -> dict:
        return {"robot": self.agents}

    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key):
        obs, state = self.core.reset(key)
        return self._per_agent(obs), state

    def step_env(self, key, state, actions):
        a = jnp.stack([actions[ag] for ag in self.agents])  # (N, 2)
        obs, state, reward, term, trunc, info = self.core.step(key, state, a)
        done = term | trunc
        dones = {ag: done for ag in self.agents} | {"__all__": done}
        return self._per_agent(obs), state, self._per_agent(reward), dones, info

    def get_obs(self, state):
        return self._per_agent(state.obs)

    def _per_agent(self, x):
        return {ag: x[i] for i, ag in enumerate(self.agents)}
