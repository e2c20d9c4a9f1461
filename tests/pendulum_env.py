"""tests/pendulum.py behind the training computation's Env protocol (auto-reset, final_obs), for train tests."""
from __future__ import annotations

import jax
import pytest
import jax.numpy as jnp
from flax import struct

from tests import pendulum


@struct.dataclass
class PendulumState:
    physics: pendulum.State
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    info: dict
    metrics: dict


@jax.jit
def _reset(key) -> PendulumState:
    k_physics, k_next = jax.random.split(key)
    physics = pendulum.reset(k_physics)
    obs = pendulum.observe(physics)
    zero = jnp.float32(0)
    return PendulumState(physics=physics, obs=obs, reward=zero, done=zero, truncated=zero,
                         info={"rng": k_next, "final_obs": obs}, metrics={"upright": zero})


@jax.jit
def _step(state: PendulumState, action) -> PendulumState:
    physics, reward, truncated = pendulum.step(state.physics, action)
    final_obs = pendulum.observe(physics)
    upright = (jnp.cos(physics.theta) > 0.9).astype(jnp.float32)  # of the step taken, before any restart
    fresh = _reset(state.info["rng"])
    restart = truncated > 0
    physics = jax.tree.map(lambda a, b: jnp.where(restart, a, b), fresh.physics, physics)
    return PendulumState(
        physics=physics, obs=jnp.where(restart, fresh.obs, final_obs), reward=reward, done=truncated,
        truncated=truncated,
        info={"rng": jnp.where(restart, fresh.info["rng"], state.info["rng"]), "final_obs": final_obs},
        metrics={"upright": upright})


class PendulumEnv:
    """Jitted reset and step: the host-stepped path calls them once per env step, where the eager ops would cost
    ~40x (1.9 ms a step against 0.05 ms on a CPU); inside the fused computation they are traced as before."""

    observation_size = pendulum.OBS_SIZE
    action_size = pendulum.ACTION_SIZE
    horizon = pendulum.HORIZON

    def reset(self, key):
        return _reset(key)

    def step(self, state, action):
        return _step(state, action)


# A tiny run of both actor kinds (D-SPEAR's tanh-Gaussian, TD3's deterministic), 2 seeds, 200 updates: the tests that
# read a finished run's files train it with these flags, so on the fused backend they compile one computation (a cache
# hit after the first; tests/conftest.py gives their files one worker).
READ_RUN_FLAGS = ["--steps", "400", "--warmup", "200", "--eval-every", "400", "--eval-episodes", "2",
                  "--hidden", "64,64", "--batch-size", "32", "--no-progress", "--seeds", "2", "--algo", "dspear,td3"]


def make_env(name, backend, physics=None):
    """``experiments.cli.make_env`` with the pendulum standing in for every task; module-level, so that the host
    env workers (spawned processes) build it too."""
    return PendulumEnv()


def cli_main_on_pendulum(argv) -> int:
    """``experiments.cli.main(argv)`` with the pendulum standing in for every task (for module-scoped fixtures,
    which cannot use the function-scoped ``monkeypatch``)."""
    from experiments import cli

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cli, "make_env", make_env)
        return cli.main(argv)
