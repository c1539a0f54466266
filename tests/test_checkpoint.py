"""Checkpoints: resume, train.init_from (stage 2 from stage 1, one seed to many, a widened observation),
partial restores, a checkpoint from another config, slim copies. The `runs` fixture is in conftest.py."""

import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import config, train
from tiny import stage_two, tiny_sections

@pytest.mark.xdist_group("runs")
def test_resume_equals_uninterrupted(runs):
    root, a, b, (_, resume_s) = runs
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):  # the full state: learner, buffer, envs, RNG
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    rows = open(root / "b" / "metrics_seed0.csv").read().strip().splitlines()
    assert rows[0].startswith("iteration,") and len(rows) > 2
    # Training wall-clock carries over the resume (it used to restart from 0): the last row is the
    # first part's time plus the part of the resumed call after its restore.
    col = rows[0].split(",").index("wall_s")
    its = [float(r.split(",")[0]) for r in rows[1:]]
    walls = [float(r.split(",")[col]) for r in rows[1:]]
    first = walls[its.index(2.0)]
    assert its == sorted(its) and walls == sorted(walls)
    assert first < walls[-1] <= first + resume_s


@pytest.mark.xdist_group("runs")
def test_stage_two_starts_from_stage_ones_agents(runs):
    # Another scenario (obstacle slots change the state's structure), the agents of run a; with the
    # warm-up longer than the run no update happens, so the learner is still exactly a's.
    root, a, _, _ = runs
    ts = train.train(stage_two(root / "a"), str(root / "stage2"), progress=False)
    for x, y in zip(jax.tree.leaves(a.learner), jax.tree.leaves(ts.learner)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert ts.env_state.obstacles.circle_pos.shape == (2, 4, 2, 2)  # (seeds, E, slots, xy)


@pytest.mark.xdist_group("runs")
def test_a_one_seed_stage_one_starts_every_seed_of_stage_two(runs, tmp_path):
    import yaml

    from jaxform import checkpoint

    root = runs[0]
    one = tiny_sections(seeds=1)
    src = train.init_seeds(one)
    os.makedirs(tmp_path / "s1")
    (tmp_path / "s1" / "config.yaml").write_text(yaml.safe_dump(config.to_dict(one)))
    checkpoint.save(str(tmp_path / "s1"), src)
    ts = train.train(stage_two(tmp_path / "s1"), str(tmp_path / "stage2"), progress=False)  # the program above
    for x, y in zip(jax.tree.leaves(src.learner), jax.tree.leaves(ts.learner)):
        assert np.shape(y)[0] == 2
        for seed in range(2):
            np.testing.assert_array_equal(np.asarray(x)[0], np.asarray(y)[seed])
    # Two seeds cannot start three: one line naming the key, before anything is built.
    with pytest.raises(config.ConfigError, match=r"train.init_from: .* trained 2 seeds; this run has train.seeds 3"):
        train.train(stage_two(root / "a", seeds=3), str(tmp_path / "bad"), progress=False)
    assert not os.path.exists(tmp_path / "bad" / "config.yaml")


def test_restore_learner_fills_a_leaf_the_checkpoint_lacks(tmp_path):
    """A checkpoint saved before a learner leaf existed (here the temperature, removed by hand): init_from
    and policy loading read every leaf it has, and take the missing one from `fill` (zeros without)."""
    import orbax.checkpoint as ocp

    from jaxform import checkpoint

    s = tiny_sections()
    ts = train.init_seeds(s)
    flat = checkpoint._flat(ts)
    del flat[".learner.log_alpha"]
    with ocp.StandardCheckpointer() as ck:
        ck.save(str(tmp_path / "old"), flat)
    fill = ts.learner.replace(log_alpha=ts.learner.log_alpha + 1.5)
    got = checkpoint.restore_learner(str(tmp_path / "old"), s, fill=fill)
    np.testing.assert_allclose(np.asarray(got.log_alpha), np.asarray(fill.log_alpha))
    for a, b in zip(jax.tree.leaves(got.actor), jax.tree.leaves(ts.learner.actor)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(checkpoint.restore_learner(str(tmp_path / "old"), s).log_alpha[0]) == 0.0


@pytest.mark.xdist_group("runs")
def test_a_checkpoint_from_another_config_is_one_error_line(runs, tmp_path, capsys):
    import shutil

    import yaml

    from jaxform import evaluate

    run = tmp_path / "a"
    shutil.copytree(runs[0] / "a", run)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["agent"]["actor_hidden"] = [16, 16]  # not the networks the checkpoint holds
    cfg["train"]["iterations"] = 6
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    capsys.readouterr()
    assert train.main(["--resume", str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: checkpoint: ") and "saved with another config" in err and len(err.splitlines()) == 1
    assert evaluate.main([str(run)]) == 2
    err = capsys.readouterr().err.strip()
    assert "saved with another config" in err and len(err.splitlines()) == 1
    assert sorted(os.listdir(run / "checkpoints")) == ["4"]  # nothing lost


@pytest.mark.xdist_group("runs")
def test_a_stage_two_that_observes_the_stuck_counter_starts_from_one_that_does_not(runs, tmp_path):
    # env.observe_stuck adds one observation column: the source's kernels that read the observation get
    # a zero row for it, so the actor and critics compute exactly what they did, whatever the column holds.
    from jaxform import env, export
    from jaxform.agents import masac

    root, a, _, _ = runs
    sec = stage_two(root / "a")
    sec = config.load_dict(config.to_dict(sec), ["env.observe_stuck=true"])
    ts = train.train(sec, str(tmp_path / "stage2"), progress=False)
    p = sec["env"]
    actor, critic = masac.networks(sec["agent"])
    obs = jax.random.normal(jax.random.PRNGKey(0), (3, env.obs_dim(p)))  # (N, 53): the last column random
    act = jax.random.uniform(jax.random.PRNGKey(1), (3, 2))
    for seed in range(2):
        old = jax.tree.map(lambda x: x[seed], a.learner)
        new = jax.tree.map(lambda x: x[seed], ts.learner)
        np.testing.assert_allclose(actor.apply(new.actor, obs)[0], actor.apply(old.actor, obs[:, :-1])[0], atol=1e-6)
        np.testing.assert_allclose(critic.apply(new.critic, obs, act), critic.apply(old.critic, obs[:, :-1], act),
                                   atol=1e-5)
        assert not np.asarray(new.actor_opt[0].mu["params"]["MLP_0"]["Dense_0"]["kernel"])[-1].any()
    # The other way round is refused in one line, before anything is built.
    with pytest.raises(config.ConfigError, match="env.observe_stuck"):
        train.train(stage_two(tmp_path / "stage2"), str(tmp_path / "bad"), progress=False)
    assert not os.path.exists(tmp_path / "bad" / "config.yaml")
    # The JAX-free policy builds that observation from the stuck count it is given, and acts as the jitted one.
    import importlib.util
    import json

    from jaxform import policy
    export.export(str(tmp_path / "stage2"), str(tmp_path / "exp"), filter_mode="off")
    spec = importlib.util.spec_from_file_location("deployed", tmp_path / "exp" / "policy.py")
    deployed = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(deployed)
    pi = deployed.Policy(str(tmp_path / "exp"))
    assert json.load(open(tmp_path / "exp" / "params.json"))["obs_dim"] == 53
    scan_ = np.full(40, 3.5, np.float32)
    args = (scan_, [0.0, 0.0, 0.0], [[1.0, 0.0], [0.0, 1.0]], [2.0, 2.0], [0.3, 0.3], 1.0, [0.1, 0.0])
    o = pi.observe(*args, stuck_count=12)
    assert o.shape == (53,) and o[-1] == pytest.approx(12 / p.stuck_steps)
    assert pi.observe(*args, stuck_count=99)[-1] == 1.0
    with pytest.raises(ValueError, match="stuck_count"):
        pi.observe(*args)
    np.testing.assert_allclose(pi.act(o), policy.load(str(tmp_path / "stage2"))(jnp.asarray(o)[None])[0], atol=1e-5)


@pytest.mark.xdist_group("runs")
def test_widening_a_central_critic_and_maddpg(tmp_path):
    # The central critic reads its own (observation, action) and every robot's: N + 1 blocks, each
    # widened after its observation; MADDPG's actor and critic alike. Outputs equal, the new column aside.
    import yaml

    from jaxform import checkpoint, env
    from jaxform.agents import algorithm

    for algo in ("masac", "maddpg"):
        agent = {"algorithm": algo, "critic": "central"}
        one = config.load_dict(config.to_dict(tiny_sections(seeds=1)), [f"agent.{k}={v}" for k, v in agent.items()])
        src = train.init_seeds(one)
        os.makedirs(tmp_path / algo)
        (tmp_path / algo / "config.yaml").write_text(yaml.safe_dump(config.to_dict(one)))
        checkpoint.save(str(tmp_path / algo), src)
        sec = config.load_dict(config.to_dict(stage_two(tmp_path / algo, seeds=1)),
                               ["env.observe_stuck=true"] + [f"agent.{k}={v}" for k, v in agent.items()])
        ts = train.train(sec, str(tmp_path / f"{algo}_2"), progress=False)
        mod = algorithm(sec["agent"])
        actor, critic = mod.networks(sec["agent"])
        obs = jax.random.normal(jax.random.PRNGKey(0), (3, env.obs_dim(sec["env"])))
        act = jax.random.uniform(jax.random.PRNGKey(1), (3, 2))
        old, new = (jax.tree.map(lambda x: x[0], t.learner) for t in (src, ts))
        np.testing.assert_allclose(critic.apply(new.critic, obs, act), critic.apply(old.critic, obs[:, :-1], act),
                                   atol=1e-5, err_msg=algo)
        np.testing.assert_allclose(jax.tree.leaves(actor.apply(new.actor, obs))[0],
                                   jax.tree.leaves(actor.apply(old.actor, obs[:, :-1]))[0], atol=1e-6, err_msg=algo)


@pytest.mark.xdist_group("runs")
def test_a_slim_copy_starts_stage_two_and_evaluates_like_its_run(runs, tmp_path):
    """checkpoint.slim keeps the learner (no buffer): init_from from it gives the learner init_from from the
    run gives, and the actor evaluate loads is the run's; the copy has no replay buffer on disk."""
    from jaxform import checkpoint

    root = runs[0]
    small = checkpoint.slim(str(root / "a"), str(tmp_path / "slim"))
    assert (tmp_path / "slim" / "metrics_seed0.csv").read_text() == (root / "a" / "metrics_seed0.csv").read_text()
    full_bytes = sum(f.stat().st_size for f in (root / "a" / "checkpoints").rglob("*") if f.is_file())
    slim_bytes = sum(f.stat().st_size for f in (tmp_path / "slim" / "checkpoints").rglob("*") if f.is_file())
    assert slim_bytes < full_bytes
    sec = checkpoint.load_sections(small)  # what train's init_from reads, from either directory
    from_run = checkpoint.restore_learner(checkpoint.latest_checkpoint(str(root / "a")), sec)
    from_slim = checkpoint.restore_learner(checkpoint.latest_checkpoint(small), sec)
    for x, y in zip(jax.tree.leaves(from_run), jax.tree.leaves(from_slim)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert float(sum(np.abs(np.asarray(x)).sum() for x in jax.tree.leaves(from_slim))) > 0.0
    # and a stage 2 trains from it
    ts = train.train(stage_two(small), str(tmp_path / "stage2"), progress=False)
    for x, y in zip(jax.tree.leaves(from_slim.actor), jax.tree.leaves(ts.learner.actor)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))  # warm-up outlasts it: no update yet
    a_run, _ = checkpoint.load_actor(str(root / "a"), seed=1)
    a_slim, _ = checkpoint.load_actor(small, seed=1)
    for x, y in zip(jax.tree.leaves(a_run), jax.tree.leaves(a_slim)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # without its learner the copy's one saved actors are the agent; with two saved, the user chooses
    shutil.rmtree(tmp_path / "slim" / "checkpoints")
    for x, y in zip(jax.tree.leaves(a_run), jax.tree.leaves(checkpoint.load_actor(small, seed=1)[0])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    shutil.copytree(root / "a" / "policies" / "2", tmp_path / "slim" / "policies" / "2")
    with pytest.raises(FileNotFoundError, match=r"iterations \[2, 4\]: choose one"):
        checkpoint.load_actor(small, seed=1)
    # a named iteration: the earliest full checkpoint kept, under its own number; a missing one is an error
    its = sorted(int(d) for d in os.listdir(checkpoint.checkpoint_dir(str(root / "a"))) if d.isdigit())
    early = checkpoint.slim(str(root / "a"), str(tmp_path / "early"), iteration=its[0])
    assert checkpoint.latest_checkpoint(early).endswith(os.sep + str(its[0]))
    want = checkpoint.restore_learner(os.path.join(checkpoint.checkpoint_dir(str(root / "a")), str(its[0])), sec)
    for x, y in zip(jax.tree.leaves(want), jax.tree.leaves(checkpoint.restore_learner(checkpoint.latest_checkpoint(early), sec))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(FileNotFoundError, match=str(its[-1] + 1)):
        checkpoint.slim(str(root / "a"), str(tmp_path / "none"), iteration=its[-1] + 1)
