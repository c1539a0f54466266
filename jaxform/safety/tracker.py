"""filter.prediction: scan -- the velocities of the filter's points from the robot's own last k scans.

Beyond the paper, like the oracle (`shield.oracle_velocities`), but from nothing a robot would not have
on board: its pose (the paper assumes localisation) and its own observations, this step's and those of
the last k = track_steps steps. The memory, `Track`, is each robot's last k scans' returns and its
neighbours' last positions, in the world frame.

- Neighbours: their perceived positions, differenced over one step.
- The body under the nearest obstacle point: it comes closer at the rate its distance shrinks beyond
  what the scan of k steps ago explains,

      u = (min_j |x_t - h_j| - d_t) / (k dt),

  the distance from where the robot is now to the nearest of that scan's returns h_j, less the nearest
  range now. For a static surface both terms sample the same surface, so u is ~0 whatever the robot
  did; a body that moved u k dt towards the robot gives u. The samples differ: 40 rays are 9 degrees
  apart, and on a 0.2 m cylinder 1.2 m away the nearest return can lie 2 cm behind the nearest point
  (by the geometry), depending on where the rays fall, more at a box's corner. Over one step that is
  0.2 m/s of noise, as fast as the dynamic obstacles; over k steps it is k times less. In an episode's
  first k steps the oldest scan is younger than k steps, so u reads slower than it is.
- The estimate is sent as a velocity along the ray, towards the robot: the NMPC and the dodge predict
  the body coming straight on (the scan does not resolve its motion across the ray). Approaches slower
  than `track_deadband` (sampling noise) or faster than `track_max_speed` (the nearest point jumped to
  another body), and bodies moving away, count as standing still, as in the paper.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from ..env.geometry import ray_directions
from ..env.observation import column, perceived_points
from ..env.params import EnvParams
from .params import FilterParams

FAR = 1e3  # m: where a return that is no obstacle (no hit, or a neighbour) is kept, so min() ignores it


@struct.dataclass
class Track:
    hits: jax.Array  # (*B, N, k, R, 2) the last k scans' obstacle returns, oldest first, world frame; FAR where none
    nbrs: jax.Array  # (*B, N, 2, 2) the last perceived positions of the two neighbours


def returns(obs: jax.Array, pose: jax.Array, p: EnvParams) -> jax.Array:
    """(N, R, 2) one environment's obstacle returns this step, world frame: obs (N, D), pose (N, 3)."""
    ranges = obs[:, : p.n_rays]  # (N, R)
    hits = pose[:, None, :2] + ranges[..., None] * jax.vmap(ray_directions, (0, None))(pose[:, 2], p.n_rays)  # (N, R, 2)
    nbrs, _ = perceived_points(obs, pose, p)
    gap = hits[:, :, None, :] - nbrs[:, None, :, :]  # (N, R, 2, 2)
    # the same returns as the observation's d_obs: no neighbour, no empty ray
    near_nbr = jnp.any(jnp.sum(gap * gap, -1) < p.neighbour_skip ** 2, -1)  # (N, R)
    keep = (ranges < p.lidar_max) & ~near_nbr
    return jnp.where(keep[..., None], hits, FAR)


def remember(obs: jax.Array, pose: jax.Array, fp: FilterParams, p: EnvParams, track: Track | None = None) -> Track:
    """One environment's memory after this step; from nothing (an episode's start) when track is None."""
    now = returns(obs, pose, p)[:, None]  # (N, 1, R, 2)
    if track is None:
        hits = jnp.repeat(now, fp.track_steps, 1)
    else:
        hits = jnp.concatenate([track.hits[:, 1:], now], 1)
    return Track(hits, perceived_points(obs, pose, p)[0])


def scan_velocities(obs: jax.Array, pose: jax.Array, track: Track, fp: FilterParams, p: EnvParams):
    """(N, 3, 2) velocities of each robot's neighbours and of the body under its nearest obstacle point,
    and the memory for the next step, for one environment."""
    nbrs, q = perceived_points(obs, pose, p)  # (N, 2, 2), (N, 2)
    nbr_vel = (nbrs - track.nbrs) / p.dt  # (N, 2, 2)
    d_now = obs[:, column(p, "d_obs")]  # (N,)
    gap = track.hits[:, 0] - pose[:, None, :2]  # (N, R, 2) to the oldest scan's returns
    d_then = jnp.sqrt(jnp.min(jnp.sum(gap * gap, -1), -1))  # (N,) FAR where that scan saw nothing
    u = (d_then - d_now) / (fp.track_steps * p.dt)  # (N,) m/s towards the robot
    approach = (u > fp.track_deadband) & (u < fp.track_max_speed) & (d_now < p.lidar_max)
    ray = (q - pose[:, :2]) / jnp.maximum(d_now, p.lidar_min)[:, None]  # (N, 2) unit; d_now >= lidar_min
    obstacle_vel = jnp.where(approach[:, None], -u[:, None] * ray, 0.0)  # (N, 2)
    return jnp.concatenate([nbr_vel, obstacle_vel[:, None]], 1), remember(obs, pose, fp, p, track)
