"""The per-robot NMPC safety filter (paper III-C) and its exact casadi/IPOPT reference."""

from .nmpc import cost, nmpc_filter, nmpc_filter_batch, rollout, shift, solve, solve_batch
from .params import FilterParams, check_filter_params

__all__ = ["FilterParams", "check_filter_params", "cost", "nmpc_filter", "nmpc_filter_batch", "rollout", "shift", "solve", "solve_batch"]
