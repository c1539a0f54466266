"""`python -m jaxform.evaluate RUN --protocol P`: the paper's evaluation protocols (section V-B).

RUN is a training run directory (its latest checkpoint's actor; of its first trained seed, or of
`--agent-seed S` in a run trained with train.seeds > 1), or `dmpc` / `heuristic` for the controllers that
do not learn (then `--config` gives the env and filter sections).

Protocols, each a list of cases (a scenario and a number of episodes):
  goal            single-goal reaching, empty arena (paper table sims; 1,000 trials)
  goal_obstacles  single-goal reaching among 3 random cylinders (table sims; 1,000 trials)
  spath           8 S-shaped paths x 15 start configurations = 120 tests, 200 steps per target
  configs         the five start configurations (table configs), empty arena
  configs_obstacles  the five start configurations among 3 cylinders (table config_obst)
  more_obstacles  4-8 static obstacles mixing cylinders, boxes and wall sections; 3 and 4 dynamic
  generalisation  3-8 robots, 100 episodes each (table gener)

Every case's episodes run vmapped in one compiled scan; each episode is scored up to its first end
(the env auto-resets afterwards and the rest is ignored). Outcomes: success (the goal in single-goal
cases; the last target handled in S-paths), collision, timeout (step limit or a stuck robot).
Writes RUN/eval/<protocol>_<filter>.json and .md (`_seedS` added for --agent-seed S > 0), and with
--render K the GIFs of K episodes per case.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import config as cfg_mod
from . import env
from .env.params import STARTS
from .report import overrides_tag, seed_tag
from .safety.shield import filter_actions, init_track, point_velocities

PROTOCOLS = ("goal", "goal_obstacles", "spath", "configs", "configs_obstacles", "more_obstacles", "generalisation")
CONTROLLERS = ("dmpc", "heuristic")
SUCCESS, COLLISION, TIMEOUT = 1, 2, 3
# 0: the evaluation's steps ran out before the episode ended, which the tables count as a timeout
OUTCOME_NAMES = {0: "timeout", SUCCESS: "success", COLLISION: "collision", TIMEOUT: "timeout"}
HIT_KINDS = ("wall", "obstacle", "robot")  # bit i of a record's "hit": what the ending collision touched
N_PATH_TESTS = 120  # 8 paths x 15 start configurations


@dataclass(frozen=True)
class Case:
    label: str
    params: env.EnvParams
    episodes: int
    steps: int
    path_tests: bool = False  # episode i runs path i // 15 from start configuration i % 15


def cases(protocol: str, base: env.EnvParams, episodes: Optional[int] = None, steps: int = 500) -> list:
    """The cases of a protocol, built from the run's env params (robot count, reward, geometry)."""
    single = base.replace(mode="single", max_steps=steps, start="random", n_static_min=0, n_static_max=0,
                          n_dynamic_min=0, n_dynamic_max=0, static_kinds=("cylinder",))
    cylinders = single.replace(n_static_min=3, n_static_max=3)  # stage 2's training scenario
    if protocol == "goal":
        return [Case("no obstacles", single, episodes or 1000, steps)]
    if protocol == "goal_obstacles":
        return [Case("with obstacles", cylinders, episodes or 1000, steps)]
    if protocol in ("configs", "configs_obstacles"):
        world = single if protocol == "configs" else cylinders
        return [Case(s, world.replace(start=s), episodes or 100, steps) for s in STARTS[1:]]
    if protocol == "more_obstacles":
        mixed = single.replace(static_kinds=("cylinder", "box", "wall"))
        out = [Case(f"{k} static", mixed.replace(n_static_min=k, n_static_max=k), episodes or 1000, steps)
               for k in range(4, 9)]
        return out + [Case(f"{k} dynamic", single.replace(n_dynamic_min=k, n_dynamic_max=k), episodes or 1000, steps)
                      for k in (3, 4)]
    if protocol == "generalisation":
        return [Case(f"{n} robots", single.replace(n_robots=n), episodes or 100, steps) for n in range(3, 9)]
    if protocol == "spath":
        per_target = 200
        # The paper's S-path test: a target not reached within 200 steps counts as a timeout and the
        # next one is given, so a stuck robot does not end the path (stuck_ends=False).
        path = single.replace(mode="path", path_len=6, target_steps=per_target, max_steps=6 * per_target + 1,
                              stuck_ends=False)
        return [Case("S-path", path, episodes or N_PATH_TESTS, 6 * per_target + 1, path_tests=True)]
    raise ValueError(f"--protocol: must be one of {PROTOCOLS}, got {protocol!r}")


def episode_keys(seed: int, i: int, episodes: int) -> jax.Array:
    """The episode keys (episodes,) of case i of a protocol: the evaluation seed folded with the case's
    index, so case i's trials do not depend on the other cases, and the first n of its episodes are the
    same whatever --episodes (>= n) is."""
    return jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), i), episodes)


def episode_params(p: env.EnvParams, path_tests: bool, i):
    """Episode i's env params: in the S-path test it runs path i // 15 from start configuration i % 15."""
    return p.replace(path_id=i // 15 % 8, start_id=i % 15) if path_tests else p


def episode_start(key, p: env.EnvParams, fp):
    """An episode's first closed-loop carry (obs, state, filter warm start, tracker) and its steps' key."""
    k0, k1 = jax.random.split(key)
    obs, s = env.reset(k0, p)
    warm = jnp.zeros((p.n_robots, fp.horizon, 2))  # (N, H, 2)
    return (obs, s, warm, init_track(fp, p, s, obs)), k1


def closed_loop_step(act: Callable, p: env.EnvParams, fp) -> Callable:
    """The one step every evaluation takes, (carry, key) -> (carry, out): the policy proposes, the
    prediction (filter.prediction) gives the moving points' velocities, the safety filter corrects, the
    env steps. `out` has the step's inputs (obs, state, vel) and what came of them."""
    def step(c, key):
        obs, s, warm, track = c
        a_rl = act(obs)  # (N, 2)
        vel, track = point_velocities(fp, p, s, obs, track)  # None unless filter.prediction is set
        a, warm, finfo = filter_actions(fp, p, s.pose, obs, a_rl, warm, vel, track)
        track = finfo.pop("track", track)  # with filter.dodge_hold: the hold moved on
        obs2, s2, reward, term, trunc, info = env.step(key, s, a, p, a_rl)
        out = {"obs": obs, "state": s, "vel": vel, "finfo": finfo, "reward": reward, "term": term,
               "done": term | trunc, "info": info, "next_state": s2}
        return (obs2, s2, warm, track), out

    return step


def ending(pp: env.EnvParams, o: dict):
    """The outcome of a step (SUCCESS, COLLISION, TIMEOUT; 0 if the episode goes on), from closed_loop_step's
    out; elementwise over a scanned (T,) out too."""
    info = o["info"]
    stuck_end = info["stuck"] & pp.stuck_ends
    reached = info["goal_reached"] if pp.mode == "single" else o["term"] & ~info["collision"] & ~stuck_end
    return jnp.select([info["collision"], reached, o["done"]], [COLLISION, SUCCESS, TIMEOUT], 0)


def run_episodes(keys, act: Callable, p: env.EnvParams, fp, steps: int, path_tests: bool = False):
    """Per-episode records (each (E,)) of `act` under filter `fp`, one episode per key of keys (E,), up to
    each episode's first end."""
    def one(k, i):
        pp = episode_params(p, path_tests, i)
        carry, k_steps = episode_start(k, pp, fp)
        step = closed_loop_step(act, pp, fp)
        rec = {"outcome": jnp.int32(0), "length": jnp.int32(0), "goals": jnp.int32(0), "target_timeouts": jnp.int32(0),
               "hit": jnp.int32(0), "stuck": False, "formation_error": 0.0, "interventions": 0.0, "min_clearance": jnp.inf, "return": 0.0}

        def body(c, kk):
            carry, active, rec = c
            carry, o = step(carry, kk)
            info, done = o["info"], o["done"]
            this = ending(pp, o)
            end = active & done
            new = {"outcome": jnp.where(end, this, rec["outcome"]),
                   "length": rec["length"] + active,
                   "goals": jnp.where(end, info["goals"], rec["goals"]),
                   "hit": jnp.where(end, sum(jnp.any(info[f"collision_{k}"]).astype(jnp.int32) << i
                                             for i, k in enumerate(HIT_KINDS)), rec["hit"]),
                   "target_timeouts": jnp.where(end, info["path_timeouts"], rec["target_timeouts"]),
                   "stuck": rec["stuck"] | (active & info["stuck"]),  # at some point, ended by it or not
                   "formation_error": rec["formation_error"] + active * info["formation_error"],
                   "interventions": rec["interventions"] + active * jnp.mean(o["finfo"]["changed"]),
                   "return": rec["return"] + active * jnp.mean(o["reward"]),
                   "min_clearance": jnp.where(active, jnp.minimum(rec["min_clearance"], jnp.min(info["min_clearance"])),
                                              rec["min_clearance"])}
            return (carry, active & ~done, new), None

        # an ended episode's rows are not recorded, so neither warm nor track needs a reset
        (_, _, rec), _ = jax.lax.scan(body, (carry, jnp.bool_(True), rec), jax.random.split(k_steps, steps))
        n = jnp.maximum(rec["length"], 1)
        return {**rec, "formation_error": rec["formation_error"] / n, "interventions": rec["interventions"] / n}

    return jax.vmap(one)(keys, jnp.arange(keys.shape[0]))


def case_records(act: Callable, case: Case, fp, seed: int, i: int) -> dict:
    """The per-episode records of case i of a protocol, on its own trials (`episode_keys`)."""
    fn = jax.jit(lambda keys: run_episodes(keys, act, case.params, fp, case.steps, case.path_tests))
    return jax.block_until_ready(fn(episode_keys(seed, i, case.episodes)))


def summarise(case: Case, rec: dict) -> dict:
    """The paper's metrics of one case, from its per-episode records."""
    r = {k: np.asarray(v) for k, v in rec.items()}
    out, n = r["outcome"], len(r["outcome"])
    ok = out == SUCCESS
    row = {"case": case.label, "episodes": n, "n_robots": case.params.n_robots,
           "success": float(np.mean(ok)), "collision": float(np.mean(out == COLLISION)),
           "timeout": float(np.mean((out == TIMEOUT) | (out == 0))), "stuck": float(np.mean(r["stuck"])),
           # What the collisions touched, as fractions of all episodes (one collision can touch two kinds).
           **{f"collision_{k}": float(np.mean((out == COLLISION) & (r["hit"] >> i & 1 == 1)))
              for i, k in enumerate(HIT_KINDS)},
           "formation_error_m": float(np.mean(r["formation_error"])),
           "formation_error_std_m": float(np.std(r["formation_error"])),
           "interventions": float(np.mean(r["interventions"])),
           "return": float(np.mean(r["return"])),  # per robot, undiscounted, in the run's reward scale
           "min_clearance_m": float(np.min(r["min_clearance"]))}
    t = r["length"] * case.params.dt
    row["time_s"] = float(np.mean(t[ok])) if ok.any() else float("nan")
    row["time_std_s"] = float(np.std(t[ok])) if ok.any() else float("nan")
    if case.params.mode == "path":
        # Goals reached = targets reached over all targets of all tests; collisions per test.
        row["goals_reached"] = float(np.sum(r["goals"]) / (n * case.params.path_len))
        row["target_timeouts"] = int(np.sum(r["target_timeouts"]))
        row["collisions_per_test"] = float(np.mean(out == COLLISION))
    return row


def evaluate(act: Callable, protocol: str, p: env.EnvParams, fp, episodes: Optional[int] = None, seed: int = 0,
             steps: int = 500) -> dict:
    """Every case of `protocol`; returns {"protocol", "filter", "seed", "rows": [...], "records": [...]}."""
    rows, records = [], []
    for i, case in enumerate(cases(protocol, p, episodes, steps)):
        env.check_env_params(case.params)
        t0 = time.perf_counter()
        rec = case_records(act, case, fp, seed, i)
        row = summarise(case, rec)
        row["wall_s"] = round(time.perf_counter() - t0, 2)
        rows.append(row)
        records.append(jax.tree.map(np.asarray, rec))
    return {"protocol": protocol, "filter": fp.mode, "seed": seed, "steps": steps, "rows": rows, "records": records}


def markdown(result: dict) -> str:
    """A markdown table of the rows, in the paper's units (percent, seconds, metres)."""
    path = result["protocol"] == "spath"
    head = (["case", "goals reached", "time (s)", "collisions", "formation error (m)", "target timeouts"] if path else
            ["case", "success", "collision", "timeout", "time (s)", "formation error (m)", "min clearance (m)",
             "collided with: wall / obstacle / robot"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in result["rows"]:
        pct = lambda x: f"{100 * x:.1f}%"  # noqa: E731
        pm = lambda m, s: f"{m:.2f} ± {s:.2f}"  # noqa: E731
        # A case where no episode reached its goal has no completion time (NaN in the JSON).
        time_s = "-" if np.isnan(r["time_s"]) else pm(r["time_s"], r["time_std_s"])
        cells = ([r["case"], pct(r["goals_reached"]), time_s, f"{r['collisions_per_test']:.2f}",
                  pm(r["formation_error_m"], r["formation_error_std_m"]), str(r["target_timeouts"])] if path else
                 [r["case"], pct(r["success"]), pct(r["collision"]), pct(r["timeout"]), time_s,
                  pm(r["formation_error_m"], r["formation_error_std_m"]), f"{r['min_clearance_m']:.3f}",
                  " / ".join(pct(r.get(f"collision_{k}", float("nan"))) for k in HIT_KINDS)])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def render_episodes(out_dir: str, act: Callable, protocol: str, p, fp, k: int, seed: int, steps: int, episodes=None,
                    *, stem: str):
    """GIFs of the first k episodes of every case, replayed with the same keys as the evaluation, named
    STEM_CASE_EPISODE.gif: the stem of the evaluation's JSON (protocol, filter, checkpoint, agent seed,
    overrides), so that a render under one filter or seed does not replace another's."""
    from . import render

    paths = []
    for i, case in enumerate(cases(protocol, p, episodes, steps)):
        keys = episode_keys(seed, i, case.episodes)
        for e in range(min(k, case.episodes)):
            states, horizons, n, outcome = replay(keys[e], act, case, fp, e)
            name = f"{stem}_{case.label.replace(' ', '_')}_{e}.gif"
            paths.append(render.save_gif(os.path.join(out_dir, name), jax.tree.map(lambda x: x[: n + 1], states),
                                         case.params, horizons=horizons[:n + 1], every=2,
                                         end_label=OUTCOME_NAMES[outcome]))
    return paths


def replay(key, act, case: Case, fp, i: int):
    """One evaluation episode, unbatched: its states (T+1, ...), filter horizons, the index n of its last
    state before the end, and its outcome (as run_episodes records it; 0 if it did not end in the steps)."""
    pp = episode_params(case.params, case.path_tests, i)

    @jax.jit
    def go(key):
        carry, k_steps = episode_start(key, pp, fp)
        _, o = jax.lax.scan(closed_loop_step(act, pp, fp), carry, jax.random.split(k_steps, case.steps))
        s = carry[1]
        states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), s, o["next_state"])
        horizons = o["finfo"]["horizon"]
        return states, jnp.concatenate([horizons[:1], horizons]), o["done"], ending(pp, o)

    states, horizons, dones, outcomes = go(key)
    dones = np.asarray(dones)
    n = int(np.argmax(dones)) + 1 if dones.any() else case.steps
    outcome = int(np.asarray(outcomes)[n - 1]) if dones.any() else 0
    # The last state of an ended episode is the auto-reset one: show the one before it.
    return jax.tree.map(lambda x: np.asarray(x), states), np.asarray(horizons), n - 1 if dones.any() else n, outcome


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
    from .policy import actor_fn, load_params

    try:
        params, sections = load_params(run, seed=agent_seed, checkpoint=checkpoint)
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
    skip_existing: return that JSON instead when it exists with the same seed and steps (it is written
    last, after any GIFs, so it marks a finished evaluation; for scripts that resume)."""
    given = list(overrides)
    laid = [{"file": path, "overrides": cfg_mod.overlay(path)} for path in overlays]  # what each file held, kept
    overrides = [o for lay in laid for o in lay["overrides"]] + given
    act, sections, out = policy_and_sections(run, config, overrides, checkpoint, agent_seed)
    fp = sections["filter"]
    if filter_mode:
        fp = fp.replace(mode=filter_mode)
    steps = steps or sections["train"].eval_steps
    # A run's results with overrides must not replace its plain ones; a controller's --set is its config.
    tagged = () if run in CONTROLLERS else cfg_mod.eval_tags(overlays, given)
    d = os.path.join(out, "eval")
    stem = os.path.join(d, f"{protocol}_{fp.mode}" + ("" if checkpoint is None else f"_it{checkpoint}")
                        + seed_tag(agent_seed) + overrides_tag(tagged))
    if skip_existing and write and os.path.exists(stem + ".json"):
        with open(stem + ".json") as f:
            old = json.load(f)
        if (old.get("seed"), old.get("steps")) == (seed, steps):
            return {**old, "skipped": True, "paths": [stem + ".json", stem + ".md"]}
    t0 = time.perf_counter()
    res = evaluate(act, protocol, sections["env"], fp, episodes, seed, steps)
    res["wall_s"] = round(time.perf_counter() - t0, 2)
    res["agent"] = run
    res["checkpoint"] = checkpoint
    res["agent_seed"] = agent_seed
    res["overlays"], res["overrides"] = laid, given
    if write:
        os.makedirs(d, exist_ok=True)
        gifs = render_episodes(d, act, protocol, sections["env"], fp, render, seed, steps, episodes,
                               stem=os.path.basename(stem)) if render else []
        with open(stem + ".md", "w") as f:
            f.write(markdown(res))
        with open(stem + ".json", "w") as f:  # last: its presence marks the evaluation finished
            json.dump({k: v for k, v in res.items() if k != "records"}, f, indent=2)
        res["paths"] = [stem + ".json", stem + ".md"] + gifs
    return res


def evaluate_goal(run_dir: str, episodes: int = 1000, seed: int = 0, filter_mode: Optional[str] = None,
                  steps: Optional[int] = None) -> dict:
    """The goal protocol's one row (success, collision, timeout), also written to RUN/eval_goal.json."""
    res = evaluate_run(run_dir, "goal", episodes, seed, filter_mode, steps)
    row = dict(res["rows"][0], protocol="goal", filter=res["filter"], seed=seed, steps=res["steps"])
    with open(os.path.join(run_dir, "eval_goal.json"), "w") as f:
        json.dump(row, f, indent=2)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m jaxform.evaluate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="a run directory, or one of: " + ", ".join(CONTROLLERS))
    ap.add_argument("--protocol", default="goal", choices=PROTOCOLS)
    ap.add_argument("--episodes", type=int, default=None, help="per case (default: the paper's count)")
    ap.add_argument("--seed", type=int, default=0, help="the evaluation's random seed (its episodes)")
    ap.add_argument("--agent-seed", type=int, default=0, metavar="S",
                    help="which of the run's trained seeds (train.seeds) to evaluate; S > 0 adds _seedS to the "
                         "output names")
    ap.add_argument("--steps", type=int, default=None, help="step limit of single-goal episodes")
    ap.add_argument("--filter", choices=["paper", "certified", "off"], default=None)
    ap.add_argument("--config", default=None, help="for dmpc/heuristic: the env and filter sections")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="the config of dmpc/heuristic; for a run, an override of its env, filter or train "
                         "section, appended to the output file names")
    ap.add_argument("--overlay", action="append", default=[], metavar="FILE",
                    help="a config file of keys to lay over the run's (or --config's), before --set; its name is "
                         "appended to the output file names (configs/dodge_scan.yaml: _dodge_scan)")
    ap.add_argument("--render", type=int, default=0, metavar="K", help="GIFs of the first K episodes of each case")
    ap.add_argument("--checkpoint", type=int, default=None, metavar="ITER", help="a run's checkpoint (default: latest)")
    ap.add_argument("--skip-existing", action="store_true",
                    help="print this evaluation's JSON instead of running it when it exists with the same --seed "
                         "and --steps (benchmarks/reproduce.sh resumes so)")
    args = ap.parse_args(argv)
    if args.episodes is not None and args.episodes < 1:
        print("error: --episodes: must be at least 1", file=sys.stderr)
        return 2
    try:
        res = evaluate_run(args.run, args.protocol, args.episodes, args.seed, args.filter, args.steps, args.config,
                           args.set, args.render, checkpoint=args.checkpoint, agent_seed=args.agent_seed,
                           overlays=args.overlay, skip_existing=args.skip_existing)
    except (FileNotFoundError, cfg_mod.ConfigError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(markdown(res), end="")
    print(f"{args.protocol}, filter {res['filter']}: "
          + ("evaluated before, skipped (--skip-existing)" if res.get("skipped") else f"{res['wall_s']:.0f} s"))
    print("results: " + ", ".join(os.path.abspath(x) for x in res["paths"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
