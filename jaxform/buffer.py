"""A replay buffer inside the compiled program: a ring over a pytree of fixed-size arrays."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Buffer:
    data: dict  # each leaf (capacity, ...)
    pos: jax.Array  # () next write index
    size: jax.Array  # () filled entries


def init(example: dict, capacity: int) -> Buffer:
    data = jax.tree.map(lambda x: jnp.zeros((capacity, *x.shape), x.dtype), example)
    return Buffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def add(buf: Buffer, batch: dict) -> Buffer:
    """Write a batch (leading axis B) at pos, wrapping around. Under jit with the buffer donated,
    the scatter is in place: nothing is copied."""
    cap = jax.tree.leaves(buf.data)[0].shape[0]
    b = jax.tree.leaves(batch)[0].shape[0]
    idx = (buf.pos + jnp.arange(b)) % cap
    data = jax.tree.map(lambda d, x: d.at[idx].set(x), buf.data, batch)
    return Buffer(data, (buf.pos + b) % cap, jnp.minimum(buf.size + b, cap))


def sample(buf: Buffer, key, batch_size: int) -> dict:
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buf.size, 1))
    return jax.tree.map(lambda d: d[idx], buf.data)
