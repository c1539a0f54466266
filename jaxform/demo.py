"""`python -m jaxform.demo`: roll out the scripted controller in a scenario and write a GIF."""

from __future__ import annotations

import os
import sys
import time

import jax
import numpy as np

from . import config, render
from .rollout import heuristic_policy, rollout


def main(argv=None) -> int:
    ap = config.ArgumentParser(prog="python -m jaxform.demo", description=__doc__)
    ap.add_argument("--config", default="configs/env_stage2.yaml", help="the env section (default %(default)s)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override one config key (repeatable; default: none)")
    ap.add_argument("--steps", type=int, default=300, help="episode length (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="the episode's random seed (default %(default)s)")
    ap.add_argument("--out", default="runs/demo", help="directory of the GIF and PNG (default %(default)s)")
    args = ap.parse_args(argv)
    if args.steps < 1:
        print(f"error: --steps: must be at least 1, got {args.steps}", file=sys.stderr)
        return 2
    try:
        cfg = config.load(args.config, args.set)
    except (config.ConfigError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    p = cfg["env"]
    t0 = time.perf_counter()
    states, infos, dones = jax.jit(rollout, static_argnums=(1, 2, 3))(
        jax.random.PRNGKey(args.seed), p, heuristic_policy(p), args.steps)
    dones = np.asarray(dones)
    end = int(np.argmax(dones)) + 1 if dones.any() else args.steps
    states = jax.tree.map(lambda x: x[: end + 1], states)  # the reset state, then `end` steps
    print(f"rolled out {end} steps in {time.perf_counter() - t0:.1f} s (compile included)")
    os.makedirs(args.out, exist_ok=True)
    gif = render.save_gif(os.path.join(args.out, "episode.gif"), states, p, every=2)
    png = render.save_png(os.path.join(args.out, "first.png"), jax.tree.map(lambda x: x[0], states), p)
    print(f"results: {os.path.abspath(gif)} and {os.path.abspath(png)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
