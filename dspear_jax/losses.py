"""Loss pieces of the actor-critic learners, as pure functions of arrays (no parameters, no networks).

Shapes: ``B`` is the batch, ``n`` the critic ensemble. ``weight`` is float32[B], the replay's per-sample
importance weight (all ones unless the replay is configured to give weights): every loss is the batch mean
of ``weight`` × per-sample loss. Critic losses also return the per-sample TD errors for the priorities.

The batch functions check these shapes at trace time (``dspear_jax.checks``; free at run time) and raise a
one-line ValueError naming the argument: a [B, 1] target against [n, B] predictions would otherwise broadcast silently.
"""
from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
import optax

from dspear_jax import checks

CriticLoss = Literal["huber", "mse"]


def _ensemble_and_rows(fn: str, name: str, qs) -> tuple[int, ...]:
    """Checks that ``qs`` is [n, B]; returns (B,), the shape every per-sample argument must have."""
    checks.expect_shape(f"losses.{fn}", name, qs, ("n", "B"))
    return jnp.shape(qs)[1:]


def huber(x: jax.Array, delta: float) -> jax.Array:
    """Elementwise Huber: ½x² for |x| ≤ δ, δ(|x| − ½δ) beyond (the paper's eq. for L_δ)."""
    return optax.losses.huber_loss(x, delta=delta)


def squared(x: jax.Array) -> jax.Array:
    """Elementwise ½x²: the MSE critic loss, scaled so that Huber with δ → ∞ equals it."""
    return 0.5 * jnp.square(x)


def sac_target(
    reward: jax.Array,
    terminal: jax.Array,
    next_qs: jax.Array,
    next_log_prob: jax.Array,
    alpha: jax.Array | float,
    gamma: float,
) -> jax.Array:
    """y = r + γ(1 − terminal)(min_j Q̄_j(s', a') − α log π(a'|s')), float32[B].

    ``next_qs`` is [n, B] (target critics at (s', a')). Only ``terminal`` stops bootstrapping; a truncated
    transition (time limit) is not terminal and takes no argument here. TD3/DDPG use α = 0; ``next_log_prob``
    may then be a scalar. ``reward`` and ``terminal`` are [B]; ``alpha`` is a scalar.
    """
    rows = jnp.shape(reward)
    checks.expect_shape("losses.sac_target", "reward", reward, ("B",))
    checks.expect_shape("losses.sac_target", "terminal", terminal, rows)
    checks.expect_shape("losses.sac_target", "next_qs", next_qs, ("n",) + rows)
    if jnp.ndim(next_log_prob):
        checks.expect_shape("losses.sac_target", "next_log_prob", next_log_prob, rows)
    checks.expect_shape("losses.sac_target", "alpha", alpha, ())
    soft_value = jnp.min(next_qs, axis=0) - alpha * next_log_prob
    return reward + gamma * (1.0 - terminal.astype(reward.dtype)) * soft_value


def critic_loss(
    qs: jax.Array, target: jax.Array, weight: jax.Array, kind: CriticLoss, huber_delta: float
) -> tuple[jax.Array, jax.Array]:
    """Sum over critics of the weighted batch mean of Huber_δ(Q_j − y) or ½(Q_j − y)².

    ``qs`` is [n, B]; ``target`` and ``weight`` are [B]. Returns (loss, td) with td = Q − y of shape [n, B].
    Summing keeps each critic's gradient its own.
    """
    rows = _ensemble_and_rows("critic_loss", "qs", qs)
    checks.expect_shape("losses.critic_loss", "target", target, rows)
    checks.expect_shape("losses.critic_loss", "weight", weight, rows)
    td = qs - jax.lax.stop_gradient(target)
    per_sample = huber(td, huber_delta) if kind == "huber" else squared(td)
    return jnp.sum(jnp.mean(weight * per_sample, axis=-1)), td


def sac_actor_loss(qs: jax.Array, log_prob: jax.Array, alpha: jax.Array, weight: jax.Array) -> jax.Array:
    """SAC policy loss E[α log π(ã|s) − min_j Q_j(s, ã)], ã ~ π(·|s) reparameterised; ``qs`` is [n, B]."""
    rows = _ensemble_and_rows("sac_actor_loss", "qs", qs)
    checks.expect_shape("losses.sac_actor_loss", "log_prob", log_prob, rows)
    checks.expect_shape("losses.sac_actor_loss", "alpha", alpha, ())
    checks.expect_shape("losses.sac_actor_loss", "weight", weight, rows)
    return jnp.mean(weight * (jax.lax.stop_gradient(alpha) * log_prob - jnp.min(qs, axis=0)))


def deterministic_actor_loss(q_first: jax.Array, weight: jax.Array) -> jax.Array:
    """TD3/DDPG policy loss −E[Q_1(s, μ(s))] (the first critic only, as in TD3); ``q_first`` is [B]."""
    checks.expect_shape("losses.deterministic_actor_loss", "q_first", q_first, ("B",))
    checks.expect_shape("losses.deterministic_actor_loss", "weight", weight, jnp.shape(q_first))
    return -jnp.mean(weight * q_first)


def temperature_loss(
    log_alpha: jax.Array, log_prob: jax.Array, target_entropy: float, weight: jax.Array
) -> jax.Array:
    """SAC's α loss −E[log α · (log π(a|s) + H̄)]: raises α while the entropy is below H̄.

    ``log_alpha`` is a scalar; ``log_prob`` and ``weight`` are [B].
    """
    checks.expect_shape("losses.temperature_loss", "log_alpha", log_alpha, ())
    checks.expect_shape("losses.temperature_loss", "log_prob", log_prob, ("B",))
    checks.expect_shape("losses.temperature_loss", "weight", weight, jnp.shape(log_prob))
    return -jnp.mean(weight * log_alpha * jax.lax.stop_gradient(log_prob + target_entropy))
