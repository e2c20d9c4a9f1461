"""The environment contract shared by every backend (MJX, C MuJoCo, robosuite) and by the training computation.

An environment is an object with ``reset(key) -> State``, ``step(state, action) -> State`` and
``reset_to(qpos, qvel, key) -> State`` plus the sizes ``observation_size`` and ``action_size`` and its
``horizon`` (``Env``, what ``dspear_jax`` trains on). The MJX backend is pure JAX (jit/vmap over any batch,
auto-reset inside ``step``); the C MuJoCo and robosuite backends run on the host behind the same methods so that
they can be compared step by step. ``State`` is every step's result, of one env or of a batch (leading axis n:
``MjxEnv`` under vmap, ``envs.native.NativeEnv.step`` and the host envs of ``dspear_jax.host_workers``).
"""
from __future__ import annotations

from typing import Any, Protocol

import jax
from flax import struct


@struct.dataclass
class State:
    """One environment's state after a reset or a step.

    Fields:
      pipeline_state: backend physics state (``mjx.Data`` for MJX, ``mujoco.MjData`` for one native env; ``None``
        for robosuite and for a host batch).
      obs: float32[observation_size], robosuite GymWrapper order (object-state, then proprio-state).
      reward: float32 scalar, robosuite's shaped reward (reward_scale 1, at most 1 per step).
      done: float32 scalar, 1.0 when the episode ended at this step (terminal or truncated).
      truncated: float32 scalar, 1.0 when it ended by the 500-step horizon (not a terminal: bootstrap).
      info: per-episode bookkeeping that auto-reset replaces (step count, RNG key, sampled placement), and
        ``final_obs``: the observation the step reached, before an auto-reset replaced ``obs`` (a host batch
        carries only this).
      metrics: reward terms and the ``success`` flag of this step (float32 scalars), and ``diverged`` (1.0: the
        step's simulation diverged and the env restarted) where the env reports it.
    """

    pipeline_state: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    info: dict[str, Any] = struct.field(default_factory=dict)
    metrics: dict[str, jax.Array] = struct.field(default_factory=dict)


class Env(Protocol):
    """What the training computation (``dspear_jax.train.make_train``) needs from an environment: its states need
    ``obs``, ``reward``, ``done``, ``truncated``, ``info["final_obs"]`` and may have ``metrics["diverged"]``,
    as ``State``'s (any class with those fields will do, e.g. tests/pendulum_env.py's)."""

    observation_size: int
    action_size: int
    horizon: int

    def reset(self, key: jax.Array) -> State: ...

    def step(self, state: State, action: jax.Array) -> State: ...
