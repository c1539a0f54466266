"""Everything in the formation world that changes during an episode."""

from __future__ import annotations

import jax
from flax import struct


@struct.dataclass
class Obstacles:
    """Fixed-size masked obstacle arrays; the slot counts come from EnvParams."""

    circle_pos: jax.Array  # (C, 2) static cylinders
    circle_r: jax.Array  # (C,)
    circle_mask: jax.Array  # (C,) bool
    seg_a: jax.Array  # (S, 2) box sides and wall sections
    seg_b: jax.Array  # (S, 2)
    seg_mask: jax.Array  # (S,) bool
    # (S,) bool: the side of a closed rectangle (a box, a wall section) whose four sides are the slots
    # 4k..4k+3, counter-clockwise; a sensor inside or on one reads the minimum range (docs/env.md)
    seg_rect: jax.Array
    dyn_pos: jax.Array  # (M, 2) dynamic cylinders
    dyn_vel: jax.Array  # (M, 2) m/s
    dyn_r: jax.Array  # (M,)
    dyn_mask: jax.Array  # (M,) bool


@struct.dataclass
class EnvState:
    pose: jax.Array  # (N, 3) x, y, theta
    prev_action: jax.Array  # (N, 2) the action last applied (the filtered one)
    d_ref: jax.Array  # () reference distance to each neighbour
    targets: jax.Array  # (P, 2) centroid targets; one row unless mode is "path"
    target_idx: jax.Array  # () index of the current target
    obstacles: Obstacles
    step: jax.Array  # () steps in this episode
    target_step: jax.Array  # () steps spent on the current target
    stuck: jax.Array  # (N,) consecutive steps with displacement below stuck_dist
    goals: jax.Array  # () targets reached in this episode
    timeouts: jax.Array  # () path targets given up after target_steps

    @property
    def target(self) -> jax.Array:
        return self.targets[self.target_idx]
