"""`python -m jaxform.evaluate RUN --protocol goal --episodes 1000`: single-goal trials, vmapped.

Each trial: a random start and target in the run's scenario, mode "single" (the episode ends on the
goal), at most train.eval_steps steps. Outcomes: success (goal), collision, timeout (step limit or
stuck). Writes RUN/eval_goal.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp

from . import env
from .policy import actor_fn, load_params
from .safety.shield import filter_actions


def goal_trials(key, act, p: env.EnvParams, fp, episodes: int, steps: int):
    """Outcome counts of `episodes` single-goal trials of the policy `act` under filter `fp`."""
    p = p.replace(mode="single", max_steps=steps)

    def trial(k):
        k0, k1 = jax.random.split(k)
        obs, s = env.reset(k0, p)
        warm = jnp.zeros((p.n_robots, fp.horizon, 2))

        def body(c, kk):
            obs, s, warm, outcome = c
            a_rl = act(obs)
            a, warm, _ = filter_actions(fp, p, s.pose, obs, a_rl, warm)
            obs, s, _, term, trunc, info = env.step(kk, s, a, p, a_rl)
            this = jnp.select([info["collision"], info["goal_reached"], term | trunc], [2, 1, 3], 0)
            outcome = jnp.where(outcome == 0, this, outcome)  # the first episode's end counts
            return (obs, s, warm, outcome), None

        (_, _, _, outcome), _ = jax.lax.scan(body, (obs, s, warm, jnp.int32(0)), jax.random.split(k1, steps))
        return outcome

    out = jax.vmap(trial)(jax.random.split(key, episodes))
    return {"success": jnp.mean(out == 1), "collision": jnp.mean(out == 2), "timeout": jnp.mean((out == 3) | (out == 0))}


def evaluate_goal(run_dir: str, episodes: int = 1000, seed: int = 0, filter_mode: str | None = None,
                  steps: int | None = None) -> dict:
    params, sections = load_params(run_dir)
    p, fp = sections["env"], sections["filter"]
    if filter_mode:
        fp = fp.replace(mode=filter_mode)
    steps = steps or sections["train"].eval_steps
    t0 = time.perf_counter()
    act = actor_fn(params, sections)
    res = jax.jit(lambda k: goal_trials(k, act, p, fp, episodes, steps))(jax.random.PRNGKey(seed))
    res = {k: float(v) for k, v in res.items()}
    res.update({"protocol": "goal", "episodes": episodes, "steps": steps, "filter": fp.mode, "seed": seed,
                "wall_s": time.perf_counter() - t0})
    with open(os.path.join(run_dir, "eval_goal.json"), "w") as f:
        json.dump(res, f, indent=2)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m jaxform.evaluate", description=__doc__)
    ap.add_argument("run")
    ap.add_argument("--protocol", default="goal", choices=["goal"])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--filter", choices=["paper", "certified", "off"], default=None)
    args = ap.parse_args(argv)
    try:
        res = evaluate_goal(args.run, args.episodes, args.seed, args.filter)
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(res, indent=2))
    print(f"results: {os.path.abspath(os.path.join(args.run, 'eval_goal.json'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
