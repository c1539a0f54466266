"""filter.prediction: scan -- the velocities of the filter's points from the robot's own last k scans.

Beyond the paper, like the oracle (`shield.oracle_velocities`), but from nothing a robot would not have
on board: its pose (the paper assumes localisation) and its own observations, this step's and those of
the last k = track_steps steps. The memory, `Track`, is each robot's last k scans' returns (with
dodge_rays also their poses and ranges) and its neighbours' last positions, in the world frame.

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
- With filter.dodge_rays, every obstacle return too (`ray_velocities`, for the dodge): the scan is cut
  into bodies (runs of neighbouring returns closer than `track_gap`), and a body moves when it stands
  where the scan of k steps ago saw through (free space: both rays of that scan on either side of the
  return reached beyond it, by `track_free` plus half the gap between their own returns, the most a
  90-degree corner between them can bulge out; or neither hit anything). Its velocity is the displacement of its returns'
  centroid from the nearest body of that scan, over k dt; every return on it gets it. Static surfaces
  stand where the old scan saw them, whatever the robot did, and get 0; so do bodies moving away (they
  stand where the old scan saw the body), as in the paper. A body the old scan did not see, or one that
  "moved" faster than `track_max_speed` (a wrong match), gets 0 too.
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
    # with dodge_rays under the certified check only (`ray_velocities`; None otherwise):
    poses: jax.Array | None = None  # (*B, N, k, 3) where each of those scans was taken
    ranges: jax.Array | None = None  # (*B, N, k, R) and their ranges, neighbours included (they hide what is behind them)
    # with filter.dodge_hold (any prediction; shield.init_track): the dodge's hold, steps left per robot
    hold: jax.Array | None = None  # (*B, N) int32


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


def remember(obs: jax.Array, pose: jax.Array, fp: FilterParams, p: EnvParams, track: Track | None = None,
             hits: jax.Array | None = None) -> Track:
    """One environment's memory after this step; from nothing (an episode's start) when track is None.
    hits: this scan's `returns`, where the caller has them already."""
    now = [returns(obs, pose, p) if hits is None else hits]  # (N, R, 2)
    if fp.dodge_rays and fp.mode == "certified":  # what ray_velocities needs: (N, 3), (N, R)
        now += [pose, obs[:, : p.n_rays]]
    if track is None:
        kept = [jnp.repeat(x[:, None], fp.track_steps, 1) for x in now]
    else:
        kept = [jnp.concatenate([old[:, 1:], x[:, None]], 1) for old, x in zip((track.hits, track.poses, track.ranges), now)]
    return Track(kept[0], perceived_points(obs, pose, p)[0], *kept[1:])


def scan_velocities(obs: jax.Array, pose: jax.Array, track: Track, fp: FilterParams, p: EnvParams, rays: bool = False):
    """(N, 3, 2) velocities of each robot's neighbours and of the body under its nearest obstacle point,
    and the memory for the next step, for one environment. With rays, (N, 3 + R, 2): then each obstacle
    return's (`ray_velocities`, for the dodge with filter.dodge_rays)."""
    nbrs, q = perceived_points(obs, pose, p)  # (N, 2, 2), (N, 2)
    nbr_vel = (nbrs - track.nbrs) / p.dt  # (N, 2, 2)
    d_now = obs[:, column(p, "d_obs")]  # (N,)
    gap = track.hits[:, 0] - pose[:, None, :2]  # (N, R, 2) to the oldest scan's returns
    d_then = jnp.sqrt(jnp.min(jnp.sum(gap * gap, -1), -1))  # (N,) FAR where that scan saw nothing
    u = (d_then - d_now) / (fp.track_steps * p.dt)  # (N,) m/s towards the robot
    approach = (u > fp.track_deadband) & (u < fp.track_max_speed) & (d_now < p.lidar_max)
    ray = (q - pose[:, :2]) / jnp.maximum(d_now, p.lidar_min)[:, None]  # (N, 2) unit; d_now >= lidar_min
    obstacle_vel = jnp.where(approach[:, None], -u[:, None] * ray, 0.0)  # (N, 2)
    vel = [nbr_vel, obstacle_vel[:, None]]
    hits = returns(obs, pose, p)  # (N, R, 2) this scan's returns: the memory's newest, and the rays' now
    if rays:
        vel.append(ray_velocities(hits, track, fp, p))
    return jnp.concatenate(vel, 1), remember(obs, pose, fp, p, track, hits)


def bodies(hits: jax.Array, gap: float):
    """One scan (R, 2), FAR where no return, cut into bodies: runs of neighbouring returns (the ring of
    rays wraps) less than gap apart. Returns each return's body (R,) in 0..R and the bodies' centroids
    (R + 1, 2), FAR where a label holds no return."""
    seen = hits[:, 0] < FAR / 2  # (R,)
    step = jnp.roll(hits, -1, 0) - hits
    link = seen & jnp.roll(seen, -1) & (jnp.sum(step * step, -1) < gap ** 2)  # (R,) ray r joins ray r + 1
    start = ~jnp.roll(link, 1)  # (R,) ray r begins a body
    label = jnp.cumsum(start)  # (R,) 0 before the first start: those rays close the ring's last body
    label = jnp.where(~start[0] & (label == 0), label[-1], label)
    member = (label[:, None] == jnp.arange(hits.shape[0] + 1)) & seen[:, None]  # (R, R + 1)
    count = jnp.sum(member, 0)  # (R + 1,)
    total = jnp.sum(jnp.where(member[..., None], hits[:, None], 0.0), 0)  # (R + 1, 2) elementwise: no TF32 matmul
    centroid = jnp.where(count[:, None] > 0, total / jnp.maximum(count, 1)[:, None], FAR)
    return label, centroid


def ray_velocities(now: jax.Array, track: Track, fp: FilterParams, p: EnvParams) -> jax.Array:
    """(N, R, 2) velocity of the body under each of the robots' obstacle returns now (N, R, 2) (`returns`),
    from the scan of k steps ago in track (the module's docstring); 0 for returns on still bodies."""

    def per_robot(now, then, origin, reach):  # (R, 2), (R, 2), (3,), (R,)
        r = now.shape[0]
        label, centroid = bodies(now, fp.track_gap)
        _, centroid_then = bodies(then, fp.track_gap)
        # the scan k steps ago along the bearing of each return now: the two rays on either side
        rel = now - origin[:2]  # (R, 2)
        dist = jnp.sqrt(jnp.sum(rel * rel, -1) + 1e-12)  # (R,) > 0: FAR for no return
        bearing = jnp.mod(jnp.arctan2(rel[:, 1], rel[:, 0]) - origin[2], 2 * jnp.pi) * (r / (2 * jnp.pi))
        j0 = jnp.floor(bearing).astype(jnp.int32) % r
        j1 = (j0 + 1) % r
        seen = reach < p.lidar_max  # (R,) what that scan hit, neighbours included
        hit_then = origin[:2] + reach[:, None] * ray_directions(origin[2], r)  # (R, 2)
        chord = hit_then[j0] - hit_then[j1]
        bulge = 0.5 * jnp.sqrt(jnp.sum(chord * chord, -1))
        # free: both rays went past the return, by more than a corner between them can bulge; or neither
        # hit anything; or one did, by more than half the way from its hit to the return
        both = seen[j0] & seen[j1] & (jnp.minimum(reach[j0], reach[j1]) > dist + fp.track_free + bulge)
        neither = ~seen[j0] & ~seen[j1] & (dist + fp.track_free < p.lidar_max)
        j = jnp.where(seen[j0], j0, j1)
        edge = hit_then[j] - now
        at_edge = (seen[j0] != seen[j1]) & (reach[j] > dist + fp.track_free + 0.5 * jnp.sqrt(jnp.sum(edge * edge, -1)))
        free = (both | neither | at_edge) & (now[:, 0] < FAR / 2)  # (R,)
        moved = jnp.zeros(r + 1, bool).at[label].max(free)  # (R + 1,) bodies with a return in old free space
        # each body's nearest body k steps ago: its displacement
        gap = centroid[:, None] - centroid_then[None]  # (R + 1, R + 1, 2)
        d2 = jnp.sum(gap * gap, -1)
        nearest = d2 <= jnp.min(d2, -1, keepdims=True)  # one-hot rows (ties: their mean), no gather
        shift = jnp.sum(nearest[..., None] * gap, 1) / jnp.maximum(jnp.sum(nearest, -1), 1)[:, None]  # (R + 1, 2)
        vel = shift / (fp.track_steps * p.dt)
        speed = jnp.sqrt(jnp.sum(vel * vel, -1))
        ok = moved & (speed > fp.track_deadband) & (speed < fp.track_max_speed) & (centroid[:, 0] < FAR / 2)
        return jnp.where(ok[label][:, None], vel[label], 0.0)  # (R, 2)

    return jax.vmap(per_robot)(now, track.hits[:, 0], track.poses[:, 0], track.ranges[:, 0])
