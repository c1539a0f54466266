"""The formation world: pure, jittable, vmappable (gymnax functional API)."""

from .formation import REWARD_TERMS, action_bounds, clearances, clip_action, reset, step, step_env, unicycle
from .observation import TAIL, column, neighbours, obs_dim
from .params import EnvParams, ParamsError, check_env_params
from .state import EnvState, Obstacles

__all__ = ["EnvParams", "EnvState", "Obstacles", "ParamsError", "REWARD_TERMS", "TAIL", "check_env_params",
           "action_bounds", "clearances", "clip_action", "column", "neighbours", "obs_dim", "reset", "step", "step_env",
           "unicycle"]
