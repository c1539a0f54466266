"""Run directories on disk: the config, orbax checkpoints of the full training state, and the actors.

The one module that `train` (save, resume, init_from), `evaluate` and `policy` (load an actor) share.
Loading an actor reads only the learner's arrays: neither the replay buffer (GBs at the paper's budget)
nor the environments are read or built.

    RUN/config.yaml            the run's sections (config.load_dict reads them back)
    RUN/checkpoints/<it>/      the full TrainState (orbax), the latest `train.keep_checkpoints` kept
    RUN/policies/<it>/         the actors alone (seeds stacked), one per segment
"""

from __future__ import annotations

import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np

from . import config as cfg_mod
from . import env, parallel
from .agents import algorithm


def checkpoint_dir(run_dir: str) -> str:
    return os.path.abspath(os.path.join(run_dir, "checkpoints"))


def policy_dir(run_dir: str) -> str:
    return os.path.abspath(os.path.join(run_dir, "policies"))


def load_sections(run_dir: str):
    """The sections a run was trained with (RUN/config.yaml), checked like any config."""
    if not os.path.isdir(run_dir):
        raise FileNotFoundError(f"{run_dir}: no such run directory")
    path = os.path.join(run_dir, "config.yaml")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{run_dir} is not a run directory (no config.yaml)")
    with open(path) as f:
        return cfg_mod.load_dict(cfg_mod.yaml_load(f))


def _flat(tree) -> dict:
    """{path: leaf} of the non-empty leaves: orbax refuses zero-size arrays (empty obstacle slots)."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(k): v for k, v in leaves if np.size(v) > 0}


def save(run_dir: str, ts, keep: int = 0):
    """An orbax checkpoint of the full training state `ts` (any pytree with `.learner.actor` and a
    per-seed `.iteration`), named by its iteration, and a small one of the actors alone. With keep > 0
    only the latest `keep` full checkpoints stay (each holds the replay buffer)."""
    import orbax.checkpoint as ocp

    it = str(int(parallel.host(ts.iteration)[0]))
    with ocp.StandardCheckpointer() as ck:
        ck.save(os.path.join(checkpoint_dir(run_dir), it), _flat(ts), force=True)
        ck.save(os.path.join(policy_dir(run_dir), it), ts.learner.actor, force=True)
    if keep > 0 and parallel.is_main():
        d = checkpoint_dir(run_dir)
        for old in sorted((int(x) for x in os.listdir(d) if x.isdigit()))[:-keep]:
            shutil.rmtree(os.path.join(d, str(old)))


def saved_policies(run_dir: str) -> list:
    """The iterations at which RUN/policies/ holds the actors, ascending ([] where there are none)."""
    d = policy_dir(run_dir)
    return sorted(int(x) for x in os.listdir(d) if x.isdigit()) if os.path.isdir(d) else []


def latest_checkpoint(run_dir: str) -> str | None:
    d = checkpoint_dir(run_dir)
    if not os.path.isdir(d):
        return None
    steps = sorted(int(x) for x in os.listdir(d) if x.isdigit())
    return os.path.join(d, str(steps[-1])) if steps else None


def restore(path: str, like):
    """The state saved at `path`, with `like`'s structure (and its empty leaves)."""
    import orbax.checkpoint as ocp

    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _flat(like))
    with ocp.StandardCheckpointer() as ck:
        try:
            saved = ck.restore(path, abstract)
        except (ValueError, KeyError, TypeError) as e:
            raise _mismatch(path, e) from None
    paths, treedef = jax.tree_util.tree_flatten_with_path(like)
    return jax.tree_util.tree_unflatten(treedef, [saved.get(jax.tree_util.keystr(k), v) for k, v in paths])


def _mismatch(path: str, e: Exception) -> Exception:
    """A checkpoint whose arrays do not fit the config it is restored with: one line, the first of orbax's."""
    first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
    return cfg_mod.ConfigError("checkpoint", f"{path} was saved with another config than the one given ({first})")


def learner_shapes(sections):
    """The seeds' stacked learner as shapes only (jax.ShapeDtypeStruct leaves): nothing is allocated."""
    p, ac, tc = sections["env"], sections["agent"], sections["train"]
    init = lambda k: algorithm(ac).init(k, ac, p.n_robots, env.obs_dim(p))  # noqa: E731
    return jax.eval_shape(lambda: jax.vmap(init)(jax.random.split(jax.random.PRNGKey(0), tc.seeds)))


def restore_learner(path: str, sections, fill=None):
    """Only the learner (networks, optimisers, temperature) of the full checkpoint at `path`,
    saved by a run with `sections`. At 3 seeds the replay buffers alone are ~4 GB, and restoring the
    whole state for its learner ran a 24 GB machine out of memory. A leaf the checkpoint lacks (saved
    before that leaf existed) comes from `fill` (a learner of the same structure), else zeros."""
    import orbax.checkpoint as ocp

    like = learner_shapes(sections)
    abstract = {".learner" + k: v for k, v in _flat(like).items()}  # _flat's keys, as saved
    with ocp.PyTreeCheckpointer() as ck:
        try:
            saved = ck.restore(path, args=ocp.args.PyTreeRestore(
                item=abstract, restore_args=ocp.checkpoint_utils.construct_restore_args(abstract), partial_restore=True))
        except (ValueError, KeyError, TypeError) as e:
            raise _mismatch(path, e) from None
    # a key the checkpoint lacks comes back as its abstract shape (orbax's partial restore), or not at all
    saved = {k: v for k, v in saved.items() if not isinstance(v, jax.ShapeDtypeStruct)}
    for k, v in saved.items():  # a partial restore takes the arrays as saved: their shapes are checked here
        if np.shape(v) != abstract[k].shape:
            raise _mismatch(path, ValueError(f"{k}: saved {np.shape(v)}, the config needs {abstract[k].shape}"))
    paths, treedef = jax.tree_util.tree_flatten_with_path(like)
    keys = [".learner" + jax.tree_util.keystr(k) for k, _ in paths]
    fills = jax.tree.leaves(fill) if fill is not None else [jnp.zeros(v.shape, v.dtype) for _, v in paths]
    return jax.tree_util.tree_unflatten(treedef, [np.asarray(saved[k]) if k in saved else f
                                                  for k, f in zip(keys, fills)])


def load_actor(run_dir: str, seed: int = 0, checkpoint: int | None = None):
    """(actor params of trained seed `seed`, sections): from the latest full checkpoint, or from the actors
    saved at iteration `checkpoint` (RUN/policies/<iteration>); a run without checkpoints whose actors are
    saved at one iteration alone loads those."""
    import orbax.checkpoint as ocp

    sections = load_sections(run_dir)
    n = sections["train"].seeds
    if not 0 <= seed < n:
        has = f"{n} trained seeds (0 to {n - 1})" if n > 1 else "1 trained seed (0)"
        raise cfg_mod.ConfigError("seed", f"{run_dir} has {has}, got {seed}")
    if checkpoint is None:
        path = latest_checkpoint(run_dir)
        if path is not None:
            actors = restore_learner(path, sections).actor
        else:  # the actors alone: at one iteration (a deployment copy, e.g. pretrained/recipe) they are the agent
            saved = saved_policies(run_dir)
            if len(saved) != 1:  # several: which one is the user's choice, not ours
                hint = f"; its actors are saved at iterations {saved}: choose one with --checkpoint" if saved else ""
                raise FileNotFoundError(f"no checkpoint in {run_dir}{hint}")
            checkpoint = saved[0]
    if checkpoint is not None:
        path = os.path.join(policy_dir(run_dir), str(checkpoint))
        if not os.path.isdir(path):
            raise FileNotFoundError(f"no policy saved at iteration {checkpoint} in {run_dir}")
        with ocp.StandardCheckpointer() as ck:
            try:
                actors = ck.restore(path, learner_shapes(sections).actor)
            except (ValueError, KeyError, TypeError) as e:
                raise _mismatch(path, e) from None
    return jax.tree.map(lambda x: x[seed], actors), sections


def slim(run_dir: str, out_dir: str, iteration: int | None = None) -> str:
    """A copy of a run without its replay buffer or environments: config.yaml, its metrics (the report's
    training time and curves), one checkpoint's learner alone (saved under the same keys; the latest, or
    `iteration`'s) and its actors. `train.init_from` and
    `evaluate` read it as they read the run (a few MB at 3 seeds, against GBs, so a trained stage can be
    committed); it cannot be resumed. Returns out_dir."""
    import orbax.checkpoint as ocp

    sections = load_sections(run_dir)
    path = latest_checkpoint(run_dir) if iteration is None else os.path.join(checkpoint_dir(run_dir), str(iteration))
    if path is None or not os.path.isdir(path):
        raise FileNotFoundError(f"no checkpoint {'' if iteration is None else iteration} in {run_dir}")
    learner = restore_learner(path, sections)
    os.makedirs(out_dir, exist_ok=True)
    shutil.copy(os.path.join(run_dir, "config.yaml"), os.path.join(out_dir, "config.yaml"))
    for name in sorted(os.listdir(run_dir)):
        if name.startswith("metrics_seed") and name.endswith(".csv"):
            shutil.copy(os.path.join(run_dir, name), os.path.join(out_dir, name))
    it = os.path.basename(path)
    if os.path.isdir(os.path.join(policy_dir(run_dir), it)):
        shutil.copytree(os.path.join(policy_dir(run_dir), it), os.path.join(policy_dir(out_dir), it), dirs_exist_ok=True)
    with ocp.StandardCheckpointer() as ck:
        ck.save(os.path.join(checkpoint_dir(out_dir), it),
                {".learner" + k: v for k, v in _flat(learner).items()}, force=True)
    return out_dir


def widen_inputs(learner, like, at: int):
    """A source learner fitted to `like`'s shapes: a one-seed source broadcast to every seed, and (stage 2
    with env.observe_stuck from a stage 1 without it) a kernel that reads observations of `at` columns, alone or each followed by an action
    (actor; attention critic; central critic: its own and every robot's, N + 1 blocks), gets a zero row
    after each block's observation, as do Adam's moments of it, so the networks compute what they did
    (the new column starts with no weight). Any other mismatch is a ConfigError."""
    def fit(path, x, ref):
        x = np.asarray(x)
        if x.shape[:1] == (1,):  # a one-seed source starts every seed
            x = np.broadcast_to(x, ref.shape[:1] + x.shape[1:])
        if x.shape[1:] == tuple(ref.shape[1:]):
            return x
        grow = ref.shape[-2] - x.shape[-2] if x.ndim == len(ref.shape) >= 3 else 0
        block = x.shape[-2] // grow if grow > 0 else 0
        if grow > 0 and x.shape[-1] == ref.shape[-1] and block * grow == x.shape[-2] and block in (at, at + 2):
            return np.insert(x, [j * block + at for j in range(grow)], 0.0, axis=-2)
        raise cfg_mod.ConfigError("train.init_from", f"{jax.tree_util.keystr(path)}: the source has shape "
                                  f"{x.shape[1:]}, this run needs {tuple(ref.shape[1:])}")

    return jax.tree_util.tree_map_with_path(fit, learner, like)
