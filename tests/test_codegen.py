"""The safety filter as C (jaxform.safety.codegen) against jaxform's own filter, on the inputs it meets
in closed loop among cylinders and neighbours."""

import ctypes
import shutil
import subprocess

import jax
import numpy as np
import pytest

from jaxform import env
from jaxform.safety import FilterParams, codegen
from jaxform.safety.closed_loop import filter_inputs

P = env.EnvParams(n_static_min=3, n_static_max=3, max_steps=200)
FP = FilterParams(mode="certified", iterations=10, evade=False)  # the NMPC and check (the evasion: deploy_filter.py)


def closed_loop(n_envs=24, steps=45):
    return filter_inputs(jax.random.PRNGKey(7), P, FP, n_envs, steps)


def run_function(f, d):
    """The casadi Function on every row of d."""
    m = len(d["x0"])
    out = f.map(m)(*(d[k].T for k in ("x0", "a_rl", "points", "warm", "ranges")))
    return {"a_nmpc": np.asarray(out[0]).T, "a_safe": np.asarray(out[1]).T, "warm_next": np.asarray(out[2]).T,
            "fallback": np.asarray(out[5]).T}


@pytest.fixture(scope="module")
def loop64():
    with jax.enable_x64(True):
        return closed_loop()


def test_the_function_is_the_jax_filter_step_for_step(loop64):
    d = loop64
    assert len(d["x0"]) == 3240
    # the instances exercise the filter: it changes actions, and each fallback of the certified check occurs
    assert d["changed"].mean() > 0.2
    assert set(np.unique(d["fallback"])) == {0, 1, 2}
    got = run_function(codegen.filter_function(FP, P.n_rays), d)
    np.testing.assert_allclose(got["a_safe"], d["a_safe"], atol=1e-9)
    np.testing.assert_allclose(got["warm_next"], d["warm_next"], atol=1e-9)
    np.testing.assert_array_equal(got["fallback"], d["fallback"])


def test_paper_mode_sends_the_nmpc_action_unchecked(loop64):
    d = {k: v[:200] for k, v in loop64.items()}
    f = codegen.filter_function(FP.replace(mode="paper"), P.n_rays)
    out = f.map(200)(*(d[k].T for k in ("x0", "a_rl", "points", "warm", "ranges")))
    np.testing.assert_array_equal(np.asarray(out[1]), np.asarray(out[0]))
    assert not np.any(np.asarray(out[5]))


@pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None, reason="needs a C compiler and make")
def test_compiled_c_equals_the_function_and_the_trained_float32_filter(loop64, tmp_path):
    codegen.write_c(FP, P.n_rays, str(tmp_path))
    subprocess.run(["make", "-C", str(tmp_path), "CFLAGS=-O1"], check=True, capture_output=True, timeout=300)
    fn = codegen.load_c(str(tmp_path / "libjaxform_filter.so"))

    def c_filter(d):
        a, warm, k = np.zeros((len(d["x0"]), 2)), d["warm"].copy(), []
        for i in range(len(a)):
            args = [np.ascontiguousarray(d[key][i]) for key in ("x0", "a_rl", "points", "ranges")]
            k.append(fn(*codegen.c_args(*args, warm[i], a[i])))
        return a, warm, np.asarray(k)

    a, warm, k = c_filter(loop64)
    np.testing.assert_allclose(a, loop64["a_safe"], atol=1e-9)
    # the check's own entry point (the deployed evasion's action goes through it) on the NMPC's actions
    a_nmpc = run_function(codegen.filter_function(FP, P.n_rays), loop64)["a_nmpc"]
    check = ctypes.CDLL(str(tmp_path / "libjaxform_filter.so")).jaxform_certify
    check.argtypes, check.restype = [ctypes.POINTER(ctypes.c_double)] * 3, ctypes.c_int
    ptr = lambda x: x.ctypes.data_as(ctypes.POINTER(ctypes.c_double))  # noqa: E731
    for i in range(0, len(a), 7):
        nmpc, ranges, out = np.ascontiguousarray(a_nmpc[i]), np.ascontiguousarray(loop64["ranges"][i]), np.zeros(2)
        assert check(ptr(nmpc), ptr(ranges), ptr(out)) == loop64["fallback"][i, 0]
        np.testing.assert_allclose(out, loop64["a_safe"][i], atol=1e-12)
    np.testing.assert_allclose(warm, loop64["warm_next"], atol=1e-9)
    np.testing.assert_array_equal(k, loop64["fallback"][:, 0])
    # Against the filter as it trains (float32): the C in float64 on the same inputs. The gap is float32's
    # rounding carried through 10 steps, and in rare solves another local solution (docs/deploy.md).
    d32 = closed_loop(n_envs=12)
    a, _, k = c_filter(d32)
    gap = np.abs(a - d32["a_safe"]).max(-1)
    assert np.quantile(gap, 0.99) < 1e-5 and gap.max() < 0.05 and np.mean(k == d32["fallback"][:, 0]) > 0.99
