"""Benchmarks that replay the training program outside it must replay it exactly."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import c_twin
from dspear_jax import algorithms, group, train
from tests.pendulum_env import PendulumEnv


def test_c_twin_replays_the_programs_warmup_keys_and_actions():
    """benchmarks.c_twin derives run ``seed``'s resets and warm-up actions by hand; the program's replay is the
    oracle (seed 3, K = 4, 6 iterations, the runner's per-seed PRNGKey)."""
    seed, k_envs, steps = 3, 4, 6
    config = algorithms.get("sac")
    config = dataclasses.replace(config, hidden=(8,), replay=dataclasses.replace(config.replay, batch_size=8))
    tc = train.TrainConfig(total_steps=200, warmup_steps=100, envs_per_seed=k_envs, eval_every=100, eval_episodes=1)
    env = PendulumEnv()
    trainer = train.make_train(config, tc, env)
    runs = {"sac": jax.vmap(trainer.init)(jax.random.PRNGKey(seed)[None])}
    runs, _, _ = jax.jit(group.Group({"sac": trainer}).train_steps, static_argnums=2)(runs, jnp.int32(0),
                                                                                     k_envs * steps)
    reset_keys, actions = c_twin.warmup_actions(seed, k_envs, steps, env.action_size)
    stored = np.asarray(runs["sac"].buffer.data.action[0, :k_envs * steps]).reshape(steps, k_envs, -1)
    np.testing.assert_array_equal(actions, stored)
    first_obs = np.asarray(runs["sac"].buffer.data.obs[0, :k_envs])
    np.testing.assert_array_equal(np.stack([env.reset(k).obs for k in reset_keys]), first_obs)
