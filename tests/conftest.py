import importlib
import os
import shutil
import sys

# Compiling was ~95% of this suite's time on a 2-core CPU: its programs compile for seconds and run for
# milliseconds. XLA's quick settings (LLVM unoptimised, the classic CPU emitters) compile configs/smoke.yaml's
# segment 2x faster, then run it 2.6x slower (docs/notes.md, Speed), and take the suite from
# 1,045 s to 369 s on a 2-core CPU. They change how fast the code runs; a 16-environment, 200-step
# closed loop under the certified check gave the same events, step by step, either way (floats may
# differ in their last bits, which the tests' tolerances allow). JAXFORM_TEST_XLA=default compiles as
# the library does (the CLI and the benchmarks never set these flags).
if os.environ.get("JAXFORM_TEST_XLA") != "default":
    os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0",
                                        "--xla_cpu_use_fusion_emitters=false"]).strip()

import jax
import jax.numpy as jnp
import pytest

from jaxform import env
from jaxform.env.formation import reset_state


_reset = jax.jit(reset_state, static_argnums=1)


def pytest_configure(config):
    # Compiling dominates this suite on a 2-core CPU. A persistent compilation cache, shared by the
    # xdist workers, lets a program compiled once be loaded by every later test (and worker) that
    # builds the same one: each train() call of a fixture, say, builds its segment anew. The main
    # process empties it first (before any worker starts), so that every run is timed cold, as in CI,
    # and the cache holds one run's programs only.
    cache = config.rootpath / ".pytest_cache" / "jax-compilation"
    if not hasattr(config, "workerinput"):
        shutil.rmtree(cache, ignore_errors=True)
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture
def bench_module():
    """Imports a script of benchmarks/ by name; the scripts import each other as top-level modules."""
    path = os.path.join(os.path.dirname(__file__), "..", "benchmarks")
    if path not in sys.path:
        sys.path.insert(0, path)
    return importlib.import_module


def make_state(p: env.EnvParams, pose, target=(3.0, 3.0), circles=(), segments=(), dynamic=(), d_ref=1.0,
               prev_action=None, rects=()):
    """A hand-built state: circles [(x, y, r)], segments [((ax, ay), (bx, by))], dynamic [(x, y, r, vx, vy)],
    rects [(x, y, length, width, phi)] (closed rectangles, as boxes and wall sections are; after the segments,
    in whole groups of four slots)."""
    from jaxform.env.scenarios import _rect_segments

    first = -(-len(segments) // 4) * 4  # rectangles start at a group of four
    used = [True] * len(segments) + [False] * (first - len(segments)) + [True] * (4 * len(rects))
    segments = list(segments) + [((0.0, 0.0), (0.0, 0.0))] * (first - len(segments))
    for x, y, length, width, phi in rects:
        a, b = _rect_segments(jnp.array([x, y], jnp.float32), jnp.float32(length), jnp.float32(width), jnp.float32(phi))
        segments += [(tuple(map(float, a[i])), tuple(map(float, b[i]))) for i in range(4)]
    s = _reset(jax.random.PRNGKey(0), p)
    o = s.obstacles
    C, S, M = o.circle_pos.shape[0], o.seg_a.shape[0], o.dyn_pos.shape[0]
    assert len(circles) <= C and len(segments) <= S and len(dynamic) <= M

    def fill(rows, width, size):
        arr = jnp.zeros((size, width))
        if rows:
            arr = arr.at[: len(rows)].set(jnp.asarray(rows, jnp.float32).reshape(len(rows), width))
        return arr, jnp.arange(size) < len(rows)

    circ, cm = fill(list(circles), 3, C)
    seg, _ = fill([(a[0], a[1], b[0], b[1]) for a, b in segments], 4, S)
    sm = jnp.arange(S) < 0
    sm = sm.at[: len(used)].set(jnp.asarray(used, bool)) if used else sm
    dyn, dm = fill(list(dynamic), 5, M)
    o = o.replace(circle_pos=circ[:, :2], circle_r=circ[:, 2], circle_mask=cm,
                  seg_a=seg[:, :2], seg_b=seg[:, 2:], seg_mask=sm,
                  seg_rect=(jnp.arange(S) >= first) & sm,
                  dyn_pos=dyn[:, :2], dyn_r=dyn[:, 2], dyn_vel=dyn[:, 3:], dyn_mask=dm)
    n = p.n_robots
    return s.replace(pose=jnp.asarray(pose, jnp.float32), obstacles=o, d_ref=jnp.float32(d_ref),
                     targets=jnp.asarray([target], jnp.float32), target_idx=jnp.int32(0),
                     prev_action=jnp.zeros((n, 2)) if prev_action is None else jnp.asarray(prev_action, jnp.float32))


@pytest.fixture
def state_factory():
    return make_state


@pytest.fixture(scope="session")
def runs(tmp_path_factory):
    """Two seeds: run a uninterrupted (4 iterations, 2 segments, traces counted); run b interrupted
    (KeyboardInterrupt) right after its first checkpoint, then resumed. Shared by test_train and test_checkpoint
    (one xdist group, so one worker builds them once): each training program compile costs ~15 s."""
    import time

    from jaxform import train
    from tiny import tiny_sections

    root = tmp_path_factory.mktemp("runs")
    traces = []
    real_iteration, real_save = train.make_iteration, train.ck.save

    def counting(*args):
        it = real_iteration(*args)

        def wrapped(ts, x):
            traces.append(1)
            return it(ts, x)

        return wrapped

    def interrupted(*args, **kw):
        real_save(*args, **kw)
        raise KeyboardInterrupt

    full = tiny_sections(seeds=2, keep_checkpoints=1)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(train, "make_iteration", counting)
        a = train.train(full, str(root / "a"), progress=False)
    n_traces = len(traces)
    with pytest.MonkeyPatch.context() as mp, pytest.raises(KeyboardInterrupt):
        mp.setattr(train.ck, "save", interrupted)
        train.train(full, str(root / "b"), progress=False)
    t = time.perf_counter()
    b = train.train(full, str(root / "b"), resume=True, progress=False)
    return root, a, b, (n_traces, time.perf_counter() - t)
