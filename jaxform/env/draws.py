"""One random draw per reset, handed out in order.

Each `jax.random` call costs about 150 ns per environment on CPU, whatever its size, and
`step` computes a reset for every environment (auto-reset under vmap is a select). So reset
draws all its uniforms in one call, two 16-bit uniforms per 32-bit word (a resolution of
1.5e-5, 0.15 mm over the arena), and the samplers take them from this stream.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


class Draws:
    def __init__(self, key: jax.Array, n: int):
        bits = jax.random.bits(key, ((n + 1) // 2,), jnp.uint32)
        u16 = jnp.concatenate([bits >> 16, bits & 0xFFFF]).astype(jnp.float32)
        self._u = (u16 + 0.5) / 65536.0  # in (0, 1)
        self._n = n
        self._i = 0

    def uniform(self, shape=(), lo=0.0, hi=1.0) -> jax.Array:
        k = math.prod(shape)
        if self._i + k > self._n:
            raise RuntimeError(f"jaxform internal: reset drew {self._i + k} uniforms, budget {self._n}")
        out = self._u[self._i: self._i + k].reshape(shape)
        self._i += k
        return lo + (hi - lo) * out

    def randint(self, shape, lo, hi) -> jax.Array:
        """Integers in [lo, hi)."""
        return lo + jnp.floor(self.uniform(shape) * (hi - lo)).astype(jnp.int32)
