"""Draw a state or an episode to PNG and GIF with matplotlib (host side, never jitted).

Shows the arena and obstacles, the robots with headings, lidar rays and neighbour links, the
target(s), the centroid's trail and, when given, the safety filter's predicted horizon.
"""

from __future__ import annotations

import io
import os
from typing import Optional

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from .env.geometry import ray_directions  # noqa: E402
from .env.observation import scan  # noqa: E402
from .env.params import EnvParams  # noqa: E402
from .env.state import EnvState  # noqa: E402

ROBOT_COLOURS = plt.get_cmap("tab10").colors


def _index(tree, t):
    return jax.tree.map(lambda x: np.asarray(x[t]), tree)


def draw_state(ax, state: EnvState, p: EnvParams, trail: Optional[np.ndarray] = None,
               horizon: Optional[np.ndarray] = None, show_rays: bool = True, title: str = ""):
    """Draw one (unbatched) state on a matplotlib axis. horizon: (N, T+1, 2) predicted positions."""
    s = jax.tree.map(np.asarray, state)
    h = p.arena_half
    ax.clear()
    ax.set_xlim(-h - 0.2, h + 0.2)
    ax.set_ylim(-h - 0.2, h + 0.2)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.add_patch(plt.Rectangle((-h, -h), 2 * h, 2 * h, fill=False, lw=3, ec="k"))
    o = s.obstacles
    for c, r, m in zip(o.circle_pos, o.circle_r, o.circle_mask):
        if m:
            ax.add_patch(plt.Circle(c, r, color="0.45"))
    for a, b, m in zip(o.seg_a, o.seg_b, o.seg_mask):
        if m:
            ax.plot([a[0], b[0]], [a[1], b[1]], color="0.3", lw=3, solid_capstyle="round")
    for c, r, v, m in zip(o.dyn_pos, o.dyn_r, o.dyn_vel, o.dyn_mask):
        if m:
            ax.add_patch(plt.Circle(c, r, color="tab:orange", alpha=0.8))
            ax.arrow(c[0], c[1], v[0], v[1], width=0.02, color="tab:orange")

    # Targets: the current one filled, the rest of a path hollow.
    for i, t in enumerate(s.targets):
        cur = i == int(s.target_idx)
        ax.add_patch(plt.Circle(t, p.goal_radius, color="tab:red", fill=cur, alpha=0.7 if cur else 0.4, lw=1.5))
    xy = s.pose[:, :2]
    n = xy.shape[0]
    if trail is not None and len(trail) > 1:
        ax.plot(trail[:, 0], trail[:, 1], "--", color="tab:purple", lw=1)
    ax.plot(*xy.mean(0), "x", color="tab:purple", ms=8, mew=2)

    if show_rays:
        ranges = np.asarray(jax.jit(scan, static_argnums=1)(state, p))  # (N, R)
        for i in range(n):
            dirs = np.asarray(ray_directions(s.pose[i, 2], p.n_rays))
            ends = xy[i] + ranges[i][:, None] * dirs
            for e, r in zip(ends, ranges[i]):
                ax.plot([xy[i, 0], e[0]], [xy[i, 1], e[1]], color=ROBOT_COLOURS[i % 10], lw=0.3,
                        alpha=0.25 if r >= p.lidar_max else 0.6)
    for i in range(n):
        j = (i + 1) % n
        ax.plot([xy[i, 0], xy[j, 0]], [xy[i, 1], xy[j, 1]], color="tab:green", lw=1, alpha=0.7)
    if horizon is not None:
        for i in range(n):
            ax.plot(horizon[i, :, 0], horizon[i, :, 1], ".-", color=ROBOT_COLOURS[i % 10], ms=2, lw=0.8)
    for i in range(n):
        x, y, th = s.pose[i]
        ax.add_patch(plt.Circle((x, y), p.robot_radius, color=ROBOT_COLOURS[i % 10]))
        ax.plot([x, x + 0.25 * np.cos(th)], [y, y + 0.25 * np.sin(th)], "k-", lw=1.5)
    ax.set_title(title or state_title(s), fontsize=9)


def state_title(s) -> str:
    return f"step {int(s.step)}  d_ref {float(s.d_ref):.2f} m  goals {int(s.goals)}"


def _figure():
    return plt.subplots(figsize=(5, 5), dpi=80)


def rgb_array(state: EnvState, p: EnvParams, **kw) -> np.ndarray:
    """One (unbatched) state as an (H, W, 3) uint8 frame (PettingZoo's render_mode="rgb_array")."""
    fig, ax = _figure()
    draw_state(ax, state, p, **kw)
    fig.canvas.draw()
    frame = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return frame


def save_png(path: str, state: EnvState, p: EnvParams, **kw) -> str:
    fig, ax = _figure()
    draw_state(ax, state, p, **kw)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def save_gif(path: str, states: EnvState, p: EnvParams, horizons: Optional[np.ndarray] = None,
             every: int = 1, fps: int = 10, show_rays: bool = True, end_label: str = "") -> str:
    """An episode as a GIF. `states` is stacked over time (leading axis T); horizons (T, N, H, 2). The last
    state is always drawn, every `every`-th before it; end_label (the episode's outcome) ends its title."""
    n_t = int(np.asarray(states.step).shape[0])
    centroids = np.asarray(states.pose)[:, :, :2].mean(1)  # (T, 2)
    fig, ax = _figure()
    frames = []
    ts = sorted(set(range(0, n_t, every)) | {n_t - 1})
    for t in ts:
        hz = None if horizons is None else np.asarray(horizons[t])
        s = _index(states, t)
        title = f"{state_title(s)}  → {end_label}" if end_label and t == n_t - 1 else ""
        draw_state(ax, s, p, trail=centroids[: t + 1], horizon=hz, show_rays=show_rays, title=title)
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        buf.seek(0)
        frames.append(Image.open(buf).convert("P", palette=Image.ADAPTIVE))
    plt.close(fig)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 * every / fps / 1), loop=0)
    return path
