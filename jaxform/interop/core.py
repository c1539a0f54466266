"""jaxform's environment with the safety filter as an option, for the adapters (pettingzoo.py, jaxmarl.py).

The robots are `robot_0 ... robot_{N-1}`; actions (N, 2) are (v, omega) in the env's box. With
`safety_filter` "paper" or "certified" each step first passes the actions through the per-robot NMPC
filter (docs/safety.md), as in training; the reward's deviation term then penalises what it changed.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from flax import struct

from .. import config, env
from ..safety.shield import filter_actions, init_memory


@struct.dataclass
class FilteredState:
    env: Any  # EnvState
    obs: jax.Array  # (N, D): what the filter reads (each robot's own perception)
    memory: dict  # the filter's (shield.init_memory): warm start, last scans


class FilteredEnv:
    """reset(key) -> (obs (N, D), state); step(key, state, actions (N, 2)) -> (obs, state, reward (N,),
    terminated, truncated, info), without auto-reset (the adapters reset as their API says)."""

    def __init__(self, safety_filter: str = "off", filter_config: dict | None = None, **env_config):
        # The config loader's checks: an unknown key or a bad value is one line naming `env.KEY`.
        sections = config.load_dict({"env": env_config, "filter": {"mode": safety_filter, **(filter_config or {})}})
        self.params, self.filter = sections["env"], sections["filter"]
        self.n, self.obs_dim = self.params.n_robots, env.obs_dim(self.params)
        self.agents = [f"robot_{i}" for i in range(self.n)]
        lo, hi = env.action_bounds(self.params)
        self.action_low, self.action_high = np.asarray(lo, np.float32), np.asarray(hi, np.float32)

    def reset(self, key):
        obs, s = env.reset(key, self.params)
        return obs, FilteredState(s, obs, init_memory(self.filter, self.params))

    def step(self, key, state: FilteredState, actions):
        a_safe, memory, finfo = filter_actions(self.filter, self.params, state.env.pose, state.obs, actions, state.memory)
        obs, s, reward, term, trunc, info = env.step_env(key, state.env, a_safe, self.params, actions)
        info = {k: info[k] for k in ("goal_reached", "collision", "stuck", "formation_error", "d_centroid_target",
                                     "min_clearance")} | {"applied_action": a_safe, "filter_changed": finfo["changed"]}
        return obs, FilteredState(s, obs, memory), reward, term, trunc, info
