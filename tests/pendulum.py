"""Pendulum swing-up in pure JAX (gym Pendulum-v1 dynamics) for the learners' learning tests.

Differences from gym, so a learner on 2 CPU cores solves it in seconds: episodes of ``HORIZON`` = 100 steps
(truncation, never a terminal) and the reward divided by 10, so a step earns in [-1.63, 0] like robosuite's
[0, 1]-scaled rewards that D-SPEAR's Huber δ = 0.1 was chosen for. Action in [-1, 1] scales to ±2 N·m.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

OBS_SIZE = 3
ACTION_SIZE = 1
HORIZON = 100
MAX_SPEED, MAX_TORQUE, DT, GRAVITY = 8.0, 2.0, 0.05, 10.0


@struct.dataclass
class State:
    theta: jax.Array  # float32, angle from upright (rad)
    theta_dot: jax.Array  # float32, angular velocity (rad/s)
    t: jax.Array  # int32, steps taken in this episode


def reset(key: jax.Array) -> State:
    """Random angle in [-π, π), angular velocity in [-1, 1)."""
    k_theta, k_dot = jax.random.split(key)
    return State(
        theta=jax.random.uniform(k_theta, (), minval=-jnp.pi, maxval=jnp.pi),
        theta_dot=jax.random.uniform(k_dot, (), minval=-1.0, maxval=1.0),
        t=jnp.int32(0),
    )


def observe(state: State) -> jax.Array:
    """float32[3]: cos θ, sin θ, θ̇ / MAX_SPEED."""
    return jnp.stack([jnp.cos(state.theta), jnp.sin(state.theta), state.theta_dot / MAX_SPEED])


def step(state: State, action: jax.Array) -> tuple[State, jax.Array, jax.Array]:
    """One 0.05 s step: (next state, reward, truncated). ``truncated`` is 1.0 at the horizon."""
    torque = MAX_TORQUE * jnp.clip(action[0], -1.0, 1.0)
    angle = (state.theta + jnp.pi) % (2 * jnp.pi) - jnp.pi
    cost = angle**2 + 0.1 * state.theta_dot**2 + 0.001 * torque**2
    theta_dot = state.theta_dot + (1.5 * GRAVITY * jnp.sin(state.theta) + 3.0 * torque) * DT
    theta_dot = jnp.clip(theta_dot, -MAX_SPEED, MAX_SPEED)
    next_state = State(theta=state.theta + theta_dot * DT, theta_dot=theta_dot, t=state.t + 1)
    return next_state, -cost / 10.0, (next_state.t >= HORIZON).astype(jnp.float32)
