"""The safety filter between the policy and one environment: what each robot has, in, safe actions out.

The filter reads no privileged information: the robot's own pose, its two neighbours' positions
(from the observation's relative distances and bearings) and the nearest obstacle point of its
own lidar scan (the observation's d_obs, a_obs). The one exception is opt-in: `filter.prediction:
oracle` (beyond the paper, its "oracle model to predict the future locations of nearby moving agents")
also takes the velocities of the bodies under those points from the simulator (`oracle_velocities`).
`filter.prediction: scan` estimates them from the robot's own last k observations instead
(tracker.py), with no privileged information, with `filter.dodge_rays` those of every return too.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..env.observation import neighbours, perceived_points
from ..env.params import EnvParams
from ..env.state import EnvState
from .certify import certify, next_hold
from .nmpc import nmpc_filter_batch
from . import tracker
from .params import FilterParams


ON_BODY = 0.02  # m: a scan point this close to a moving body's surface lies on it (hits are exact in simulation)


def _moving_velocities(state: EnvState, points: jax.Array, p: EnvParams) -> jax.Array:
    """(N, P, 2) velocity of the moving body (a dynamic obstacle, or a robot other than robot i) whose
    surface each of robot i's points (N, P, 2) lies on; 0 on anything else (walls, static obstacles)."""
    pose = state.pose  # (N, 3)
    n = p.n_robots
    vel = state.prev_action[:, :1] * jnp.stack([jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])], -1)  # (N, 2)
    o = state.obstacles
    centres = jnp.concatenate([o.dyn_pos, pose[:, :2]], 0)  # (M+N, 2) the bodies that move
    radii = jnp.concatenate([o.dyn_r, jnp.full((n,), p.robot_radius)], 0)
    body_vel = jnp.concatenate([o.dyn_vel, vel], 0)
    m = o.dyn_pos.shape[0]
    other = jnp.concatenate([jnp.broadcast_to(o.dyn_mask, (n, m)), ~jnp.eye(n, dtype=bool)], 1)  # (N, M+N) not itself
    gap = points[:, :, None, :] - centres[None, None]  # (N, P, M+N, 2)
    surface = jnp.where(other[:, None], jnp.sqrt(jnp.sum(gap * gap, -1) + 1e-12) - radii, jnp.inf)  # (N, P, M+N)
    # One-hot of the closest moving body rather than argmin + gather (cf. nmpc.cheapest), summed
    # elementwise: a GPU's default float32 matmul (TF32) would round the velocities (cf. nmpc.pick).
    near = (surface <= jnp.min(surface, -1, keepdims=True)) & (surface < ON_BODY)  # (N, P, M+N)
    w = near / jnp.maximum(jnp.sum(near, -1, keepdims=True), 1)
    return jnp.sum(w[..., None] * body_vel, -2)  # (N, P, 2)


def oracle_velocities(state: EnvState, obs: jax.Array, p: EnvParams) -> jax.Array:
    """(N, 3, 2) world-frame velocities of each robot's two neighbours and of the body under its
    nearest obstacle point, for one environment. A robot is taken to keep its last applied action's
    speed along its heading; a dynamic obstacle its velocity; anything else (walls, static obstacles)
    stands still. The filter predicts them at constant velocity over its horizon."""
    pose = state.pose  # (N, 3)
    vel = state.prev_action[:, :1] * jnp.stack([jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])], -1)  # (N, 2)
    _, q = perceived_points(obs, pose, p)  # (N, 2) nearest obstacle points
    return jnp.concatenate([vel[neighbours(p.n_robots)], _moving_velocities(state, q[:, None], p)], 1)


def oracle_ray_velocities(state: EnvState, obs: jax.Array, p: EnvParams) -> jax.Array:
    """(N, R, 2) velocity of the moving body under each of the robot's obstacle returns (`tracker.returns`:
    no neighbour, as the observation's nearest obstacle point skips them, and no empty ray; those get 0,
    the neighbours being the NMPC's, with their own check), for the dodge with filter.dodge_rays."""
    return _moving_velocities(state, tracker.returns(obs, state.pose, p), p)


def holds(fp: FilterParams) -> bool:
    """Whether the filter carries the dodge's hold (filter.dodge_hold under the certified check)."""
    return fp.dodge_hold > 0 and fp.mode == "certified" and fp.prediction != "none"


def init_track(fp: FilterParams, p: EnvParams, state: EnvState, obs: jax.Array):
    """The filter's memory at an episode's start, for observations (*B, N, D): the tracker's (its first
    velocities are 0, the paper's fixed points) with fp.prediction "scan", and the dodge's hold (no steps
    left) with filter.dodge_hold; None with neither."""
    track = None
    if fp.prediction == "scan" and fp.mode != "off":
        f = lambda o, x: tracker.remember(o, x, fp, p)  # noqa: E731
        for _ in range(obs.ndim - 2):
            f = jax.vmap(f)
        track = f(obs, state.pose)
    if holds(fp):
        track = (tracker.Track(None, None) if track is None else track).replace(hold=jnp.zeros(obs.shape[:-1], jnp.int32))
    return track


def restart_track(fp: FilterParams, p: EnvParams, track, done: jax.Array, state: EnvState, obs: jax.Array):
    """`track` with a fresh memory (`init_track` of state, obs) wherever done (*B,): an auto-reset
    episode's first scan has nothing to compare with. None stays None."""
    if track is None:
        return None
    fresh = init_track(fp, p, state, obs)
    return jax.tree.map(lambda f, t: jnp.where(done.reshape(done.shape + (1,) * (t.ndim - done.ndim)), f, t), fresh, track)


def point_velocities(fp: FilterParams, p: EnvParams, state: EnvState, obs: jax.Array, track=None):
    """What `filter_actions` needs for `fp.prediction`, and the tracker's memory for the next step:
    (None, track) with the points held fixed (the paper); the oracle's or the tracker's (*B, N, 3, 2)
    velocities for states and observations with leading batch dims B. track: `init_track`, then the
    memory this function returned last step (prediction "scan" only; None otherwise). With
    filter.dodge_rays under the certified check the velocities are (*B, N, 3 + R, 2): the three points',
    then each lidar return's (`oracle_ray_velocities`, or the tracker's `ray_velocities`) for the dodge."""
    if fp.prediction == "none" or fp.mode == "off":
        return None, track
    if (fp.prediction == "scan" or holds(fp)) and track is None:
        raise ValueError(f"filter.prediction={fp.prediction!r} with dodge_hold={fp.dodge_hold} needs the filter's memory "
                         "(the tracker's memory with prediction 'scan', the dodge's hold with dodge_hold): init_track(), "
                         "then the track point_velocities() (and filter_actions) returned at the last step")
    if fp.prediction == "scan":
        rays = fp.dodge_rays and fp.mode == "certified"
        f = lambda o, s, t: tracker.scan_velocities(o, s.pose, t, fp, p, rays)  # noqa: E731
    elif fp.dodge_rays and fp.mode == "certified":  # each return's velocity after the three points, for the dodge
        f = lambda o, s, t: (jnp.concatenate([oracle_velocities(s, o, p), oracle_ray_velocities(s, o, p)], -2), None)  # noqa: E731
    else:
        f = lambda o, s, t: (oracle_velocities(s, o, p), None)  # noqa: E731
    for _ in range(obs.ndim - 2):
        f = jax.vmap(f)
    hold = None if track is None else track.hold
    vel, new = f(obs, state, None if fp.prediction != "scan" else track.replace(hold=None))
    return vel, (track if new is None else new.replace(hold=hold))  # the hold passes on; filter_actions moves it


def dodge_threat(p: EnvParams, pose: jax.Array, obs: jax.Array, velocities: jax.Array):
    """certify's threat for one environment's robots: (pose (N, 3), points (N, P, 2), the velocities of
    the bodies under them (N, P, 2)): the nearest obstacle point (P = 1), or every obstacle return (P = R,
    `tracker.returns`) when velocities carries them (filter.dodge_rays)."""
    if velocities.shape[-2] > 3:
        return pose, tracker.returns(obs, pose, p), velocities[:, 3:]
    return pose, perceived_points(obs, pose, p)[1][:, None], velocities[:, 2:3]


def bounce_walls(fp: FilterParams, p: EnvParams):
    """Where the dodge's predicted points turn back off the arena's walls (`certify.predicted_gap`):
    bounce_inset inside them with filter.dodge_bounce, else None (straight on, through them)."""
    return p.arena_half - fp.bounce_inset if fp.dodge_bounce else None


def certify_dodge(fp: FilterParams, p: EnvParams, a, ranges, threat, hold=None):
    """The certified check with the dodge for a batch of robots (K,): a (K, 2), ranges (K, R), threat
    (`dodge_threat`'s, batched), hold (K,) with filter.dodge_hold. Returns (actions (K, 2), fallback (K,),
    the hold after this step (K,), or None without one)."""
    walls = bounce_walls(fp, p)
    a, fallback = jax.vmap(lambda ai, r, t, h: certify(ai, r, fp, t, walls, h), (0, 0, 0, None if hold is None else 0))(
        a, ranges, threat, hold)
    return a, fallback, None if hold is None else next_hold(hold, fallback, fp)


def filter_actions(fp: FilterParams, p: EnvParams, pose, obs, a_rl, warm, velocities=None, track=None):
    """The filter for a batch of environments: pose (*B, N, 3), obs (*B, N, D), a_rl (*B, N, 2),
    warm (*B, N, T, 2), with any leading batch dims B (none for one environment). All B x N robots
    are solved as one batch, so the gated solver can compact its exact solves across environments.
    velocities (*B, N, 3, 2) or (*B, N, 3 + R, 2): `point_velocities`, required when fp.prediction is not
    "none". track: the memory point_velocities returned, required with filter.dodge_hold; then
    info["track"] is that memory with the hold moved on, to carry to the next step."""
    if fp.mode != "off" and (fp.prediction == "none") != (velocities is None):
        raise ValueError(f"filter.prediction={fp.prediction!r} needs velocities from point_velocities() "
                         "exactly when it is not 'none'")
    if holds(fp) and (track is None or track.hold is None):
        raise ValueError("filter.dodge_hold needs the filter's memory: filter_actions(..., velocities, track) with the "
                         "track point_velocities() returned")
    lead = pose.shape[:-1]  # (*B, N)
    hold = None  # the dodge's hold after this step, with filter.dodge_hold
    flat = lambda v: v.reshape((-1,) + v.shape[len(lead):])  # noqa: E731
    pose, obs, a_rl, warm = flat(pose), flat(obs), flat(a_rl), flat(warm)
    velocities = None if velocities is None else flat(velocities)
    if fp.mode == "off":
        zero = jnp.zeros(a_rl.shape[:1])
        a_safe, info = a_rl, {"changed": zero > 0, "delta": jnp.zeros_like(a_rl), "cost": zero, "residual": zero,
                              "horizon": jnp.broadcast_to(pose[:, None, :2], (pose.shape[0], fp.horizon + 1, 2)),
                              "exact": zero > 0, "overflow": zero > 0}
    else:
        # perceived_points works per environment; robots in one env are consecutive rows
        n = lead[-1]
        nbrs, obstacle = jax.vmap(lambda o, x: perceived_points(o, x, p))(obs.reshape((-1, n) + obs.shape[1:]),
                                                                        pose.reshape(-1, n, 3))
        a_safe, warm, info = nmpc_filter_batch(fp, pose, nbrs.reshape(-1, 2, 2), obstacle.reshape(-1, 2), a_rl, warm,
                                               None if velocities is None or not fp.nmpc_prediction else velocities[:, :3])
        if fp.mode == "certified":
            if velocities is None:
                a_safe, fallback = jax.vmap(lambda a, r: certify(a, r, fp))(a_safe, obs[:, : p.n_rays])
            else:  # the dodge: the nearest obstacle point (or every return) and the velocities of the bodies under them
                threat = jax.vmap(lambda x, o, v: dodge_threat(p, x, o, v))(
                    pose.reshape(-1, n, 3), obs.reshape((-1, n) + obs.shape[1:]), velocities.reshape((-1, n) + velocities.shape[1:]))
                threat = jax.tree.map(lambda v: v.reshape((-1,) + v.shape[2:]), threat)  # (B N, ...)
                a_safe, fallback, hold = certify_dodge(fp, p, a_safe, obs[:, : p.n_rays], threat,
                                                       flat(track.hold) if holds(fp) else None)  # hold (B N,)
            delta = jnp.abs(a_safe - a_rl)
            info = {**info, "fallback": fallback, "delta": delta, "changed": jnp.max(delta, -1) > fp.changed_tol}
    unflat = lambda v: v.reshape(lead + v.shape[1:])  # noqa: E731
    info = jax.tree.map(unflat, info)
    if hold is not None:
        info["track"] = track.replace(hold=unflat(hold))
    return unflat(a_safe), unflat(warm), info
