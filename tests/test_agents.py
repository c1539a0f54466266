"""The learners on their own: losses, gradients, networks, the replay buffer."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxform import buffer as rb
from jaxform.agents import masac
from jaxform.agents.networks import Actor, AttentionCritic, sample_action

BOUNDS = (jnp.array([0.0, -0.75]), jnp.array([0.75, 0.75]))


def batch(n=3, d=52, b=16, key=0):
    k = jax.random.split(jax.random.PRNGKey(key), 4)
    return {"obs": jax.random.normal(k[0], (b, n, d)), "action": jax.random.uniform(k[1], (b, n, 2)) * 0.7,
            "reward": jax.random.normal(k[2], (b, n)), "next_obs": jax.random.normal(k[3], (b, n, d)),
            "done": (jnp.arange(b) % 5 == 0).astype(jnp.float32)}


@pytest.mark.parametrize("critic", ["attention", "central"])
def test_losses_and_gradients_are_finite_with_the_right_shapes(critic):
    # Small widths keep CI fast; the paper's widths run in benchmarks/learner.py.
    c = masac.AgentConfig(critic=critic, actor_hidden=(32, 32), critic_hidden=16, critic_mlp=(32, 32))
    learner = jax.jit(masac.init, static_argnums=(1, 2, 3))(jax.random.PRNGKey(0), c, 3, 52)
    b = batch()
    grads = jax.jit(lambda learner, k1, k2: (
        jax.value_and_grad(masac.critic_loss, has_aux=True)(learner.critic, learner, b, k1, c, BOUNDS),
        jax.value_and_grad(masac.actor_loss, has_aux=True)(learner.actor, learner, b, k2, c, BOUNDS)))
    ((lc, _), gc), ((la, _), ga) = grads(learner, jax.random.PRNGKey(1), jax.random.PRNGKey(2))
    assert lc.shape == () and la.shape == ()
    for g in jax.tree.leaves((gc, ga)):
        assert np.all(np.isfinite(np.asarray(g)))
    assert any(np.abs(np.asarray(g)).sum() > 0 for g in jax.tree.leaves(ga))
    new, m = jax.jit(lambda l: masac.update(l, b, jax.random.PRNGKey(3), c, BOUNDS))(learner)
    for leaf in jax.tree.leaves((new, m)):
        assert np.all(np.isfinite(np.asarray(leaf)))
    q = jax.jit(masac.networks(c)[1].apply)(new.critic, b["obs"], b["action"])
    assert q.shape == (2, 16, 3)


def test_tanh_gaussian_log_prob_matches_a_change_of_variables():
    mean, log_std = jnp.array([[0.3, -1.0]]), jnp.array([[-0.5, 0.2]])
    a, logp = sample_action((mean, log_std), jax.random.PRNGKey(0), *BOUNDS)
    lo, hi = BOUNDS
    u = jnp.arctanh((a - lo) / (hi - lo) * 2 - 1)
    std = jnp.exp(log_std)
    base = jnp.sum(-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi))
    jac = jnp.sum(jnp.log(0.5 * (hi - lo) * (1 - jnp.tanh(u) ** 2)))
    assert float(logp[0]) == pytest.approx(float(base - jac), rel=1e-4)
    assert np.all(np.asarray(a) >= np.asarray(lo)) and np.all(np.asarray(a) <= np.asarray(hi))


def test_attention_critic_is_permutation_equivariant():
    """Permuting the agents permutes the Qs (the plain centralized critic, which concatenates the
    joint input in agent order, is not; that is one thing the attention buys)."""
    module = AttentionCritic(hidden=32, heads=4, mlp=(32,))
    b = batch(n=5, b=4)
    params = module.init(jax.random.PRNGKey(0), b["obs"], b["action"])
    perm = jnp.array([3, 0, 4, 1, 2])
    q = module.apply(params, b["obs"], b["action"])
    qp = module.apply(params, b["obs"][:, perm], b["action"][:, perm])
    np.testing.assert_allclose(np.asarray(qp), np.asarray(q[:, perm]), rtol=1e-5, atol=1e-5)
    # and Q_i depends on the others' actions (it is a centralized critic)
    other = b["action"].at[:, 1].add(0.3)
    assert not np.allclose(np.asarray(module.apply(params, b["obs"], other)[:, 0]), np.asarray(q[:, 0]))


def test_actor_is_shared_across_any_number_of_robots():
    actor = Actor((32, 32))
    params = actor.init(jax.random.PRNGKey(0), jnp.zeros((3, 52)))
    mean8, _ = actor.apply(params, jnp.ones((8, 52)))
    mean3, _ = actor.apply(params, jnp.ones((3, 52)))
    assert mean8.shape == (8, 2)
    # the same weights for every row; the batch size only changes how XLA blocks the matmul (on an AMD
    # EPYC, 1e-6 relative between 3 and 8 rows)
    np.testing.assert_allclose(np.asarray(mean8[:3]), np.asarray(mean3), rtol=1e-5)


def test_buffer_wraps_around():
    buf = rb.init({"x": jnp.zeros((2,))}, 5)
    for i in range(3):
        buf = rb.add(buf, {"x": jnp.full((3, 2), float(i))})
    assert int(buf.size) == 5 and int(buf.pos) == 4
    # writes: 0 -> slots 0,1,2; 1 -> 3,4,0; 2 -> 1,2,3
    np.testing.assert_array_equal(np.asarray(buf.data["x"][:, 0]), [1, 2, 2, 2, 1])
    s = rb.sample(buf, jax.random.PRNGKey(0), 100)
    assert set(np.unique(np.asarray(s["x"]))) <= {1.0, 2.0}


def test_critic_learns_terminal_rewards():
    """With every transition terminal, the soft Bellman target is the reward itself: a few hundred
    updates must bring both critics close to it (the loss falls by orders of magnitude)."""
    c = masac.AgentConfig(actor_hidden=(32, 32), critic_hidden=16, critic_mlp=(64, 64), lr=1e-3)
    learner = jax.jit(masac.init, static_argnums=(1, 2, 3))(jax.random.PRNGKey(0), c, 3, 52)
    b = batch(b=32)
    b = {**b, "done": jnp.ones(32), "reward": jnp.tanh(b["obs"][..., 0]) * 3.0}  # a function of the state
    upd = jax.jit(lambda l, k: masac.update(l, b, k, c, BOUNDS))
    _, m0 = upd(learner, jax.random.PRNGKey(1))
    for i in range(400):
        learner, m = upd(learner, jax.random.PRNGKey(i))
    assert float(m["critic_loss"]) < 0.02 * float(m0["critic_loss"])


def test_the_entropy_target_follows_its_schedule():
    c = masac.AgentConfig(target_entropy=-2.0, target_entropy_end=-10.0, target_entropy_iterations=400)
    for it, want in ((0, -2.0), (100, -4.0), (200, -6.0), (400, -10.0), (10_000, -10.0)):
        assert float(masac.entropy_target(c, jnp.int32(it))) == pytest.approx(want)
    assert float(masac.entropy_target(c.replace(target_entropy_iterations=0), 300)) == -2.0


def test_an_update_late_in_the_schedule_is_the_update_with_the_final_target():
    c = masac.AgentConfig(actor_hidden=(32, 32), critic_hidden=16, critic_mlp=(32, 32), target_entropy=-2.0,
                          target_entropy_end=-10.0, target_entropy_iterations=100)
    learner = jax.jit(masac.init, static_argnums=(1, 2, 3))(jax.random.PRNGKey(0), c, 3, 52)
    b, k = batch(), jax.random.PRNGKey(3)
    upd = jax.jit(lambda learner, c, it: masac.update(learner, b, k, c, BOUNDS, it))
    late, m = upd(learner, c, jnp.int32(500))
    final, _ = upd(learner, c.replace(target_entropy=-10.0, target_entropy_iterations=0), jnp.int32(0))
    early, _ = upd(learner, c, jnp.int32(0))
    assert float(m["target_entropy"]) == -10.0
    np.testing.assert_allclose(np.asarray(late.log_alpha), np.asarray(final.log_alpha), rtol=1e-6)
    # d/d(log alpha) of the temperature loss is (entropy - target): Adam's first moment, (1 - b1) g,
    # differs by 0.1 x (-2 - -10) between the two ends of the schedule
    mu = lambda learner: float(learner.alpha_opt[0].mu)  # noqa: E731
    assert mu(late) - mu(early) == pytest.approx(0.8, rel=1e-5)


@pytest.mark.parametrize("reg", [0.0, 1e-3])
def test_maddpg_actor_leaves_tanh_saturation_only_with_the_pre_activation_penalty(reg):
    """An actor saturated at v = 0 (pre-tanh u = -30, as stage 1 left two of three MADDPG seeds without
    the penalty): tanh's slope there is 4 sech^2 ~ 1e-25, so the critic's gradient cannot move it; the
    penalty's gradient 2 reg u / size can, and Adam turns it into a step of about lr toward u = 0."""
    from jaxform.agents import maddpg
    from jaxform.agents.networks import Actor

    c = masac.AgentConfig(algorithm="maddpg", critic="central", actor_hidden=(32, 32), critic_mlp=(32, 32),
                          preact_reg=reg)
    learner = maddpg.init(jax.random.PRNGKey(0), c, 3, 52)
    # the last layer: zero weights, bias -30 on every output, so u = -30 for any observation
    params = jax.tree_util.tree_map_with_path(
        lambda path, x: jnp.full_like(x, -30.0) if "bias" in str(path[-1]) and x.shape == (4,)
        else (jnp.zeros_like(x) if x.shape[-1:] == (4,) else x), learner.actor)
    learner = learner.replace(actor=params)
    b = batch()
    u0 = Actor(c.actor_hidden).apply(learner.actor, b["obs"])[0]
    np.testing.assert_allclose(u0, -30.0)
    new, _ = jax.jit(lambda l: maddpg.update(l, b, jax.random.PRNGKey(1), c, BOUNDS))(learner)
    u1 = Actor(c.actor_hidden).apply(new.actor, b["obs"])[0]
    step = float(jnp.mean(u1 - u0))
    if reg == 0.0:
        assert abs(step) < 1e-6
    else:
        # Adam's first step moves each last-layer parameter by ~lr toward u = 0: the bias by lr, each
        # weight by lr against its (non-negative ReLU) input, so u by lr (1 + sum of the inputs)
        assert step > c.lr
