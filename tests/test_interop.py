"""The PettingZoo and JaxMARL adapters (jaxform/interop/) against their own API checks and the JAX env."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import config, env
from jaxform.interop import jaxmarl as jm
from jaxform.interop import pettingzoo as pz


def test_pettingzoo_parallel_api_test_passes():
    from pettingzoo.test import parallel_api_test

    parallel_api_test(pz.parallel_env(max_steps=80), num_cycles=1000)


def test_pettingzoo_seeded_rollout_equals_the_jax_env():
    e = pz.parallel_env(max_steps=40)
    p = e.core.params
    rng = np.random.default_rng(0)
    actions = rng.uniform(e.core.action_low, e.core.action_high, (25, 3, 2)).astype(np.float32)
    obs, _ = e.reset(seed=7)
    key, k = jax.random.split(jax.random.PRNGKey(7))
    ref_obs, s = env.reset(k, p)
    np.testing.assert_allclose(np.stack([obs[a] for a in e.possible_agents]), ref_obs, atol=1e-6)
    for a in actions:
        obs, rew, term, trunc, _ = e.step({ag: a[i] for i, ag in enumerate(e.agents)})
        key, k = jax.random.split(key)
        ref_obs, s, r, t, tr, _ = env.step_env(k, s, jnp.asarray(a), p, jnp.asarray(a))
        np.testing.assert_allclose(np.stack([obs[ag] for ag in e.possible_agents]), ref_obs, atol=1e-5)
        np.testing.assert_allclose([rew[ag] for ag in e.possible_agents], r, rtol=1e-5, atol=1e-4)
        assert term["robot_0"] == bool(t) and trunc["robot_0"] == bool(tr)
        if not e.agents:
            break


def test_pettingzoo_with_the_certified_filter_drives_into_nothing_and_renders():
    # Full speed ahead from random starts: unfiltered, robots hit the walls; filtered, never.
    e = pz.parallel_env(max_steps=150, safety_filter="certified", render_mode="rgb_array")
    hits, changed = 0, 0
    for seed in range(4):
        e.reset(seed=seed)
        while e.agents:
            _, _, _, _, infos = e.step({a: np.array([0.75, 0.2], np.float32) for a in e.agents})
            hits += infos["robot_0"]["collision"]
            changed += any(np.abs(infos[a]["applied_action"] - [0.75, 0.2]).max() > 1e-3 for a in infos)
    assert hits == 0 and changed > 0
    frame = e.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 0


def test_adapters_report_a_bad_key_in_one_line():
    with pytest.raises(config.ConfigError, match="env.n_robotz: unknown key"):
        pz.parallel_env(n_robotz=3)
    with pytest.raises(config.ConfigError, match="filter.mode"):
        jm.make(safety_filter="magic")


def test_jaxmarl_env_is_a_multiagentenv_jitted_and_vmapped():
    from jaxmarl.environments.multi_agent_env import MultiAgentEnv

    e = jm.make(max_steps=5)
    assert isinstance(e, MultiAgentEnv) and e.agents == ["robot_0", "robot_1", "robot_2"]
    assert e.observation_space("robot_0").shape == (52,) and e.action_space("robot_2").shape == (2,)
    keys = jax.random.split(jax.random.PRNGKey(0), 6)
    obs, state = jax.vmap(e.reset)(keys)
    acts = {a: jax.vmap(e.action_space(a).sample)(keys) for a in e.agents}
    step = jax.jit(jax.vmap(e.step))
    for t in range(5):  # max_steps 5: every environment is done at t = 4, then reset by JaxMARL's step
        obs, state, rew, dones, _ = step(keys, state, acts)
        assert set(dones) == set(e.agents) | {"__all__"}
        np.testing.assert_array_equal(dones["robot_1"], dones["__all__"])
    assert bool(jnp.all(dones["__all__"])) and bool(jnp.all(state.env.step == 0))  # auto-reset
    # one environment unbatched equals its row of the vmapped step
    _, s0 = jax.vmap(e.reset)(keys)
    ob, _, rb, _, _ = step(keys, s0, acts)
    o1, s1 = e.reset(keys[2])
    o1, _, r1, _, _ = e.step(keys[2], s1, {a: acts[a][2] for a in e.agents})
    np.testing.assert_allclose(o1["robot_0"], ob["robot_0"][2], atol=1e-5)
    np.testing.assert_allclose(r1["robot_1"], rb["robot_1"][2], rtol=1e-5, atol=1e-4)
