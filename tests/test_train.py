"""The learner and the fused training program (checkpoints, resume and init_from: test_checkpoint.py)."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import config, train


@pytest.mark.xdist_group("runs")
def test_a_run_compiles_its_training_program_once(runs):
    _, a, _, (n_traces, _) = runs
    np.testing.assert_array_equal(np.asarray(a.iteration), [4, 4])
    assert n_traces == 1  # two segments, one trace


@pytest.mark.xdist_group("runs")
def test_policy_load_and_goal_evaluation(runs):
    from jaxform import checkpoint, evaluate, policy

    root = runs[0]
    run = str(root / "a")
    act = policy.load(run)
    a = act(jnp.zeros((5, 52)))  # trained with 3 robots, runs with 5
    assert a.shape == (5, 2)
    # One full checkpoint kept, the actors of every segment kept.
    assert os.listdir(root / "a" / "checkpoints") == ["4"]
    assert sorted(os.listdir(root / "a" / "policies")) == ["2", "4"]
    latest, _ = checkpoint.load_actor(run, seed=1)
    at4, _ = checkpoint.load_actor(run, seed=1, checkpoint=4)
    seed0, _ = checkpoint.load_actor(run, seed=0)
    for x, y in zip(jax.tree.leaves(latest), jax.tree.leaves(at4)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not all(np.array_equal(np.asarray(x), np.asarray(y))
                   for x, y in zip(jax.tree.leaves(latest), jax.tree.leaves(seed0)))  # seeds differ
    with pytest.raises(FileNotFoundError, match="iteration 3"):
        checkpoint.load_actor(run, checkpoint=3)
    # The end-of-training check (the final state's actor, in memory) is written where `python -m
    # jaxform.evaluate RUN` writes it, with the same rows as that evaluation of the saved checkpoint.
    sections = checkpoint.load_sections(run)
    res = train.end_of_training_check(runs[1], sections, run)
    assert res["paths"][0] == str(root / "a" / "eval" / "goal_paper_episodes4.json")  # not the paper's 1,000
    row = json.load(open(res["paths"][0]))["rows"][0]
    assert row["success"] + row["collision"] + row["timeout"] == pytest.approx(1.0)
    assert 0.0 <= row["final_formation_error_m"] and row["episodes"] == 4
    # the CLI finds it as its own finished evaluation (same file, seed and steps) and does not rerun it
    again = evaluate.evaluate_run(run, "goal", 4, steps=20, skip_existing=True)
    assert again["skipped"] and again["rows"] == json.load(open(res["paths"][0]))["rows"]
    # single-goal tests end on the goal, a collision or the step limit (the paper's); the training's stuck
    # rule is train.eval_stuck_ends, named in the files
    assert json.load(open(res["paths"][0]))["stuck_ends"] is False
    with open(res["paths"][0]) as f:  # a file from before the key, measured with the stuck rule, is not this one
        old = {k: v for k, v in json.load(f).items() if k != "stuck_ends"}
    with open(res["paths"][0], "w") as f:
        json.dump(old, f)
    assert "skipped" not in evaluate.evaluate_run(run, "goal", 4, steps=20, skip_existing=True)
    strict = evaluate.evaluate_run(run, "goal", 4, steps=5, overrides=["train.eval_stuck_ends=true"])
    assert strict["stuck_ends"] is True and "train.eval_stuck_ends=true" in os.path.basename(strict["paths"][0])
    # --set applies on top of the run's config (it used to be ignored for run directories), and names its file.
    _, sections, _ = evaluate.policy_and_sections(run, overrides=["filter.iterations=3", "env.n_robots=5"])
    assert sections["filter"].iterations == 3 and sections["env"].n_robots == 5
    out = evaluate.evaluate_run(run, "goal", 4, steps=5, overrides=["env.n_robots=4"])
    assert out["rows"][0]["n_robots"] == 4 and out["paths"][0].endswith("goal_paper_env.n_robots=4_episodes4_steps5.json")
    with pytest.raises(config.ConfigError, match="agent.lr"):
        evaluate.policy_and_sections(run, overrides=["agent.lr=0.1"])
    # --overlay: a file of keys over the run's config, before --set; its name goes into the file names
    quick = root / "quick.yaml"
    quick.write_text("filter:\n  iterations: 3\nenv:\n  n_robots: 5\n")
    out = evaluate.evaluate_run(run, "goal", 4, steps=5, overrides=["env.n_robots=4"], overlays=[str(quick)])
    assert out["rows"][0]["n_robots"] == 4 and out["paths"][0].endswith("goal_paper_quick_env.n_robots=4_episodes4_steps5.json")
    assert out["overlays"] == [{"file": str(quick), "overrides": ["filter.iterations=3", "env.n_robots=5"]}]
    assert out["overrides"] == ["env.n_robots=4"]
    assert json.load(open(out["paths"][0]))["rows"][0]["n_robots"] == 4
    quick.write_text("agent:\n  lr: 0.1\n")
    with pytest.raises(config.ConfigError, match="agent.lr"):
        evaluate.evaluate_run(run, "goal", 4, steps=5, overlays=[str(quick)])


@pytest.mark.xdist_group("runs")
def test_evaluate_each_trained_seed(runs, capsys):
    """--agent-seed S evaluates the actor of trained seed S into files of its own; a seed the run does not
    have is a clear error, before anything compiles."""
    from jaxform import checkpoint, evaluate, policy

    run = str(runs[0] / "a")
    obs = jax.random.normal(jax.random.PRNGKey(3), (5, 52))
    acts = [evaluate.policy_and_sections(run, agent_seed=s)[0](obs) for s in (0, 1)]
    want = policy.actor_fn(checkpoint.load_actor(run, seed=1)[0], checkpoint.load_actor(run)[1])(obs)
    np.testing.assert_array_equal(np.asarray(acts[1]), np.asarray(want))
    assert not np.allclose(np.asarray(acts[0]), np.asarray(acts[1]))
    args = [run, "--episodes", "4", "--steps", "5", "--filter", "off"]
    assert evaluate.main(args + ["--agent-seed", "1"]) == 0
    one = json.load(open(os.path.join(run, "eval", "goal_off_seed1_episodes4_steps5.json")))
    assert one["agent_seed"] == 1 and one["rows"][0]["episodes"] == 4
    assert not os.path.exists(os.path.join(run, "eval", "goal_off_episodes4_steps5.json"))  # seed 0's name is left alone
    capsys.readouterr()
    assert evaluate.main(args + ["--agent-seed", "2"]) == 2
    assert "agent_seed: " in (err := capsys.readouterr().err) and "2 trained seeds (0 to 1), got 2" in err
    with pytest.raises(config.ConfigError, match=r"seed: .* has 2 trained seeds \(0 to 1\), got -1"):
        checkpoint.load_actor(run, seed=-1)
    with pytest.raises(config.ConfigError, match="agent_seed"):
        evaluate.policy_and_sections("dmpc", agent_seed=1)


def test_bad_train_config_fails_before_compiling(tmp_path, monkeypatch, capsys):
    with pytest.raises(config.ConfigError, match="train.segment: must divide"):
        config.load_dict({"train": {"iterations": 10, "segment": 3}})
    with pytest.raises(config.ConfigError, match="agent.critic"):
        config.load_dict({"agent": {"critic": "transformer"}})
    with pytest.raises(config.ConfigError, match="train.envz: unknown key"):
        config.load_dict({"train": {"envz": 3}})
    assert train.main(["--config", str(tmp_path / "missing.yaml")]) == 2
    # The default config is found from any directory: the bad key, not a missing file, is reported.
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    assert train.main(["--set", "train.envz=3"]) == 2
    assert "train.envz: unknown key" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("filter:\n  iterations: 0\n")  # caught before compiling
    assert train.main(["--overlay", str(bad)]) == 2
    assert "filter.iterations: must be at least 1" in capsys.readouterr().err
    assert train.main(["--resume", str(tmp_path), "--set", "train.iterations=8"]) == 2
    assert "a resumed run keeps its own config" in capsys.readouterr().err


def test_yaml_words_like_off_stay_strings(tmp_path):
    # PyYAML's YAML-1.1 rules read `off`/`on`/`yes` as booleans; `filter.mode=off` must stay a string.
    f = tmp_path / "c.yaml"
    f.write_text("filter:\n  mode: off\n")
    assert config.load(str(f))["filter"].mode == "off"
    assert config.load_dict({}, ["filter.mode=off"])["filter"].mode == "off"
    assert config.load_dict({}, ["filter.mode=certified"])["filter"].mode == "certified"
    assert config.yaml_load("a: [on, yes, true, False]") == {"a": ["on", "yes", True, False]}
    with pytest.raises(config.ConfigError, match="train.keep_checkpoints: expected an integer"):
        config.load_dict({}, ["train.keep_checkpoints=yes"])


def test_plot_draws_mean_and_std_over_seeds(tmp_path):
    from jaxform import plot

    run = tmp_path / "fake"
    run.mkdir()
    for s, goals in enumerate([(0, 1, 2), (1, 2, 5)]):
        rows = ["iteration,env_steps,episodes,return,goals_per_episode,formation_error,collisions,interventions,"
                "deviation_penalty,critic_loss,actor_loss,alpha,wall_s"]
        rows += [f"{i},{i * 10},1,-5,{g},0.5,0,0.1,-0.2,1,1,0.2,1" for i, g in enumerate(goals)]
        (run / f"metrics_seed{s}.csv").write_text("\n".join(rows) + "\n")
    m = plot.read_seeds(str(run))
    assert m["goals_per_episode"].shape == (2, 3)
    np.testing.assert_allclose(m["goals_per_episode"].mean(0), [0.5, 1.5, 3.5])
    out = plot.plot([str(run)], str(tmp_path / "c.png"))
    assert os.path.getsize(out) > 1000


def test_maddpg_baseline_trains_and_loads(tmp_path):
    from jaxform import policy

    s = config.load_dict({"env": {"max_steps": 30}, "filter": {"mode": "off"},
                          "agent": {"algorithm": "maddpg", "critic": "central", "batch_size": 8,
                                    "actor_hidden": [32, 32], "critic_mlp": [32, 32]},
                          "train": {"envs": 4, "iterations": 4, "segment": 4, "warmup": 8, "buffer_size": 64}})
    ts = train.train(s, str(tmp_path / "m"), progress=False)
    for leaf in jax.tree.leaves(ts.learner):
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert policy.load(str(tmp_path / "m"))(jnp.zeros((3, 52))).shape == (3, 2)
    with pytest.raises(config.ConfigError, match="agent.critic: maddpg uses the central critic"):
        config.load_dict({"agent": {"algorithm": "maddpg"}})


@pytest.mark.slow
def test_training_learns_to_move_the_centroid_to_the_target(tmp_path):
    """The learning test that can fail: 2,000 iterations (~40 s) of a small config, then the centroid's
    progress toward the target in 60 steps, against uniform random actions from the same starts.
    Standing still scores 0 and random actions about -0.2 m (a random walk drifts away); the trained
    policy reached 1.7-1.9 m over three seeds. A milder collision penalty (-500, not -7000) keeps the
    small, short run from settling on standing still."""
    from jaxform import env
    from jaxform.env.geometry import safe_norm
    from jaxform.env.observation import centroid
    from jaxform.policy import actor_fn

    sections = config.load_dict({
        "env": {"max_steps": 100, "w_progress": 1000.0, "reward_scale": 0.05, "r_collision": -500.0},
        "filter": {"mode": "off"},
        "agent": {"batch_size": 64, "actor_hidden": [64, 64], "critic_hidden": 32, "critic_mlp": [64, 64], "lr": 1e-3},
        "train": {"envs": 32, "iterations": 2000, "segment": 2000, "warmup": 500, "buffer_size": 50_000,
                  "eval_episodes": 4, "eval_steps": 10}})
    ts = train.train(sections, str(tmp_path / "learn"), progress=False)
    act = actor_fn(jax.tree.map(lambda x: x[0], ts.learner.actor), sections)
    p = sections["env"]
    lo, hi = env.action_bounds(p)

    def progress(policy, steps=60, episodes=256):
        def one(k):
            k0, k1 = jax.random.split(k)
            obs, s = env.reset(k0, p)
            d0 = safe_norm(centroid(s.pose) - s.target)

            def body(c, kk):
                obs, s, alive, d = c
                obs, s, _, term, trunc, info = env.step(kk, s, policy(obs, kk), p)
                return (obs, s, alive & ~(term | trunc), jnp.where(alive, info["d_centroid_target"], d)), None

            (_, _, _, d), _ = jax.lax.scan(body, (obs, s, True, d0), jax.random.split(k1, steps))
            return d0 - d  # the distance gained until the episode's first end

        return float(jnp.mean(jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(7), episodes))))

    learned = progress(lambda o, k: act(o))
    random = progress(lambda o, k: jax.random.uniform(k, (p.n_robots, 2), minval=lo, maxval=hi))
    assert learned > 1.0 and learned > random + 1.0, (learned, random)


@pytest.mark.slow
def test_gated_filter_compiles_in_training_and_logs_its_overflow():
    """The gated solver compacts across the E x N robots inside the vmapped-over-seeds iteration; with
    8 exact slots for 24 robots some engaged robots overflow, and the share is logged."""
    s = config.load_dict({"env": {"max_steps": 30},
                          "filter": {"solver": "gated", "iterations": 4, "screened": 1, "newton": 0, "gate": 20.0,
                                     "gate_group": 24, "gate_share": 0.25},
                          "agent": {"batch_size": 8, "actor_hidden": [32, 32], "critic_hidden": 16, "critic_mlp": [32, 32]},
                          "train": {"envs": 8, "iterations": 4, "segment": 2, "warmup": 8, "buffer_size": 64}})
    ts = train.init_seeds(s)
    ts, m = jax.jit(jax.vmap(train.make_iteration(s)))(ts, None)
    # A 20 m gate engages every robot: 24 robots, 8 slots (the minimum), so exactly 2/3 of them overflow.
    assert float(m["filter_overflow"][0]) == pytest.approx(2 / 3)
    assert np.all(np.isfinite(np.asarray(ts.memory["warm"])))
