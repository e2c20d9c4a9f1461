"""Function approximators: MLP actors (tanh-Gaussian, deterministic) and an ensemble of Q-networks.

Every module works on one example or on any leading batch shape; the ensemble's leading output axis is
the critic index. The tanh-Gaussian sampling and log-density live here, next to the actor they belong to.
"""
from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

# SAC's usual bounds on the pre-tanh log standard deviation (keeps exp() finite and the density sane).
LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0


class MLP(nn.Module):
    """ReLU hidden layers, then a linear output layer of ``out_size`` units."""

    hidden: Sequence[int]
    out_size: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.out_size)(x)


class TanhGaussianActor(nn.Module):
    """SAC policy head: returns the pre-tanh Gaussian's (mean, log_std), each ``[..., action_size]``."""

    hidden: Sequence[int]
    action_size: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean, log_std = jnp.split(MLP(self.hidden, 2 * self.action_size)(obs), 2, axis=-1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class DeterministicActor(nn.Module):
    """TD3/DDPG policy μ(s) = tanh(MLP(s)) in [-1, 1]^action_size."""

    hidden: Sequence[int]
    action_size: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return jnp.tanh(MLP(self.hidden, self.action_size)(obs))


class QNetwork(nn.Module):
    """One critic Q(s, a): returns ``obs.shape[:-1]``."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        return MLP(self.hidden, 1)(jnp.concatenate([obs, action], axis=-1))[..., 0]


class Critics(nn.Module):
    """``n_critics`` independent Q-networks as one module: returns ``[n_critics, *obs.shape[:-1]]``.

    nn.vmap stacks the parameters on a leading ensemble axis, so the twin critics run as one batched
    matmul per layer instead of two, and get independent initialisations (split params RNG).
    """

    hidden: Sequence[int]
    n_critics: int

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        ensemble = nn.vmap(
            QNetwork,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=self.n_critics,
        )
        return ensemble(self.hidden)(obs, action)


def tanh_gaussian_log_prob(mean: jax.Array, log_std: jax.Array, pre_tanh: jax.Array) -> jax.Array:
    """log π(a) of a = tanh(u), u ~ N(mean, exp(log_std)²), summed over the last (action) axis.

    Change of variables: log π(a) = log N(u) − Σ log(1 − tanh(u)²), with the correction written as
    2(log 2 − u − softplus(−2u)) so it stays finite where tanh saturates.
    """
    z = (pre_tanh - mean) * jnp.exp(-log_std)
    gaussian = -0.5 * z**2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi)
    correction = 2.0 * (jnp.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh))
    return jnp.sum(gaussian - correction, axis=-1)


def sample_tanh_gaussian(mean: jax.Array, log_std: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Reparameterised sample a = tanh(mean + std·ε) and its log π(a) (summed over the action axis)."""
    pre_tanh = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    return jnp.tanh(pre_tanh), tanh_gaussian_log_prob(mean, log_std, pre_tanh)
