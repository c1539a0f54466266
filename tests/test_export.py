"""`python -m jaxform.export`: the actor and the observation in numpy alone, against the JAX ones."""

import json
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import env, export, policy, train
from jaxform.env.observation import centroid, neighbours, scan
from jaxform.safety import shield

sys.path.insert(0, os.path.dirname(__file__))
from tiny import tiny_sections  # noqa: E402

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
out = {"act": pi.act(d["obs"]), "obs": obs}
if len(sys.argv) > 4:  # the C safety filter through safety_filter.py, one fresh warm start per robot-step
    import safety_filter
    sf = safety_filter.SafetyFilter(sys.argv[1])
    a_safe = []
    for i in range(len(d["obs"])):
        sf.reset()
        a_safe.append(sf(0, d["pose"][i], pi.points(d["obs"][i], d["pose"][i]), d["a_rl"][i], d["scan"][i])[0])
    out["a_safe"] = np.stack(a_safe)
np.savez(sys.argv[3], **out)
"""


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    s = tiny_sections(iterations=2, segment=2)
    train.train(s, str(root / "run"), progress=False)
    assert export.main([str(root / "run"), "--out", str(root / "out"), "--filter", "certified"]) == 0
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
    assert sorted(os.listdir(out)) == ["actor.npz", "filter", "params.json", "policy.py", "safety_filter.py"]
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


@pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None, reason="needs a C compiler and make")
def test_the_exported_c_filter_runs_without_jax_and_equals_the_jax_filter(exported, tmp_path):
    """The deploy loop's last step: observation -> safety_filter.py (the generated C, built with its
    Makefile) -> (v, w), in a process without JAX, against shield.filter_actions on the same robots."""
    root, s = exported
    # one robot-step at a time from a fresh memory: the evasion, which needs 5 past scans, is inert
    out, fp = root / "out", s["filter"].replace(mode="certified", evade=False)
    p = s["env"].replace(n_static_min=8, n_static_max=8)  # cylinders near the robots, so the filter acts
    meta = json.load(open(out / "filter" / "filter.json"))
    assert meta["mode"] == "certified" and meta["evade"] is True and meta["evade_params"]["track_steps"] == 5
    subprocess.run(["make", "-C", str(out / "filter"), "CFLAGS=-O1"], check=True, capture_output=True, timeout=300)
    rec = _recorded(p, n_envs=40, steps=2)  # 240 robot-steps
    lo, hi = env.action_bounds(p)
    rec["a_rl"] = np.asarray(jax.random.uniform(jax.random.PRNGKey(9), (len(rec["obs"]), 2), minval=lo, maxval=hi))
    warm = {"warm": jnp.zeros((len(rec["obs"]), 1, fp.horizon, 2))}  # the filter's memory
    want, _, _ = shield.filter_actions(fp, p, jnp.asarray(rec["pose"])[:, None], jnp.asarray(rec["obs"])[:, None],
                                       jnp.asarray(rec["a_rl"])[:, None], warm)
    np.savez(tmp_path / "rec.npz", **rec)
    subprocess.run([sys.executable, "-c", NO_JAX, str(out), str(tmp_path / "rec.npz"), str(tmp_path / "res.npz"), "c"],
                   check=True, timeout=60)
    got, want = np.load(tmp_path / "res.npz")["a_safe"], np.asarray(want[:, 0])
    assert np.mean(np.abs(want - rec["a_rl"]).max(-1) > 0.05) > 0.1  # the filter changed these actions
    assert np.mean(np.abs(got - want).max(-1) > 1e-3) < 0.01  # float32 JAX, float64 C


SEQUENCE = """
import sys
for m in ("jax", "jaxlib", "flax", "jaxform"):
    sys.modules[m] = None
sys.path.insert(0, sys.argv[1])
import numpy as np, safety_filter
d = np.load(sys.argv[2])  # robot-steps in order: pose (T, M, 3), points (T, M, 3, 2), a_rl (T, M, 2), scan (T, M, R)
T, M = d["pose"].shape[:2]
sf = safety_filter.SafetyFilter(sys.argv[1], n_robots=M)
a, ev = np.zeros((T, M, 2)), np.zeros((T, M), bool)
for t in range(T):
    for i in range(M):
        a[t, i] = sf(i, d["pose"][t, i], d["points"][t, i], d["a_rl"][t, i], d["scan"][t, i])[0]
        ev[t, i] = sf.evading[i]
np.savez(sys.argv[3], a_safe=a, evading=ev)
"""


@pytest.mark.skipif(shutil.which("cc") is None or shutil.which("make") is None, reason="needs a C compiler and make")
def test_the_deployed_filter_evades_moving_obstacles_as_the_jax_filter_does(exported, tmp_path):
    """safety_filter.py's evasion (numpy, between the C filter and the C check) against the certified JAX
    filter with filter.evade over closed-loop episodes among 4 moving obstacles: the same scans, poses
    and proposals in order, each robot's memory carried step to step on both sides."""
    from jaxform.episodes import episode_keys, robot_steps
    from jaxform.protocols import cases
    from jaxform.rollout import heuristic_policy

    root, s = exported
    out = root / "out"
    subprocess.run(["make", "-C", str(out / "filter"), "CFLAGS=-O1"], check=True, capture_output=True, timeout=300)
    meta = json.load(open(out / "filter" / "filter.json"))
    fp = s["filter"].replace(mode="certified", solver="fast", iterations=meta["iterations"])
    assert fp.evade
    case = [c for c in cases("more_obstacles", s["env"], 24, 60) if c.label == "4 dynamic"][0]
    rec = robot_steps(heuristic_policy(case.params), case.params, fp, episode_keys(0, 5, 24), 60)
    want, evading = rec.pop("a_safe"), rec.pop("evading")
    np.savez(tmp_path / "seq.npz", **rec)
    subprocess.run([sys.executable, "-c", SEQUENCE, str(out), str(tmp_path / "seq.npz"), str(tmp_path / "res.npz")],
                   check=True, timeout=300)
    res = np.load(tmp_path / "res.npz")
    assert evading.mean() > 0.01  # the evasion acted on both sides, on the same robot-steps
    assert np.mean(res["evading"] != evading) < 0.005  # measured 0 of 4,320
    assert np.mean(np.abs(res["a_safe"] - want).max(-1) > 1e-3) < 0.005  # float32 JAX, float64 C and numpy: 0.02%


def test_a_run_that_executes_the_gated_solver_exports_the_trainers_k_in_c(exported, tmp_path, capsys):
    """The committed agents execute gated K = 6 (the exact lane's few steps); the C is the fast solver and
    must not inherit that K. filter.json names both. A bad --c-iterations writes nothing."""
    root, _ = exported
    run = tmp_path / "run"
    shutil.copytree(root / "run", run)
    cfg = (run / "config.yaml").read_text()
    head, tail = cfg.split("filter:\n", 1)
    tail = tail.replace("  solver: fast\n", "  solver: gated\n", 1).replace("  iterations: 2\n", "  iterations: 6\n", 1)
    (run / "config.yaml").write_text(head + "filter:\n" + tail)
    assert export.main([str(run), "--out", str(tmp_path / "out"), "--filter", "certified"]) == 0
    meta = json.load(open(tmp_path / "out" / "filter" / "filter.json"))
    assert (meta["solver"], meta["iterations"], meta["run_solver"], meta["run_iterations"]) == \
        ("fast", export.C_ITERATIONS, "gated", 6)
    capsys.readouterr()
    assert export.main([str(run), "--out", str(tmp_path / "bad"), "--c-iterations", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--c-iterations" in err and len(err.splitlines()) == 1 and not (tmp_path / "bad").exists()


def test_export_reports_a_missing_run_in_one_line(tmp_path, capsys):
    assert export.main([str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "nope" in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_the_committed_agent_loads_and_reaches_targets(tmp_path):
    """pretrained/ (what the main job shows): its actor loads from its config alone, and under the
    certified filter it reaches most single-goal targets (its seed 0 recorded over 1,000 trials)."""
    from jaxform import evaluate, showcase

    res = evaluate.evaluate_run(showcase.PRETRAINED, "goal", 40, filter_mode="certified", write=False)
    assert res["rows"][0]["success"] >= 0.6 and res["rows"][0]["collision"] == 0.0
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics_seed0.csv").write_text(
        "iteration,env_steps,goals_per_episode,formation_error,collisions,deviation_penalty\n"
        "1,16,0.5,1.0,0,-1.0\n2,32,0.6,0.9,0,-0.8\n")
    paths = showcase.show(str(tmp_path / "run"))
    assert [os.path.basename(p) for p in paths] == ["curves.png", "pretrained_goal_no_obstacles_0.gif"]
