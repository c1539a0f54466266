"""The `train:` and `agent:` config sections and their checks."""

from __future__ import annotations

from flax import struct

from .agents.masac import AgentConfig
from .env.params import ParamsError
from .parallel import parse_mesh


@struct.dataclass
class TrainConfig:
    seeds: int = struct.field(pytree_node=False, default=1)  # independent runs, vmapped
    envs: int = struct.field(pytree_node=False, default=16)  # E parallel environments per seed
    iterations: int = struct.field(pytree_node=False, default=2000)  # each adds E transitions
    segment: int = struct.field(pytree_node=False, default=250)  # iterations per compiled call
    updates_per_iteration: int = struct.field(pytree_node=False, default=1)  # G
    warmup: int = struct.field(pytree_node=False, default=2000)  # random-action transitions first
    buffer_size: int = struct.field(pytree_node=False, default=100_000)
    seed: int = struct.field(pytree_node=False, default=0)
    out: str = struct.field(pytree_node=False, default="runs")
    name: str = struct.field(pytree_node=False, default="")
    init_from: str = struct.field(pytree_node=False, default="")  # a run whose agents this one starts from
    eval_episodes: int = struct.field(pytree_node=False, default=200)  # single-goal trials at the end
    eval_steps: int = struct.field(pytree_node=False, default=500)
    # a stuck robot also ends a single-goal test (training episodes: env.stuck_ends); off, as the paper's
    # tests (jaxform/protocols.py)
    eval_stuck_ends: bool = struct.field(pytree_node=False, default=False)
    keep_checkpoints: int = struct.field(pytree_node=False, default=2)  # full states kept (0: all)
    # devices on the (seed, env) mesh: "auto" (all of them, seeds split as far as they divide) or "SxE"
    mesh: str = struct.field(pytree_node=False, default="auto")


def check_train(c: TrainConfig) -> TrainConfig:
    def req(ok, key, reason):
        if not ok:
            raise ParamsError("train." + key, reason)

    for k in ("seeds", "envs", "iterations", "segment", "buffer_size"):
        req(getattr(c, k) >= 1, k, "must be at least 1")
    req(c.iterations % c.segment == 0, "segment", f"must divide train.iterations ({c.iterations})")
    req(c.updates_per_iteration >= 0, "updates_per_iteration", "must be non-negative")
    req(c.warmup >= 0, "warmup", "must be non-negative")
    req(c.keep_checkpoints >= 0, "keep_checkpoints", "must be non-negative (0 keeps all)")
    parse_mesh(c.mesh)  # the syntax here; the device counts once the devices are known (parallel.make_mesh)
    req(c.buffer_size >= c.envs, "buffer_size", "must hold at least one iteration of transitions")
    return c


def check_agent(c: AgentConfig) -> AgentConfig:
    def req(ok, key, reason):
        if not ok:
            raise ParamsError("agent." + key, reason)

    req(c.algorithm in ("masac", "maddpg"), "algorithm", "must be masac or maddpg")
    req(c.critic in ("attention", "central"), "critic", "must be attention or central")
    req(c.algorithm == "masac" or c.critic == "central", "critic", "maddpg uses the central critic")
    req(c.critic_hidden % c.heads == 0, "heads", "must divide agent.critic_hidden")
    req(0 < c.gamma < 1, "gamma", "must be in (0, 1)")
    req(0 < c.tau <= 1, "tau", "must be in (0, 1]")
    req(c.lr > 0, "lr", "must be positive")
    req(c.batch_size >= 1, "batch_size", "must be at least 1")
    req(c.preact_reg >= 0, "preact_reg", "must be non-negative (0: no penalty)")
    req(c.target_entropy_iterations >= 0, "target_entropy_iterations", "must be non-negative (0: a constant target)")
    return c
