"""`python -m jaxform.train`: attention MASAC, the safety filter and the environment as one program.

Top-down, in execution order:
1. config: the YAML sections env, filter, agent, train (checked before anything compiles);
2. init: per seed, the learner, an empty replay buffer and E reset environments;
3. iteration: sample actions -> safety filter -> step the environments -> add to the buffer ->
   G gradient updates;
4. segment: `segment` iterations under lax.scan, vmapped over seeds, compiled once per run;
5. the host loop: run segments, write metrics.csv, checkpoint the full state with orbax.
"""

from __future__ import annotations

import csv
import os
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import yaml
from flax import struct

from . import buffer as rb
from . import checkpoint as ck
from . import config as cfg_mod
from . import env, episodes, interrupt, parallel, protocols, results
from .agents import algorithm
from .policy import actor_fn
from .safety.shield import filter_actions, init_memory, reset_memory
from .train_config import TrainConfig


@struct.dataclass
class Episodes:
    """Running per-environment sums of the current episode, (E,) each."""
    ret: jax.Array
    goals: jax.Array
    form_err: jax.Array
    length: jax.Array
    interventions: jax.Array
    deviation: jax.Array


@struct.dataclass
class TrainState:
    learner: Any  # masac.Learner or maddpg.Learner
    buffer: rb.Buffer
    env_state: Any  # EnvState batched over E
    obs: jax.Array  # (E, N, D)
    memory: dict  # the filter's, over E (shield.init_memory)
    episodes: Episodes
    key: jax.Array
    iteration: jax.Array


def init_state(key, sections) -> TrainState:
    p, fp, ac, tc = (sections[k] for k in ("env", "filter", "agent", "train"))
    k_l, k_e, k_run = jax.random.split(key, 3)
    learner = algorithm(ac).init(k_l, ac, p.n_robots, env.obs_dim(p))
    obs, env_state = jax.vmap(env.reset, (0, None))(jax.random.split(k_e, tc.envs), p)
    n, d = p.n_robots, env.obs_dim(p)
    example = {"obs": jnp.zeros((n, d)), "action": jnp.zeros((n, 2)), "reward": jnp.zeros((n,)),
               "next_obs": jnp.zeros((n, d)), "done": jnp.zeros(())}
    episodes = Episodes(*(jnp.zeros((tc.envs,)) for _ in range(6)))  # distinct buffers (donation)
    return TrainState(learner, rb.init(example, tc.buffer_size), env_state, obs,
                      init_memory(fp, p, (tc.envs,)), episodes, k_run,
                      jnp.zeros((), jnp.int32))


def make_iteration(sections, mesh=None):
    """One training iteration for one seed: (TrainState) -> (TrainState, metrics). With a mesh, each
    update's minibatch is split over its env axis (inside vmap(spmd_axis_name="seed"))."""
    p, fp, ac, tc = (sections[k] for k in ("env", "filter", "agent", "train"))
    lo, hi = env.action_bounds(p)
    algo = algorithm(ac)

    def iteration(ts: TrainState, _):
        key, k_act, k_rand, k_step, k_upd = jax.random.split(ts.key, 5)
        # 1. sample actions: the policy's, or uniform while the buffer warms up
        a_pi = algo.explore(ts.learner, ts.obs, k_act, ac, (lo, hi))  # (E, N, 2)
        a_rand = jax.random.uniform(k_rand, a_pi.shape, minval=lo, maxval=hi)
        a_rl = jnp.where(ts.buffer.size < tc.warmup, a_rand, a_pi)
        # 2. the safety filter, on what each robot perceives
        a_safe, memory, finfo = filter_actions(fp, p, ts.env_state.pose, ts.obs, a_rl, ts.memory)  # all E x N robots at once
        # 3. step the environments (the reward penalises a_rl's deviation from a_safe)
        obs2, env_state, reward, term, trunc, info = jax.vmap(env.step, (0, 0, 0, None, 0))(
            jax.random.split(k_step, tc.envs), ts.env_state, a_safe, p, a_rl)
        done = term | trunc
        # 4. store the RL action; the filtered one is the next observation's previous action
        buf = rb.add(ts.buffer, {"obs": ts.obs, "action": a_rl, "reward": reward, "next_obs": info["final_obs"],
                                 "done": term.astype(jnp.float32)})
        # 5. G gradient updates, once the buffer has warmed up
        ready = buf.size >= jnp.maximum(tc.warmup, ac.batch_size)

        def one_update(learner, k):
            k_s, k_u = jax.random.split(k)
            new, m = algo.update(learner, parallel.shard_batch(rb.sample(buf, k_s, ac.batch_size), mesh), k_u, ac, (lo, hi),
                                 ts.iteration)
            return jax.tree.map(lambda a, b: jnp.where(ready, a, b), new, learner), m

        learner, losses = jax.lax.scan(one_update, ts.learner, jax.random.split(k_upd, tc.updates_per_iteration))
        losses = jax.tree.map(jnp.mean, losses) if tc.updates_per_iteration else {}

        e = ts.episodes
        e = Episodes(e.ret + jnp.mean(reward, -1), e.goals + info["goal_reached"], e.form_err + info["formation_error"],
                     e.length + 1, e.interventions + jnp.mean(finfo["changed"], -1), e.deviation + jnp.mean(info["r_filter"], -1))
        f = done.astype(jnp.float32)
        metrics = {"episodes": jnp.sum(f), "return": jnp.sum(f * e.ret), "goals": jnp.sum(f * e.goals),
                   "formation_error": jnp.sum(f * e.form_err / e.length), "length": jnp.sum(f * e.length),
                   "collisions": jnp.sum(info["collision"].astype(jnp.float32)),
                   "interventions": jnp.sum(f * e.interventions / e.length),
                   "deviation_penalty": jnp.sum(f * e.deviation / e.length),
                   "filter_overflow": jnp.mean(finfo["overflow"]), **losses}  # gated solver: engaged, no exact slot
        e = jax.tree.map(lambda x: jnp.where(done, 0.0, x), e)
        ts = TrainState(learner, buf, env_state, obs2, reset_memory(memory, done), e, key, ts.iteration + 1)
        return ts, metrics

    return iteration


def make_segment(sections, mesh=None, shardings=None, on_progress=None):
    """`segment` iterations for every seed in one compiled call (donating the state); with a mesh, one
    SPMD program over its devices, the state laid out by `shardings` and the metrics replicated."""
    tc = sections["train"]
    it = jax.vmap(make_iteration(sections, mesh), spmd_axis_name="seed" if mesh is not None else None)

    def body(ts, _):
        ts, m = it(ts, None)
        if on_progress is not None:
            jax.debug.callback(on_progress, ts.iteration[0], m["episodes"], m["goals"])
        return ts, m

    def segment(ts):
        return jax.lax.scan(body, ts, None, length=tc.segment)

    if mesh is None:
        return jax.jit(segment, donate_argnums=0)
    return jax.jit(segment, donate_argnums=0, in_shardings=(shardings,),
                   out_shardings=(shardings, parallel.replicated(mesh)))


# --- host side: run directory, metrics, checkpoints ------------------------------------------

COLUMNS = ("iteration", "env_steps", "episodes", "return", "goals_per_episode", "formation_error", "collisions",
           "interventions", "deviation_penalty", "critic_loss", "actor_loss", "alpha", "wall_s", "filter_overflow")


def _wall_so_far(run_dir: str, iteration: int) -> float:
    """Training wall-clock logged up to `iteration` (0 without metrics)."""
    path = os.path.join(run_dir, "metrics_seed0.csv")
    if not os.path.exists(path):
        return 0.0
    with open(path) as f:
        walls = [float(r["wall_s"]) for r in csv.DictReader(f) if float(r["iteration"]) <= iteration]
    return walls[-1] if walls else 0.0


def write_metrics(run_dir, metrics, tc: TrainConfig, start_iter: int, wall: float, log_every: int):
    """Append per-seed rows to metrics_seed{s}.csv, one row per log_every iterations."""
    m = jax.tree.map(np.asarray, metrics)  # (segment, seeds)
    for s in range(tc.seeds):
        path = os.path.join(run_dir, f"metrics_seed{s}.csv")
        new = not os.path.exists(path)
        with open(path, "a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(COLUMNS)
            for a in range(0, tc.segment, log_every):
                sl = slice(a, a + log_every)
                ep = m["episodes"][sl, s].sum()
                per = lambda k: m[k][sl, s].sum() / ep if ep else float("nan")  # noqa: E731
                loss = lambda k: float(m[k][sl, s].mean()) if k in m else float("nan")  # noqa: E731
                it = start_iter + a + log_every
                w.writerow([it, it * tc.envs, int(ep), per("return"), per("goals"), per("formation_error"),
                            int(m["collisions"][sl, s].sum()), per("interventions"), per("deviation_penalty"),
                            loss("critic_loss"), loss("actor_loss"), loss("alpha"), round(wall, 2),
                            loss("filter_overflow")])


def init_seeds(sections, shardings=None) -> TrainState:
    tc = sections["train"]
    keys = jax.random.split(jax.random.PRNGKey(tc.seed), tc.seeds)
    # Compiled: op by op, the resets' rejection sampling and the networks' inits took 22 s for
    # configs/smoke.yaml on a 2-core CPU, against 5 s compiled. Each process builds its own shards.
    return jax.jit(jax.vmap(lambda k: init_state(k, sections)), out_shardings=shardings)(keys)


def state_layout(sections):
    """(mesh, TrainState shardings) for this run's devices, checked against the config."""
    mesh = parallel.make_mesh(sections["train"], sections["agent"].batch_size)
    shapes = jax.eval_shape(lambda: init_seeds(sections))
    return mesh, parallel.state_shardings(shapes, mesh)


def _init_source(tc: TrainConfig, sections_env):
    """The sections of train.init_from's run (None without one), checked against this run."""
    if not tc.init_from:
        return None
    if ck.latest_checkpoint(tc.init_from) is None:
        raise cfg_mod.ConfigError("train.init_from", f"no checkpoint in {tc.init_from}")
    src = ck.load_sections(tc.init_from)
    if src["env"].observe_stuck and not sections_env.observe_stuck:
        raise cfg_mod.ConfigError("env.observe_stuck", f"{tc.init_from} observes its stuck counter; this run must too")
    n = src["train"].seeds
    if n not in (1, tc.seeds):
        raise cfg_mod.ConfigError("train.init_from", f"{tc.init_from} trained {n} seeds; this run has train.seeds "
                                  f"{tc.seeds}: they must match, or the source have one")
    return src


def train(sections, run_dir: str, resume: bool = False, progress: bool = True, log_every: int = 0) -> TrainState:
    """Run (or continue) a training run in run_dir on every device of every process (parallel.py);
    returns the final state. Process 0 writes the config and the metrics; all write checkpoint shards."""
    interrupted = []
    with interrupt.remembered(interrupted):
        return _train(sections, run_dir, resume, progress, log_every, interrupted)


def _train(sections, run_dir, resume, progress, log_every, interrupted) -> TrainState:
    tc = sections["train"]
    mesh, shardings = state_layout(sections)  # before anything compiles: a bad mesh is a config error
    src_sections = _init_source(tc, sections["env"])  # and a bad train.init_from
    main = parallel.is_main()
    if main:
        os.makedirs(run_dir, exist_ok=True)
        with open(os.path.join(run_dir, "config.yaml"), "w") as f:
            yaml.safe_dump(cfg_mod.to_dict(sections), f, sort_keys=False)
    ts = init_seeds(sections, shardings)
    if tc.init_from:
        # The source run's own structure (its scenario may have other obstacle slots); only its
        # agents are taken: stage 2 starts from stage 1's agents (paper V). A one-seed source starts
        # every seed of this run (their stage 2s differ; their stage 1 is shared).
        learner = ck.restore_learner(ck.latest_checkpoint(tc.init_from), src_sections, fill=ts.learner)
        ts = ts.replace(learner=ck.widen_inputs(learner, ts.learner, at=env.obs_dim(src_sections["env"])))
    prior_wall = 0.0
    iteration = lambda: int(parallel.host(ts.iteration)[0])  # noqa: E731
    if resume:
        src = ck.latest_checkpoint(run_dir)
        if src is not None:
            ts = ck.restore(src, ts)
            prior_wall = _wall_so_far(run_dir, iteration())
            if progress and main:
                print(f"resuming {run_dir} from iteration {iteration()} of {tc.iterations}", flush=True)
    # Restored arrays and fresh ones are laid out alike, so that a resumed run builds the fresh run's
    # program (and the persistent compilation cache serves it).
    ts = jax.device_put(ts, shardings)
    # wall_s in metrics counts training time across resumes (the time-to-result figures read it).
    t0 = time.perf_counter() - prior_wall
    last = {"t": t0, "it": iteration(), "episodes": 0.0, "goals": 0.0}

    def on_progress(it, episodes, goals):
        # Called every iteration; goals per finished episode are summed since the last print.
        it = int(it)
        last["episodes"] += float(np.sum(episodes))
        last["goals"] += float(np.sum(goals))
        if it % max(tc.segment // 5, 1) == 0:
            now = time.perf_counter()
            rate = (it - last["it"]) * tc.envs * tc.seeds / max(now - last["t"], 1e-9)
            g = last["goals"] / max(last["episodes"], 1.0)
            last.update(t=now, it=it, episodes=0.0, goals=0.0)
            bar = "#" * int(30 * it / tc.iterations)
            print(f"\r[{bar:30s}] {it}/{tc.iterations} it  {rate:,.0f} env-steps/s  goals/episode {g:.2f}",
                  end="", flush=True)

    # Without the progress bar the compiled segment makes no host call (and the persistent compilation
    # cache can keep it: XLA programs with host callbacks are never written to it). With several
    # processes every one must run the same program: process 0 prints once per segment instead.
    multi = jax.process_count() > 1
    segment = make_segment(sections, mesh, shardings, on_progress if progress and not multi else None)
    log_every = log_every or max(tc.segment // 5, 1)
    while (start := iteration()) < tc.iterations:
        if interrupted:
            raise KeyboardInterrupt
        ts, metrics = segment(ts)
        if main:
            write_metrics(run_dir, metrics, tc, start, time.perf_counter() - t0, log_every)
            if progress and multi:
                print(f"{start + tc.segment}/{tc.iterations} it  {time.perf_counter() - t0:.0f} s", flush=True)
        with interrupt.deferred():
            ck.save(run_dir, ts, tc.keep_checkpoints)
    if interrupted:
        raise KeyboardInterrupt
    if progress and main and not multi:
        print()
    return ts


def end_of_training_check(ts: TrainState, sections, run_dir: str) -> dict | None:
    """Seed 0's actor, from the final state in memory, on `train.eval_episodes` single-goal trials under
    the run's filter: written to RUN/eval/goal_<filter>.json as `python -m jaxform.evaluate RUN` writes it.
    Run by process 0 on its first device (None elsewhere); every process must call it (the gather)."""
    tc, fp = sections["train"], sections["filter"]
    actor = jax.tree.map(lambda x: parallel.host(x)[0], ts.learner.actor)
    if not parallel.is_main():
        return None
    act = actor_fn(actor, sections)
    t0 = time.perf_counter()
    res = episodes.evaluate(act, "goal", sections["env"], fp, tc.eval_episodes, 0, tc.eval_steps, tc.eval_stuck_ends)
    res.update(wall_s=round(time.perf_counter() - t0, 2), agent=run_dir, checkpoint=None, agent_seed=0,
               overlays=[], overrides=[])
    default_n = protocols.cases("goal", sections["env"])[0].episodes
    stem = results.eval_stem(run_dir, "goal", fp.mode, tags=results.budget_tags(tc.eval_episodes, default_n,
                                                                                  tc.eval_steps, tc.eval_steps))
    res["paths"] = results.write(stem, res)
    return res


# The small default run, found from the package so that `python -m jaxform.train` works from any directory
# of an editable install (pip install -e .), not only from the repository root.
DEFAULT_CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs", "smoke.yaml")


def _run_stamp() -> str:
    """The default run name's time, process 0's (every process must write to the same directory)."""
    t = np.int64(time.time())
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        t = multihost_utils.broadcast_one_to_all(t)
    return time.strftime("%Y%m%d-%H%M%S", time.localtime(int(t)))


def main(argv=None) -> int:
    ap = cfg_mod.ArgumentParser(prog="python -m jaxform.train", description=__doc__)
    ap.add_argument("--config", default=DEFAULT_CONFIG, help="YAML config (default: the repository's configs/smoke.yaml)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override one key of the config, after --overlay (repeatable; default: none)")
    ap.add_argument("--overlay", action="append", default=[], metavar="FILE",
                    help="a config file of keys to lay over --config's, before --set (repeatable; default: none)")
    ap.add_argument("--resume", metavar="RUN", help="continue the run in this directory from its latest checkpoint, with its own config.yaml")
    dist = ap.add_argument_group("several processes (jax.distributed; under SLURM, found from its variables)")
    dist.add_argument("--coordinator", metavar="HOST:PORT", help="process 0's address (or JAXFORM_COORDINATOR)")
    dist.add_argument("--num-processes", type=int, metavar="N", help="processes in the run (or JAXFORM_NUM_PROCESSES)")
    dist.add_argument("--process-id", type=int, metavar="I", help="this process, 0 to N-1 (or JAXFORM_PROCESS_ID)")
    args = ap.parse_args(argv)
    try:
        parallel.initialize(args.coordinator, args.num_processes, args.process_id)
        if args.resume:
            if args.set or args.overlay:
                raise cfg_mod.ConfigError("--resume", f"a resumed run keeps its own config ({args.resume}/config.yaml); "
                                          "--set and --overlay would be ignored")
            sections = ck.load_sections(args.resume)
            run_dir = args.resume
        else:
            sections = cfg_mod.load(args.config, [o for path in args.overlay for o in cfg_mod.overlay(path)] + args.set)
            tc = sections["train"]
            name = tc.name or f"{os.path.splitext(os.path.basename(args.config))[0]}-{_run_stamp()}"
            run_dir = os.path.join(tc.out, name)
        parallel.make_mesh(sections["train"], sections["agent"].batch_size)  # the device counts, before compiling
    except (cfg_mod.ConfigError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        ts = train(sections, run_dir, resume=bool(args.resume))
    except cfg_mod.ConfigError as e:  # found once the run starts: a checkpoint or a mesh that does not fit
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: nothing after the last checkpoint is kept, and --resume goes on from it
        last = ck.latest_checkpoint(run_dir)
        at = f"the last checkpoint is iteration {os.path.basename(last)}" if last else "no checkpoint was written yet"
        print(f"\ninterrupted: {at} of {sections['train'].iterations}; resume with: "
              f"python -m jaxform.train --resume {run_dir}", file=sys.stderr)
        return 130
    wall = time.perf_counter() - t0
    res = end_of_training_check(ts, sections, run_dir)
    if res is None:  # not process 0
        return 0
    row = res["rows"][0]
    of = f" of seed 0 (of {sections['train'].seeds}; the others: `python -m jaxform.evaluate RUN --agent-seed S`)" \
        if sections["train"].seeds > 1 else ""
    print(f"trained in {wall:.0f} s; single-goal trials{of}: success {row['success']:.1%}, "
          f"collision {row['collision']:.1%}, timeout {row['timeout']:.1%}, "
          f"final formation error {row['final_formation_error_m']:.2f} m")
    print(f"results: {os.path.abspath(run_dir)} (config.yaml, metrics_seed*.csv, checkpoints/, policies/, "
          f"eval/{os.path.basename(res['paths'][0])})")
    if (args.config == DEFAULT_CONFIG and not (args.resume or args.set or args.overlay)
            and jax.process_count() == 1):  # exactly the README's main job: show a trained agent too
        from . import showcase

        shown = showcase.show(run_dir)
        print(f"this short run checks the pipeline and is not expected to learn the task; the committed agent "
              f"{os.path.relpath(showcase.PRETRAINED)} (see its README.md) reaches {showcase.recorded()}")
        print("shown: " + ", ".join(os.path.abspath(x) for x in shown))
    return 0

if __name__ == "__main__":
    code = main()
    if code == 130:
        # Interrupted while XLA compiles, the interpreter's teardown can crash in a compile thread
        # (exit 139 after the message); leave at once instead, every stream flushed.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
