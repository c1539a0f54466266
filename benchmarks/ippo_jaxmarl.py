"""IPPO on jaxform's JaxMARL env (jaxform.interop.jaxmarl), in the structure of JaxMARL's `ippo_ff`:
make_train(config) -> train(rng), one jitted program; a shared actor-critic over every robot (parameter
sharing), rollouts of NUM_STEPS in NUM_ENVS vmapped envs, GAE, UPDATE_EPOCHS x NUM_MINIBATCHES
clipped-PPO updates. Continuous (v, omega): a Gaussian with a learned log-std, clipped to the box by the
env. Written here (JaxMARL's baselines need distrax, flashbax, hydra and wandb), read from its source.

    python benchmarks/ippo_jaxmarl.py [--timesteps 200000] [--seeds 3]

Shows that the adapter trains with a JaxMARL-style learner: the mean return of finished episodes over
the first and last tenth of the updates (it rises: the robots stop crashing first). Not the paper's task
solved: that is MASAC's job (docs/training.md).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import write_results  # noqa: E402


def make_train(config, env):
    import flax.linen as nn
    import jax
    import jax.numpy as jnp
    import optax

    n_agents = env.num_agents
    config["NUM_ACTORS"] = n_agents * config["NUM_ENVS"]
    config["NUM_UPDATES"] = config["TOTAL_TIMESTEPS"] // config["NUM_STEPS"] // config["NUM_ENVS"]
    config["MINIBATCH_SIZE"] = config["NUM_ACTORS"] * config["NUM_STEPS"] // config["NUM_MINIBATCHES"]
    act_dim = env.action_space(env.agents[0]).shape[0]
    low, high = env.action_space(env.agents[0]).low, env.action_space(env.agents[0]).high

    class ActorCritic(nn.Module):
        @nn.compact
        def __call__(self, x):
            a = nn.tanh(nn.Dense(128)(x))
            a = nn.tanh(nn.Dense(128)(a))
            mean = nn.Dense(act_dim, kernel_init=nn.initializers.orthogonal(0.01))(a)
            log_std = self.param("log_std", nn.initializers.constant(-0.5), (act_dim,))
            c = nn.tanh(nn.Dense(128)(x))
            c = nn.tanh(nn.Dense(128)(c))
            return mean, log_std, jnp.squeeze(nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))(c), -1)

    def log_prob(mean, log_std, a):
        return jnp.sum(-0.5 * ((a - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), -1)

    batchify = lambda x: jnp.stack([x[a] for a in env.agents]).reshape((config["NUM_ACTORS"], -1))  # noqa: E731
    unbatchify = lambda x: {a: x[i] for i, a in enumerate(env.agents)}  # noqa: E731
    # the box mapped from the policy's unit scale: v in [0, 0.75], omega in [-0.75, 0.75]
    scale = lambda u: low + (jnp.tanh(u) + 1) * (high - low) / 2  # noqa: E731

    def train(rng):
        net = ActorCritic()
        rng, k = jax.random.split(rng)
        params = net.init(k, jnp.zeros((env.observation_space(env.agents[0]).shape[0],)))
        tx = optax.chain(optax.clip_by_global_norm(config["MAX_GRAD_NORM"]), optax.adam(config["LR"], eps=1e-5))
        opt = tx.init(params)
        rng, k = jax.random.split(rng)
        obs, env_state = jax.vmap(env.reset)(jax.random.split(k, config["NUM_ENVS"]))

        def _update_step(runner, _):
            def _env_step(runner, _):
                params, opt, env_state, obs, ret, rng = runner
                x = batchify(obs)  # (agents * envs, D)
                mean, log_std, value = net.apply(params, x)
                rng, k_a, k_s = jax.random.split(rng, 3)
                u = mean + jnp.exp(log_std) * jax.random.normal(k_a, mean.shape)
                logp = log_prob(mean, log_std, u)
                acts = unbatchify(scale(u).reshape((n_agents, config["NUM_ENVS"], act_dim)))
                obs2, env_state, reward, done, _ = jax.vmap(env.step)(jax.random.split(k_s, config["NUM_ENVS"]),
                                                                      env_state, acts)
                r = batchify(reward).squeeze(-1) * config["REWARD_SCALE"]
                d = batchify(done).squeeze(-1)
                ret = ret + jnp.mean(jnp.stack([reward[a] for a in env.agents]), 0)  # (E,) episode returns
                finished = done["__all__"]
                tr = (x, u, logp, value, r, d, finished, jnp.where(finished, ret, 0.0))
                return (params, opt, env_state, obs2, jnp.where(finished, 0.0, ret), rng), tr

            runner, traj = jax.lax.scan(_env_step, runner, None, config["NUM_STEPS"])
            params, opt, env_state, obs, ret, rng = runner
            _, _, last_val = net.apply(params, batchify(obs))
            x, u, logp, value, r, d, finished, ep_ret = traj

            def _gae(carry, t):
                gae, next_v = carry
                v, rew, done = t
                delta = rew + config["GAMMA"] * next_v * (1 - done) - v
                gae = delta + config["GAMMA"] * config["GAE_LAMBDA"] * (1 - done) * gae
                return (gae, v), gae

            _, adv = jax.lax.scan(_gae, (jnp.zeros_like(last_val), last_val), (value, r, d), reverse=True)
            targets = adv + value

            def _update_epoch(state, _):
                params, opt, rng = state
                rng, k = jax.random.split(rng)
                perm = jax.random.permutation(k, config["NUM_STEPS"] * config["NUM_ACTORS"])
                flat = jax.tree.map(lambda z: z.reshape((-1,) + z.shape[2:])[perm], (x, u, logp, value, adv, targets))
                mbs = jax.tree.map(lambda z: z.reshape((config["NUM_MINIBATCHES"], -1) + z.shape[1:]), flat)

                def _minibatch(carry, mb):
                    params, opt = carry
                    bx, bu, blogp, bv, badv, btgt = mb

                    def loss_fn(params):
                        mean, log_std, v = net.apply(params, bx)
                        ratio = jnp.exp(log_prob(mean, log_std, bu) - blogp)
                        a = (badv - badv.mean()) / (badv.std() + 1e-8)
                        pg = -jnp.minimum(ratio * a, jnp.clip(ratio, 1 - config["CLIP_EPS"], 1 + config["CLIP_EPS"]) * a)
                        v_clip = bv + jnp.clip(v - bv, -config["CLIP_EPS"], config["CLIP_EPS"])
                        vf = 0.5 * jnp.maximum((v - btgt) ** 2, (v_clip - btgt) ** 2)
                        ent = jnp.sum(log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e))
                        return pg.mean() + config["VF_COEF"] * vf.mean() - config["ENT_COEF"] * ent

                    grads = jax.grad(loss_fn)(params)
                    updates, opt = tx.update(grads, opt)
                    return (optax.apply_updates(params, updates), opt), None

                (params, opt), _ = jax.lax.scan(_minibatch, (params, opt), mbs)
                return (params, opt, rng), None

            (params, opt, rng), _ = jax.lax.scan(_update_epoch, (params, opt, rng), None, config["UPDATE_EPOCHS"])
            metric = {"episodes": finished.sum(), "return": ep_ret.sum()}
            return (params, opt, env_state, obs, ret, rng), metric

        runner = (params, opt, env_state, obs, jnp.zeros((config["NUM_ENVS"],)), rng)
        runner, metrics = jax.lax.scan(_update_step, runner, None, config["NUM_UPDATES"])
        return {"runner_state": runner, "metrics": metrics}

    return train


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--timesteps", type=int, default=200_000, help="env steps per seed (default 200000)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds, vmapped (default 3)")
    ap.add_argument("--name", default="ippo_jaxmarl", help="results file benchmarks/results/NAME.json")
    args = ap.parse_args()
    import jax
    import numpy as np

    from jaxform.interop.jaxmarl import make

    env = make(max_steps=100)  # short episodes: many finished ones per update
    config = {"LR": 3e-4, "NUM_ENVS": 32, "NUM_STEPS": 64, "TOTAL_TIMESTEPS": args.timesteps, "UPDATE_EPOCHS": 4,
              "NUM_MINIBATCHES": 4, "GAMMA": 0.99, "GAE_LAMBDA": 0.95, "CLIP_EPS": 0.2, "ENT_COEF": 0.0,
              "VF_COEF": 0.5, "MAX_GRAD_NORM": 0.5, "REWARD_SCALE": 1e-3}
    train = jax.jit(jax.vmap(make_train(config, env)))
    t0 = time.perf_counter()
    out = jax.block_until_ready(train(jax.random.split(jax.random.PRNGKey(0), args.seeds)))
    wall = time.perf_counter() - t0
    m = jax.tree.map(np.asarray, out["metrics"])  # (seeds, updates)
    tenth = max(m["episodes"].shape[1] // 10, 1)
    per = lambda sl: m["return"][:, sl].sum(1) / np.maximum(m["episodes"][:, sl].sum(1), 1)  # noqa: E731
    first, last = per(slice(0, tenth)), per(slice(-tenth, None))
    print(f"IPPO on jaxform_formation, {args.timesteps:,} env steps x {args.seeds} seeds in {wall:.0f} s "
          f"(compile included): episode return first tenth {first.mean():.0f} ± {first.std():.0f}, "
          f"last tenth {last.mean():.0f} ± {last.std():.0f}")
    write_results(args.name, [{"seed": s, "return_first_tenth": float(first[s]), "return_last_tenth": float(last[s]),
                               "episodes_last_tenth": int(m["episodes"][s, -tenth:].sum())} for s in range(args.seeds)],
                  {"config": config, "timesteps": args.timesteps, "wall_s_with_compile": wall,
                   "return_first_tenth_mean": float(first.mean()), "return_last_tenth_mean": float(last.mean())})


if __name__ == "__main__":
    main()
