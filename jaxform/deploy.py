"""A trained actor with numpy alone: no JAX, no flax, no jaxform (`python -m jaxform.export` copies this file
as DIR/policy.py beside DIR/actor.npz and DIR/params.json).

    import numpy as np, policy
    pi = policy.Policy("DIR")
    obs = pi.observe(scan, pose, neighbours_xy, target, centroid_xy, d_ref, prev_action)   # (D,)
    v, w = pi.act(obs)                                                                     # (2,)

A run trained with env.observe_stuck also needs `stuck_count=` (the robot's consecutive steps that moved
it less than stuck_dist, params.json's `stuck_dist` and `stuck_steps`).

`observe` builds one robot's observation (docs/env.md's 52 columns for 40 rays) from what the robot has:
its lidar scan, its pose, its two ring neighbours' positions, the target, the formation's centroid,
d_ref and the action it applied last. `act` is the actor's deterministic action (the tanh-squashed mean),
equal to jaxform.policy's jitted one to 1e-5 (tests/test_export.py). Batches work too: obs (N, D).
"""

from __future__ import annotations

import json
import os

import numpy as np


def wrap_angle(a):
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


class Policy:
    def __init__(self, directory: str):
        w = np.load(os.path.join(directory, "actor.npz"))
        n = len([k for k in w.files if k.startswith("kernel_")])
        self.layers = [(w[f"kernel_{i}"], w[f"bias_{i}"]) for i in range(n)]
        self.lo, self.hi = w["action_low"], w["action_high"]
        with open(os.path.join(directory, "params.json")) as f:
            self.params = json.load(f)

    def act(self, obs):
        """obs (..., D) -> (v, omega) (..., 2), float32 like the trained network."""
        x = np.asarray(obs, np.float32)
        for i, (k, b) in enumerate(self.layers):
            x = x @ k + b
            if i < len(self.layers) - 1:
                x = np.maximum(x, 0.0)
        return self.lo + (np.tanh(x[..., :2]) + 1.0) * 0.5 * (self.hi - self.lo)

    def points(self, obs, pose):
        """(3, 2) what the safety filter avoids, from a robot's observation and pose: its two ring neighbours
        and the nearest obstacle point (jaxform.env.observation.perceived_points)."""
        r, pose = self.params["n_rays"], np.asarray(pose, np.float64)
        tail = np.asarray(obs, np.float64)[r:]
        pairs = [(tail[0], tail[1]), (tail[2], tail[3]), (tail[7], tail[8])]  # d_nbr_prev, d_nbr_next, d_obs
        return np.array([pose[:2] + d * np.array([np.cos(pose[2] + a), np.sin(pose[2] + a)]) for d, a in pairs])

    def observe(self, scan, pose, neighbours_xy, target, centroid_xy, d_ref, prev_action, stuck_count=None):
        """One robot's observation: scan (R,) ranges from the heading counter-clockwise, pose (x, y, theta),
        neighbours_xy (2, 2) ring neighbours i-1 and i+1, target (2,), centroid_xy (2,), d_ref, prev_action (2,);
        stuck_count only for a run with env.observe_stuck (and then required)."""
        p = self.params
        scan = np.asarray(scan, np.float32)
        pose, nbrs = np.asarray(pose, np.float64), np.asarray(neighbours_xy, np.float64)

        def relative(point):
            d = np.asarray(point, np.float64) - pose[:2]
            dist = float(np.hypot(d[0], d[1]))
            return dist, (float(wrap_angle(np.arctan2(d[1], d[0]) - pose[2])) if dist > 0 else 0.0)

        (d0, a0), (d1, a1), (dt, at) = relative(nbrs[0]), relative(nbrs[1]), relative(target)
        d_ct = float(np.hypot(*(np.asarray(centroid_xy) - np.asarray(target))))
        # the nearest scan hit that is not a neighbour (hits within neighbour_skip of its centre)
        rel = wrap_angle(np.arange(p["n_rays"]) * (2.0 * np.pi / p["n_rays"]))
        ang = pose[2] + np.arange(p["n_rays"]) * (2.0 * np.pi / p["n_rays"])
        hits = pose[:2] + scan[:, None] * np.stack([np.cos(ang), np.sin(ang)], -1)
        gap2 = ((hits[:, None, :] - nbrs[None]) ** 2).sum(-1)  # (R, 2)
        near = (gap2 < p["neighbour_skip"] ** 2).any(-1)
        masked = np.where((scan < p["lidar_max"]) & ~near, scan, p["lidar_max"])
        d_o = float(masked.min())
        a_o = float(rel[masked <= d_o].min()) if d_o < p["lidar_max"] else 0.0
        tail = [d0, a0, d1, a1, dt, at, d_ct, d_o, a_o, d_ref, prev_action[0], prev_action[1]]
        if p.get("observe_stuck", False) != (stuck_count is not None):
            raise ValueError("stuck_count: give it exactly when the run observes its stuck counter "
                             f"(observe_stuck {p.get('observe_stuck', False)})")
        if stuck_count is not None:
            tail.append(min(stuck_count / p["stuck_steps"], 1.0))
        return np.concatenate([scan, np.asarray(tail, np.float32)]).astype(np.float32)
