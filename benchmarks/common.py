"""Shared by the benchmark scripts: machine facts and result files."""

from __future__ import annotations

import os
import time


def setup_host_devices(n: int) -> None:
    """Expose n CPU devices to XLA (one per core) before jax is imported."""
    if n > 1:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n}").strip()


def best_time(f, *calls, repeats: int = 5, reps: int = 1):
    """(first call's seconds, compile included; the best of `repeats` timings of `reps` calls, per call).
    calls: one argument tuple per timing (cycled), so a program can be fed fresh keys. This 2-core
    machine is noisy: the best, not the mean, is its speed."""
    import jax

    calls = calls or ((),)
    t0 = time.perf_counter()
    jax.block_until_ready(f(*calls[0]))
    first = time.perf_counter() - t0
    best = float("inf")
    for r in range(repeats):
        args = calls[(r + 1) % len(calls)]
        t0 = time.perf_counter()
        for _ in range(reps):
            out = f(*args)
        jax.block_until_ready(out)
        best = min(best, (time.perf_counter() - t0) / reps)
    return first, best


def filter_variant(spec: str, base=None):
    """FilterParams for SOLVER:K[:KEY=VALUE...] (e.g. exact:6:screened=2), each value cast to its
    field's type, over `base` (default FilterParams())."""
    from jaxform.safety import FilterParams
    from jaxform.safety.params import check_filter_params

    base = FilterParams() if base is None else base
    solver, k, *extra = spec.split(":")
    kw = {}
    for e in extra:
        key, _, v = e.partition("=")
        if not hasattr(base, key):
            raise SystemExit(f"{spec}: filter has no key {key!r}")
        kw[key] = type(getattr(base, key))(v)
    return check_filter_params(base.replace(solver=solver, iterations=int(k), **kw))


def write_results(name: str, records: list, extra: dict | None = None) -> str:
    """benchmarks/results/NAME.json with the command, date and machine (jaxform.seeds writes them)."""
    from jaxform.seeds import write_results as write

    return write(name, records, extra)
