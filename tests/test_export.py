"""`python -m jaxform.export`: the actor and the observation in numpy alone, against the JAX ones."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import env, export, policy, train
from jaxform.env.observation import centroid, neighbours, scan

sys.path.insert(0, os.path.dirname(__file__))
from test_train import tiny_sections  # noqa: E402

NO_JAX = """
import sys
for m in ("jax", "jaxlib", "flax", "jaxform"):
    sys.modules[m] = None  # importing any of them now fails
sys.path.insert(0, sys.argv[1])
import numpy as np, policy
d = np.load(sys.argv[2])
pi = policy.Policy(sys.argv[1])
obs = np.stack([pi.observe(*(d[k][i] for k in ("scan", "pose", "nbrs", "target", "centroid", "d_ref", "prev")))
                for i in range(len(d["scan"]))])
np.savez(sys.argv[3], act=pi.act(d["obs"]), obs=obs)
"""


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    s = tiny_sections(iterations=2, segment=2)
    train.train(s, str(root / "run"), progress=False)
    assert export.main([str(root / "run"), "--out", str(root / "out")]) == 0
    return root, s


def _knowledge(s, p):
    """One environment: each robot's observation and what it is built from."""
    ranges = scan(s, p)  # (N, R)
    n = p.n_robots
    return {"obs": env.formation.observe(s, p, ranges)[0], "scan": ranges, "pose": s.pose,
            "nbrs": s.pose[neighbours(n), :2], "target": jnp.broadcast_to(s.target, (n, 2)),
            "centroid": jnp.broadcast_to(centroid(s.pose), (n, 2)), "d_ref": jnp.broadcast_to(s.d_ref, (n,)),
            "prev": s.prev_action}


def _recorded(p, n_envs=50, steps=7):
    """1,050 robot observations of random closed-loop play, with what each robot knew."""
    lo, hi = env.action_bounds(p)
    keys = jax.random.split(jax.random.PRNGKey(3), n_envs)
    _, s = jax.vmap(env.reset, (0, None))(keys, p)
    rows = []
    for t in range(steps):
        a = jax.random.uniform(jax.random.PRNGKey(t), (n_envs, p.n_robots, 2), minval=lo, maxval=hi)
        _, s, *_ = jax.vmap(env.step_env, (0, 0, 0, None))(keys, s, a, p)
        rows.append(jax.vmap(lambda x: _knowledge(x, p))(s))
    return {k: np.concatenate([np.asarray(r[k]).reshape((-1,) + np.asarray(r[k]).shape[2:]) for r in rows])
            for k in rows[0]}


def test_numpy_policy_equals_the_jitted_one_without_importing_jax(exported, tmp_path):
    root, s = exported
    out = root / "out"
    assert sorted(os.listdir(out)) == ["actor.npz", "params.json", "policy.py"]
    assert json.load(open(out / "params.json"))["obs_dim"] == env.obs_dim(s["env"])
    rec = _recorded(s["env"])
    assert rec["obs"].shape == (1050, 52)
    np.savez(tmp_path / "rec.npz", **rec)
    subprocess.run([sys.executable, "-c", NO_JAX, str(out), str(tmp_path / "rec.npz"), str(tmp_path / "res.npz")],
                   check=True, timeout=60)
    res = np.load(tmp_path / "res.npz")
    act = policy.load(str(root / "run"))
    np.testing.assert_allclose(res["act"], np.asarray(act(jnp.asarray(rec["obs"]))), atol=1e-5)
    # the observation rebuilt from the robot's own data: every column, angles to 1e-5 rad
    np.testing.assert_allclose(res["obs"], rec["obs"], atol=1e-5)


def test_export_reports_a_missing_run_in_one_line(tmp_path, capsys):
    assert export.main([str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "nope" in err and len(err.splitlines()) == 1
