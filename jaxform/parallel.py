"""Devices and hosts: the training mesh, the training state's shardings, and jax.distributed.

One `jax.jit` program runs every device of every process (JAX's multi-controller SPMD, no pmap, no
launcher of our own). The mesh has two named axes:

    seed   the independent runs (`train.seeds`): learner, replay buffer, RNG split among devices
    env    the E environments of each seed: the rollout and the learner's minibatch split among devices

Environments, observations and filter warm starts are sharded over (seed, env); each seed's learner and
replay buffer are replicated over env. An update samples its minibatch from the replicated buffer and
shards it over env, so the gradients are averaged over env by the compiler's all-reduce (data-parallel
SGD). With one device the mesh is 1 x 1 and the program is the single-device one.
"""

from __future__ import annotations

import math
import os
import re

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from .env.params import ParamsError

AXES = ("seed", "env")


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None) -> None:
    """Start jax.distributed for a multi-process run, before anything touches a device. From the
    arguments, else JAXFORM_COORDINATOR / JAXFORM_NUM_PROCESSES / JAXFORM_PROCESS_ID, else, inside a
    SLURM job of several tasks, from SLURM's variables (JAX's own auto-detection). Nothing otherwise."""
    env = os.environ
    coordinator = coordinator or env.get("JAXFORM_COORDINATOR")
    num_processes = num_processes if num_processes is not None else env.get("JAXFORM_NUM_PROCESSES")
    process_id = process_id if process_id is not None else env.get("JAXFORM_PROCESS_ID")
    if coordinator:
        if num_processes is None or process_id is None:
            raise ParamsError("--coordinator", "needs --num-processes and --process-id (or JAXFORM_NUM_PROCESSES, "
                                               "JAXFORM_PROCESS_ID)")
        jax.distributed.initialize(coordinator, int(num_processes), int(process_id))
    elif int(env.get("SLURM_NTASKS", "1")) > 1 and "SLURM_JOB_ID" in env:
        jax.distributed.initialize()


def is_main() -> bool:
    """The process that writes metrics, configs and evaluations (every process writes its checkpoint shards)."""
    return jax.process_index() == 0


def parse_mesh(spec: str) -> tuple[int, int] | None:
    """"auto" -> None; "SxE" -> (S, E)."""
    if spec == "auto":
        return None
    m = re.fullmatch(r"(\d+)x(\d+)", spec)
    if not m or int(m[1]) < 1 or int(m[2]) < 1:
        raise ParamsError("train.mesh", f"must be auto or SEEDSxENVS device counts like 1x2, got {spec!r}")
    return int(m[1]), int(m[2])


def mesh_shape(spec: str, seeds: int, envs: int, batch_size: int, n_devices: int, n_processes: int = 1):
    """(devices on the seed axis, devices on the env axis), checked against the config."""
    shape = parse_mesh(spec)
    if shape is None:  # every device; seeds split as far as they divide, the rest on env
        s = math.gcd(seeds, n_devices)
        shape = (s, n_devices // s)
    s, e = shape
    if s * e > n_devices or (n_processes > 1 and s * e != n_devices):
        raise ParamsError("train.mesh", f"{s}x{e} needs {s * e} devices, this run has {n_devices}"
                                        + (f" over {n_processes} processes (use them all)" if n_processes > 1 else ""))
    where = f"the mesh's {{}} axis ({s}x{e} devices, train.mesh={spec})"
    if seeds % s:
        raise ParamsError("train.seeds", f"{seeds} must be divisible by the {s} devices of " + where.format("seed"))
    if envs % e:
        raise ParamsError("train.envs", f"{envs} must be divisible by the {e} devices of " + where.format("env"))
    if batch_size % e:
        raise ParamsError("agent.batch_size", f"{batch_size} must be divisible by the {e} devices of "
                          + where.format("env"))
    return s, e


def make_mesh(tc, batch_size: int) -> Mesh:
    """The training mesh over the first S x E devices of the run (all of them by default)."""
    s, e = mesh_shape(tc.mesh, tc.seeds, tc.envs, batch_size, jax.device_count(), jax.process_count())
    return Mesh(np.asarray(jax.devices()[: s * e]).reshape(s, e), AXES)


def state_shardings(ts, mesh: Mesh):
    """NamedShardings for a train.TrainState (arrays or shapes): per-environment parts over (seed, env),
    the learner, the buffer, the RNG and the iteration counter over seed."""
    seed, per_env = NamedSharding(mesh, P("seed")), NamedSharding(mesh, P("seed", "env"))
    every = lambda tree, s: jax.tree.map(lambda _: s, tree)  # noqa: E731
    return ts.replace(learner=every(ts.learner, seed), buffer=every(ts.buffer, seed), key=seed, iteration=seed,
                      env_state=every(ts.env_state, per_env), obs=per_env, memory=every(ts.memory, per_env),
                      episodes=every(ts.episodes, per_env))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def shard_batch(batch, mesh: Mesh | None):
    """A minibatch (B, ...) of one seed split over the env axis (inside vmap(spmd_axis_name="seed"))."""
    if mesh is None or mesh.shape["env"] == 1:
        return batch
    return jax.lax.with_sharding_constraint(batch, NamedSharding(mesh, P("env")))


def host(x) -> np.ndarray:
    """The whole value of a (possibly multi-process) array on this host. A collective when the array is
    not fully addressable: every process must call it."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)
