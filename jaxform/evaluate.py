"""`python -m jaxform.evaluate RUN --protocol P`: the paper's evaluation protocols (section V-B).

RUN is a training run directory (its latest checkpoint's actor; of its first trained seed, or of
`--agent-seed S` in a run trained with train.seeds > 1), or `dmpc` / `heuristic` for the controllers that
do not learn (then `--config` gives the env and filter sections). The protocols are in
jaxform/protocols.py, the closed loop and its metrics in jaxform/episodes.py.

Writes RUN/eval/<protocol>_<filter>.json and .md (`_seedS` added for --agent-seed S > 0; jaxform/results.py),
and with --render K the GIFs of K episodes per case.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Callable, Optional

import jax

from . import checkpoint as checkpoint_mod
from . import config as cfg_mod
from . import results
from .episodes import OUTCOME_NAMES, episode_keys, evaluate, replay
from .policy import actor_fn
from .protocols import PROTOCOLS, cases

CONTROLLERS = ("dmpc", "heuristic")


def render_episodes(out_dir: str, act: Callable, protocol: str, p, fp, k: int, seed: int, steps: int, episodes=None,
                    *, stem: str, stuck_ends: bool = False):
    """GIFs of the first k episodes of every case, replayed with the same keys as the evaluation, named
    STEM_CASE_EPISODE.gif: the stem of the evaluation's JSON (protocol, filter, checkpoint, agent seed,
    overrides), so that a render under one filter or seed does not replace another's."""
    from . import render

    paths = []
    for i, case in enumerate(cases(protocol, p, episodes, steps, stuck_ends)):
        keys = episode_keys(seed, i, case.episodes)
        for e in range(min(k, case.episodes)):
            states, horizons, n, outcome = replay(keys[e], act, case, fp, e)
            name = f"{stem}_{case.label.replace(' ', '_')}_{e}.gif"
            paths.append(render.save_gif(os.path.join(out_dir, name), jax.tree.map(lambda x: x[: n + 1], states),
                                         case.params, horizons=horizons[:n + 1], every=2,
                                         end_label=OUTCOME_NAMES[outcome]))
    return paths


def policy_and_sections(run: str, config: Optional[str] = None, overrides=(), checkpoint: Optional[int] = None,
                        agent_seed: int = 0):
    """(act, sections, out_dir) for a run directory (the actor of its trained seed `agent_seed`) or a named
    controller."""
    if run in CONTROLLERS:
        if agent_seed:
            raise cfg_mod.ConfigError("agent_seed", f"{run} is not trained: it has no seeds")
        sections = cfg_mod.load(config, overrides) if config else cfg_mod.load_dict({}, overrides)
        p = sections["env"]
        if run == "dmpc":
            from .agents.dmpc import controller
            act = controller(p)
        else:
            from .rollout import heuristic_policy
            act = heuristic_policy(p)
        return act, sections, os.path.join(sections["train"].out, run)
    try:
        params, sections = checkpoint_mod.load_actor(run, seed=agent_seed, checkpoint=checkpoint)
    except cfg_mod.ConfigError as e:  # named as this function's (and the CLI's) argument
        if e.key != "seed":
            raise
        raise cfg_mod.ConfigError("agent_seed", e.reason) from None
    if overrides:
        # The actor's shape comes from the run: only the env, filter and train sections may change.
        for text in overrides:
            section, key, _ = cfg_mod.parse_override(text)
            if section == "agent":
                raise cfg_mod.ConfigError(f"{section}.{key}", "the agent section is fixed by the trained run")
        sections = cfg_mod.load_dict(cfg_mod.to_dict(sections), overrides)
    return actor_fn(params, sections), sections, run


def evaluate_run(run: str, protocol: str = "goal", episodes: Optional[int] = None, seed: int = 0,
                 filter_mode: Optional[str] = None, steps: Optional[int] = None, config: Optional[str] = None,
                 overrides=(), render: int = 0, write: bool = True, checkpoint: Optional[int] = None,
                 agent_seed: int = 0, overlays=(), skip_existing: bool = False) -> dict:
    """`protocol` on a run's actor (trained seed `agent_seed`) or a controller; writes
    RUN/eval/<protocol>_<filter>[_it<checkpoint>][_seed<agent_seed>][_<overlay>...][_<override>...].json
    and .md. Seed 0 has no `_seed` part, so a one-seed run's files keep their names. overlays: config files
    (`config.overlay`) laid over the run's config before the overrides, named in the files by their stem.
    skip_existing: return that JSON instead when it exists with the same seed, steps and stuck rule (it is written
    last, after any GIFs, so it marks a finished evaluation; for scripts that resume)."""
    given = list(overrides)
    laid = [{"file": path, "overrides": cfg_mod.overlay(path)} for path in overlays]  # what each file held, kept
    overrides = [o for lay in laid for o in lay["overrides"]] + given
    act, sections, out = policy_and_sections(run, config, overrides, checkpoint, agent_seed)
    fp = sections["filter"]
    if filter_mode:
        fp = fp.replace(mode=filter_mode)
    default_steps = sections["train"].eval_steps
    steps = steps or default_steps
    # A run's results with overrides must not replace its plain ones; a controller's --set is its config.
    # Nor may a shorter evaluation replace the paper's count: other counts and step limits are named too.
    tagged = [] if run in CONTROLLERS else cfg_mod.eval_tags(overlays, given)
    tagged += results.budget_tags(episodes, cases(protocol, sections["env"], None, steps)[0].episodes,
                                  steps, default_steps)
    tagged += results.trials_tag(seed)  # other trials never replace seed 0's, the ones the tables read
    stem = results.eval_stem(out, protocol, fp.mode, checkpoint, agent_seed, tagged)
    stuck_ends = sections["train"].eval_stuck_ends
    old = results.read(stem) if skip_existing and write else None
    # a file from before train.eval_stuck_ends was measured with the stuck rule
    if old is not None and (old.get("seed"), old.get("steps"), old.get("stuck_ends", True)) == (seed, steps, stuck_ends):
        return {**old, "skipped": True, "paths": [stem + ".json", stem + ".md"]}
    t0 = time.perf_counter()
    res = evaluate(act, protocol, sections["env"], fp, episodes, seed, steps, stuck_ends)
    res["wall_s"] = round(time.perf_counter() - t0, 2)
    res["agent"] = run
    res["checkpoint"] = checkpoint
    res["agent_seed"] = agent_seed
    res["overlays"], res["overrides"] = laid, given
    res["filter_settings"] = {k: getattr(fp, k) for k in ("mode", "solver", "horizon", "iterations", "newton", "evade")}
    if write:
        os.makedirs(os.path.dirname(stem), exist_ok=True)
        gifs = render_episodes(os.path.dirname(stem), act, protocol, sections["env"], fp, render, seed, steps, episodes,
                               stem=os.path.basename(stem), stuck_ends=stuck_ends) if render else []
        res["paths"] = results.write(stem, res) + gifs
    return res


def main(argv=None) -> int:
    ap = cfg_mod.ArgumentParser(prog="python -m jaxform.evaluate", description=__doc__)
    ap.add_argument("run", help="a run directory, or one of: " + ", ".join(CONTROLLERS))
    ap.add_argument("--protocol", default="goal", choices=PROTOCOLS, help="default goal")
    ap.add_argument("--episodes", type=int, default=None, help="per case (default: the paper's count; another adds _episodesN to the output names)")
    ap.add_argument("--seed", type=int, default=0, help="the evaluation's random seed (its episodes; default 0)")
    ap.add_argument("--agent-seed", type=int, default=0, metavar="S",
                    help="which of the run's trained seeds (train.seeds) to evaluate (default 0); S > 0 adds _seedS "
                         "to the output names")
    ap.add_argument("--steps", type=int, default=None, help="step limit of single-goal episodes (default: the run's train.eval_steps; "
                                                                  "another adds _stepsS to the output names)")
    ap.add_argument("--filter", choices=["paper", "certified", "off"], default=None,
                    help="the safety filter at evaluation (default: the run's filter.mode)")
    ap.add_argument("--config", default=None, help="for dmpc/heuristic: the env and filter sections")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="the config of dmpc/heuristic; for a run, an override of its env, filter or train "
                         "section, appended to the output file names (default: none)")
    ap.add_argument("--overlay", action="append", default=[], metavar="FILE",
                    help="a config file of keys to lay over the run's (or --config's), before --set; its name is "
                         "appended to the output file names (default: none)")
    ap.add_argument("--render", type=int, default=0, metavar="K", help="GIFs of the first K episodes of each case (default 0)")
    ap.add_argument("--checkpoint", type=int, default=None, metavar="ITER", help="a run's checkpoint (default: latest)")
    ap.add_argument("--skip-existing", action="store_true",
                    help="print this evaluation's JSON instead of running it when it exists with the same --seed "
                         "and --steps (benchmarks/reproduce.sh resumes so)")
    args = ap.parse_args(argv)
    for flag, value, least in (("--episodes", args.episodes, 1), ("--steps", args.steps, 1), ("--render", args.render, 0),
                               ("--agent-seed", args.agent_seed, 0), ("--checkpoint", args.checkpoint, 0)):
        if value is not None and value < least:
            print(f"error: {flag}: must be at least {least}, got {value}", file=sys.stderr)
            return 2
    try:
        res = evaluate_run(args.run, args.protocol, args.episodes, args.seed, args.filter, args.steps, args.config,
                           args.set, args.render, checkpoint=args.checkpoint, agent_seed=args.agent_seed,
                           overlays=args.overlay, skip_existing=args.skip_existing)
    except (FileNotFoundError, cfg_mod.ConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(results.markdown(res), end="")
    print(f"{args.protocol}, filter {res['filter']}: "
          + ("evaluated before, skipped (--skip-existing)" if res.get("skipped") else f"{res['wall_s']:.0f} s"))
    print("results: " + ", ".join(os.path.abspath(x) for x in res["paths"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
