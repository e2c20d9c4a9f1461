"""Network shapes, the twin-critic ensemble, and the tanh-Gaussian density against samples and integrals."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dspear_jax import networks

OBS, ACT, HIDDEN = 4, 2, (16, 16)  # as in test_learners: eager ops compiled there are reused here


def _obs(batch_shape=()):
    return jax.random.normal(jax.random.key(1), (*batch_shape, OBS))


@pytest.mark.parametrize("batch_shape", [(), (7,), (2, 4)])
def test_actor_heads_keep_batch_shape(batch_shape):
    gaussian = networks.TanhGaussianActor(HIDDEN, ACT)
    params = gaussian.init(jax.random.key(0), _obs())
    mean, log_std = gaussian.apply(params, _obs(batch_shape))
    assert mean.shape == log_std.shape == (*batch_shape, ACT)
    assert jnp.all((log_std >= networks.LOG_STD_MIN) & (log_std <= networks.LOG_STD_MAX))

    deterministic = networks.DeterministicActor(HIDDEN, ACT)
    action = deterministic.apply(deterministic.init(jax.random.key(0), _obs()), _obs(batch_shape))
    assert action.shape == (*batch_shape, ACT)
    assert jnp.all(jnp.abs(action) <= 1.0)


def test_critics_are_an_ensemble_of_independent_networks():
    critics = networks.Critics(HIDDEN, n_critics=2)
    obs, action = _obs((9,)), jnp.zeros((9, ACT))
    params = critics.init(jax.random.key(0), obs[0], action[0])
    leaves = jax.tree.leaves(params)
    assert all(leaf.shape[0] == 2 for leaf in leaves)  # stacked on a leading ensemble axis
    kernel = params["params"]["VmapQNetwork_0"]["MLP_0"]["Dense_0"]["kernel"]
    assert not jnp.allclose(kernel[0], kernel[1])  # independent initialisations

    qs = critics.apply(params, obs, action)
    assert qs.shape == (2, 9)
    # Each ensemble member equals a lone QNetwork with that member's slice of the parameters.
    single = networks.QNetwork(HIDDEN)
    for j in range(2):
        member = jax.tree.map(lambda p: p[j], params["params"]["VmapQNetwork_0"])
        np.testing.assert_allclose(single.apply({"params": member}, obs, action), qs[j], rtol=1e-6)


def _density(mean, log_std, a):
    """π(a) for actions ``a`` of shape [..., 1], from the module's log-density through u = atanh(a)."""
    return jnp.exp(networks.tanh_gaussian_log_prob(mean, log_std, jnp.arctanh(a)))


@pytest.mark.parametrize("mean,log_std", [(0.0, 0.0), (0.8, -0.5), (-1.5, 0.7)])
def test_tanh_gaussian_density_integrates_to_one_and_matches_samples(mean, log_std):
    m, s = jnp.array([mean]), jnp.array([log_std])
    def mass(u_lo, u_hi):
        """∫ π(a) da over a in [tanh u_lo, tanh u_hi], on a grid uniform in u (a = tanh u in float64, so
        mass piled up next to ±1 counts) with the module's float32 log-density."""
        u = np.linspace(u_lo, u_hi, 20_001, axis=-1)
        log_density = networks.tanh_gaussian_log_prob(m, s, jnp.asarray(u, jnp.float32)[..., None])
        return np.trapezoid(np.exp(np.asarray(log_density, np.float64)), np.tanh(u), axis=-1)

    # The claimed density integrates to 1 over (-1, 1) (the change-of-variables term is right).
    np.testing.assert_allclose(mass(-12.0, 12.0), 1.0, atol=1e-3)

    # A histogram of samples matches the density's mass in each bin (binomial 5-sigma band).
    n = 400_000
    actions, log_probs = networks.sample_tanh_gaussian(
        jnp.broadcast_to(m, (n, 1)), jnp.broadcast_to(s, (n, 1)), jax.random.key(3)
    )
    edges = np.linspace(-1.0, 1.0, 41)
    counts, _ = np.histogram(np.asarray(actions[:, 0]), bins=edges)
    u_edges = np.arctanh(np.clip(edges, -np.tanh(12.0), np.tanh(12.0)))
    expected = mass(u_edges[:-1], u_edges[1:])
    sigma = np.sqrt(n * expected * (1 - expected))
    assert np.all(np.abs(counts - n * expected) <= 5 * sigma + 5), (counts, n * expected)
    # The sample's own log π agrees with the density evaluated at the returned action.
    inner = np.abs(actions[:, 0]) < 0.999
    np.testing.assert_allclose(
        log_probs[inner], jnp.log(_density(m, s, actions[inner])), rtol=1e-3, atol=1e-3
    )


def test_tanh_gaussian_log_prob_sums_dimensions_and_stays_finite_when_saturated():
    mean, log_std = jnp.array([0.3, -0.2]), jnp.array([-1.0, 0.5])
    u = jnp.array([0.1, 25.0])  # tanh(25) == 1.0 in float32: the naive log(1 - tanh²) would be -inf
    joint = networks.tanh_gaussian_log_prob(mean, log_std, u)
    parts = [networks.tanh_gaussian_log_prob(mean[i : i + 1], log_std[i : i + 1], u[i : i + 1]) for i in range(2)]
    assert jnp.isfinite(joint)
    np.testing.assert_allclose(joint, parts[0] + parts[1], rtol=1e-6)
    # Exact correction for large u: log(1 - tanh(u)²) = log 4 - 2u + O(e^{-2u}).
    gaussian = -0.5 * ((25.0 - (-0.2)) / np.exp(0.5)) ** 2 - 0.5 - 0.5 * np.log(2 * np.pi)
    np.testing.assert_allclose(parts[1], gaussian - (np.log(4.0) - 50.0), rtol=1e-5)
