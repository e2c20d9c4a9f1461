"""The environment contract shared by every backend (MJX and robosuite).

An environment is an object with ``reset(key) -> State``, ``step(state, action) -> State`` and
``reset_to(qpos, qvel, key) -> State`` plus the sizes ``observation_size`` and ``action_size``.
The MJX backend is pure JAX (jit/vmap over any batch, auto-reset inside ``step``); the robosuite
backend runs on the host behind the same methods so that the two can be compared step by step.
"""
from __future__ import annotations

from typing import Any, Protocol

import jax
from flax import struct


@struct.dataclass
class State:
    """One environment's state after a reset or a step.

    Fields:
      pipeline_state: backend physics state (``mjx.Data`` for MJX; ``None`` for robosuite).
      obs: float32[observation_size], robosuite GymWrapper order (object-state, then proprio-state).
      reward: float32 scalar, robosuite's shaped reward (reward_scale 1, at most 1 per step).
      done: float32 scalar, 1.0 when the episode ended at this step (terminal or truncated).
      truncated: float32 scalar, 1.0 when it ended by the 500-step horizon (not a terminal: bootstrap).
      info: per-episode bookkeeping that auto-reset replaces (step count, RNG key, sampled placement).
      metrics: reward terms and the ``success`` flag of this step (float32 scalars).
    """

    pipeline_state: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    info: dict[str, Any] = struct.field(default_factory=dict)
    metrics: dict[str, jax.Array] = struct.field(default_factory=dict)


class Env(Protocol):
    """What the training program needs from an environment."""

    observation_size: int
    action_size: int

    def reset(self, key: jax.Array) -> State: ...

    def step(self, state: State, action: jax.Array) -> State: ...
