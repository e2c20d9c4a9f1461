"""Loss pieces against hand-computed values and gradients."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dspear_jax import losses
from dspear_jax.transition import Transition


@pytest.mark.parametrize(
    "x,value,grad",
    [
        (0.05, 0.5 * 0.05**2, 0.05),  # quadratic inside δ
        (0.1, 0.5 * 0.1**2, 0.1),  # the joint: both pieces agree
        (0.3, 0.1 * (0.3 - 0.05), 0.1),  # linear outside: gradient clipped to δ
        (-0.3, 0.1 * (0.3 - 0.05), -0.1),
        (-2.0, 0.1 * (2.0 - 0.05), -0.1),
    ],
)
def test_huber_value_and_gradient_at_delta_0_1(x, value, grad):
    got_value, got_grad = jax.value_and_grad(losses.huber)(jnp.float32(x), 0.1)
    np.testing.assert_allclose(got_value, value, rtol=1e-6)
    np.testing.assert_allclose(got_grad, grad, rtol=1e-6)


def test_squared_is_half_square():
    value, grad = jax.value_and_grad(losses.squared)(jnp.float32(-0.3))
    np.testing.assert_allclose([value, grad], [0.045, -0.3], rtol=1e-6)


def test_sac_target_bootstraps_through_truncation_but_not_terminal():
    batch = Transition(
        obs=jnp.zeros((3, 1)),
        action=jnp.zeros((3, 1)),
        reward=jnp.array([1.0, 1.0, -0.5]),
        next_obs=jnp.zeros((3, 1)),
        terminal=jnp.array([1.0, 0.0, 0.0]),  # row 0 terminal, row 1 truncated only, row 2 neither
        truncated=jnp.array([0.0, 1.0, 0.0]),
    )
    next_qs = jnp.array([[2.0, 3.0, 0.5], [4.0, 1.0, 0.7]])  # min over critics: [2, 1, 0.5]
    next_log_prob = jnp.array([0.5, 0.5, -1.0])
    y = losses.sac_target(batch.reward, batch.terminal, next_qs, next_log_prob, alpha=0.2, gamma=0.99)
    expected = [1.0, 1.0 + 0.99 * (1.0 - 0.2 * 0.5), -0.5 + 0.99 * (0.5 + 0.2)]
    np.testing.assert_allclose(y, expected, rtol=1e-6)
    # Boolean terminal flags give the same target.
    y_bool = losses.sac_target(batch.reward, batch.terminal > 0, next_qs, next_log_prob, 0.2, 0.99)
    np.testing.assert_array_equal(y, y_bool)


@pytest.mark.parametrize("kind", ["huber", "mse"])
def test_critic_loss_weights_samples_and_keeps_critics_separate(kind):
    qs = jnp.array([[0.05, 1.0], [0.3, -1.0]])
    target = jnp.array([0.0, 0.5])
    weight = jnp.array([1.0, 0.5])
    (loss, td), grads = jax.value_and_grad(losses.critic_loss, has_aux=True)(qs, target, weight, kind, 0.1)
    np.testing.assert_allclose(td, [[0.05, 0.5], [0.3, -1.5]], rtol=1e-6)
    per_sample = losses.huber(td, 0.1) if kind == "huber" else losses.squared(td)
    np.testing.assert_allclose(loss, jnp.sum(jnp.mean(weight * per_sample, axis=1)), rtol=1e-6)
    # Critic j's gradient depends only on its own residuals: d/dQ_j = w · ℓ'(td_j) / B.
    slope = jax.vmap(jax.vmap(jax.grad(lambda x: losses.huber(x, 0.1) if kind == "huber" else losses.squared(x))))(td)
    np.testing.assert_allclose(grads, weight * slope / 2, rtol=1e-6)
    # No gradient flows into the target.
    target_grad = jax.grad(lambda t: losses.critic_loss(qs, t, weight, kind, 0.1)[0])(target)
    np.testing.assert_array_equal(target_grad, 0.0)


def test_sac_actor_loss_uses_min_critic_and_fixed_alpha():
    qs = jnp.array([[1.0, 3.0], [2.0, 0.0]])
    log_prob = jnp.array([-1.0, 0.5])
    alpha = jnp.float32(0.2)
    loss = losses.sac_actor_loss(qs, log_prob, alpha, jnp.ones(2))
    np.testing.assert_allclose(loss, np.mean([0.2 * -1.0 - 1.0, 0.2 * 0.5 - 0.0]), rtol=1e-6)
    assert jax.grad(losses.sac_actor_loss, argnums=2)(qs, log_prob, alpha, jnp.ones(2)) == 0.0


def test_deterministic_actor_loss_is_negative_weighted_q():
    np.testing.assert_allclose(
        losses.deterministic_actor_loss(jnp.array([1.0, 3.0]), jnp.array([1.0, 0.5])), -1.25, rtol=1e-6
    )


def test_temperature_loss_moves_alpha_towards_target_entropy():
    weight = jnp.ones(3)
    grad = jax.grad(losses.temperature_loss)
    # Entropy -log π = 2 is above the target H̄ = -1: gradient descent lowers log α.
    assert grad(jnp.float32(0.0), jnp.full(3, -2.0), -1.0, weight) > 0
    # Entropy -log π = -3 is below the target: log α rises.
    assert grad(jnp.float32(0.0), jnp.full(3, 3.0), -1.0, weight) < 0
    np.testing.assert_allclose(grad(jnp.float32(0.3), jnp.full(3, 3.0), -1.0, weight), -2.0, rtol=1e-6)
