"""Dual-stream replay: sampling distributions (chi-square at fixed seeds), λ from the CV, invariants, errors."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dspear_jax import replay
from dspear_jax.transition import Transition
from tests.stat_checks import goodness_of_fit_p, same_distribution_p

N = 32
FILLED = 48
CAPACITY = 80  # larger than what is filled: empty slots must never be drawn
DRAWS = 800  # batches per distribution test: 800·32 = 25,600 draws


def example():
    return Transition(obs=jnp.zeros(3), action=jnp.zeros(2), reward=jnp.float32(0), next_obs=jnp.zeros(3),
                      terminal=jnp.float32(0), truncated=jnp.float32(0))


def batch_of(k, offset=0):
    """k transitions whose obs[0] is their insertion number, so a gathered batch can be checked against indices."""
    ids = jnp.arange(offset, offset + k, dtype=jnp.float32)
    return Transition(obs=jnp.stack([ids] * 3, 1), action=jnp.zeros((k, 2)), reward=ids,
                      next_obs=jnp.stack([ids + 1] * 3, 1), terminal=jnp.zeros(k), truncated=jnp.zeros(k))


def buffer_with(cfg, td_abs):
    state = replay.add(replay.init(cfg, example()), batch_of(len(td_abs)))
    return replay.set_priorities(state, jnp.arange(len(td_abs)), jnp.asarray(td_abs, jnp.float32))


@jax.jit
def many_samples(state, key):
    return jax.vmap(replay.sample, in_axes=(None, 0))(state, jax.random.split(key, DRAWS))


def known_td():
    """|δ| with a spread of magnitudes and exact zeros (which the critic stream must never draw)."""
    td = np.linspace(0.05, 2.0, FILLED).astype(np.float32)
    td[[3, 20, 41]] = 0.0
    return td


def stream_draws(out, which):
    idx = np.asarray(getattr(out, which))
    pos = np.arange(idx.shape[1])[None, :]
    return idx[pos >= np.asarray(out.n_anchor)[:, None]]


@pytest.mark.parametrize("alpha", [1.0, 0.5])
def test_global_critic_stream_matches_td_power(alpha):
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=N, candidates=0, alpha_critic=alpha, anchor="none")
    td = known_td()
    draws = stream_draws(many_samples(buffer_with(cfg, td), jax.random.key(0)), "critic_idx")
    assert draws.size == DRAWS * N
    assert goodness_of_fit_p(draws, td.astype(np.float64) ** alpha) > 1e-3
    assert goodness_of_fit_p(draws, (td > 0).astype(np.float64)) < 1e-9  # power: uniform is rejected


@pytest.mark.parametrize("beta", [1.0, 2.0])
def test_global_actor_stream_matches_inverse_td(beta):
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=N, candidates=0, beta_actor=beta, anchor="none")
    td = np.linspace(0.05, 2.0, FILLED).astype(np.float32)
    draws = stream_draws(many_samples(buffer_with(cfg, td), jax.random.key(1)), "actor_idx")
    assert goodness_of_fit_p(draws, (td.astype(np.float64) + cfg.eps) ** -beta) > 1e-3
    assert goodness_of_fit_p(draws, np.ones(FILLED)) < 1e-9


def reference_candidate_sampler(rng, td, weight_fn, m, n, rounds):
    """An independent two-stage sampler in numpy: m uniform candidates, then n draws from them ∝ weight."""
    out = []
    for _ in range(rounds):
        cand = rng.integers(0, len(td), m)
        w = weight_fn(td[cand].astype(np.float64))
        w = w / w.sum() if w.sum() > 0 else np.full(m, 1.0 / m)
        out.append(rng.choice(cand, n, p=w))
    return np.concatenate(out)


@pytest.mark.parametrize("stream", ["critic", "actor"])
def test_candidate_streams_match_reference_sampler(stream):
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=N, candidates=4, anchor="none")
    td = known_td() if stream == "critic" else np.linspace(0.05, 2.0, FILLED).astype(np.float32)
    weight_fn = (lambda d: d ** cfg.alpha_critic) if stream == "critic" else (lambda d: (d + cfg.eps) ** -cfg.beta_actor)
    ours = stream_draws(many_samples(buffer_with(cfg, td), jax.random.key(2)), f"{stream}_idx")
    ref = reference_candidate_sampler(np.random.default_rng(0), td, weight_fn, 4 * N, N, DRAWS)
    assert same_distribution_p(ours, ref, FILLED) > 1e-3
    if stream == "critic":
        assert np.all(td[ours] > 0)
    # Power: the same comparison rejects a reference with a slightly wrong exponent.
    wrong = reference_candidate_sampler(np.random.default_rng(1), td, lambda d: weight_fn(d) ** 1.3, 4 * N, N, DRAWS)
    assert same_distribution_p(ours, wrong, FILLED) < 1e-6


@pytest.mark.parametrize("candidates", [4, 0])
def test_anchor_is_uniform_and_shared_by_both_batches(candidates):
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=N, candidates=candidates)
    out = many_samples(buffer_with(cfg, known_td()), jax.random.key(3))
    critic, actor, n_anchor = (np.asarray(x) for x in (out.critic_idx, out.actor_idx, out.n_anchor))
    anchors = []
    for c, a, k in zip(critic, actor, n_anchor):
        np.testing.assert_array_equal(c[:k], a[:k])
        anchors.append(c[:k])
    assert goodness_of_fit_p(np.concatenate(anchors), np.ones(FILLED)) > 1e-3


def test_lambda_follows_cv_of_stored_td():
    cfg = replay.ReplayConfig(capacity=4000, batch_size=N, candidates=4, n_cv=1000, lambda_min=0.5)
    rng = np.random.default_rng(4)
    td = rng.uniform(0.5, 1.5, 4000).astype(np.float32)  # CV ≈ 0.29: λ inside (λ_min, 1)
    out = many_samples(buffer_with(cfg, td), jax.random.key(4))
    exact_cv = td.astype(np.float64).std() / (td.astype(np.float64).mean() + cfg.eps)
    lam = np.asarray(out.lam)
    # Each estimate from 1000 draws has a standard error of about 0.007 here; the mean of 800 about 0.0003.
    assert np.max(np.abs(lam - (1 - exact_cv))) < 0.035
    assert abs(lam.mean() - (1 - exact_cv)) < 0.003
    np.testing.assert_allclose(np.asarray(out.lam), 1 - np.asarray(out.cv), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(out.n_anchor), np.floor(lam * N).astype(np.int32))


def test_lambda_is_clipped_at_lambda_min_and_fixed_mode():
    td = np.random.default_rng(5).exponential(1.0, 2000).astype(np.float32) ** 3  # CV ≫ 1
    cfg = replay.ReplayConfig(capacity=2000, batch_size=N, lambda_min=0.25)
    out = many_samples(buffer_with(cfg, td), jax.random.key(5))
    np.testing.assert_allclose(np.asarray(out.lam), 0.25)
    assert np.all(np.asarray(out.n_anchor) == N // 4)
    uniform_td = np.ones(2000, np.float32)  # CV = 0: adaptive λ = 1, fixed stays at λ_min
    fixed = many_samples(buffer_with(dataclasses.replace(cfg, anchor="fixed"), uniform_td), jax.random.key(6))
    np.testing.assert_allclose(np.asarray(fixed.lam), 0.25)
    adaptive = many_samples(buffer_with(cfg, uniform_td), jax.random.key(6))
    np.testing.assert_allclose(np.asarray(adaptive.lam), 1.0)


def test_modes_uniform_shared_and_gathered_data():
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=N, critic_stream="uniform", actor_stream="shared",
                              anchor="none")
    state = buffer_with(cfg, known_td())
    out = many_samples(state, jax.random.key(7))
    np.testing.assert_array_equal(np.asarray(out.critic_idx), np.asarray(out.actor_idx))
    assert np.all(np.asarray(out.n_anchor) == 0)
    assert goodness_of_fit_p(np.asarray(out.critic_idx), np.ones(FILLED)) > 1e-3
    # Gathered transitions are the ones stored at the sampled slots.
    np.testing.assert_array_equal(np.asarray(out.critic.reward), np.asarray(out.critic_idx, np.float32))
    np.testing.assert_array_equal(np.asarray(out.actor.obs[..., 0]), np.asarray(out.actor_idx, np.float32))


def test_new_slots_get_largest_priority_seen_and_ring_overwrite():
    cfg = replay.ReplayConfig(capacity=10, batch_size=4)
    state = replay.add(replay.init(cfg, example()), batch_of(6))
    np.testing.assert_array_equal(np.asarray(state.td_abs[:6]), 1.0)  # initial priority
    state = replay.set_priorities(state, jnp.array([0, 1]), jnp.array([5.0, 0.5]))
    state = replay.set_priorities(state, jnp.array([0]), jnp.array([0.1]))  # lowering keeps the running max
    state = replay.add(state, batch_of(6, offset=6))  # slots 6..9 then wraps to 0, 1
    assert int(state.size) == 10 and int(state.insert_pos) == 2
    np.testing.assert_array_equal(np.asarray(state.td_abs)[[6, 7, 8, 9, 0, 1]], 5.0)
    np.testing.assert_array_equal(np.asarray(state.data.reward[:2]), [10.0, 11.0])  # oldest overwritten


def test_set_priorities_duplicates_are_deterministic_last_wins():
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=8, candidates=0)
    state = buffer_with(cfg, np.ones(FILLED, np.float32))
    idx = jnp.array([5, 7, 5, 9, 7, 5])
    td = jnp.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    batched = jax.jit(replay.set_priorities)(state, idx, td)
    seq = state
    for i, d in zip(idx, td):
        seq = replay.set_priorities(seq, i[None], d[None])
    for a, b in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(seq)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(batched.td_abs)[[5, 7, 9]], [6.0, 5.0, 4.0])


def test_trees_track_stored_td():
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=8, candidates=0, alpha_critic=0.7, beta_actor=1.3)
    state = buffer_with(cfg, known_td())
    td = np.asarray(state.td_abs, np.float64)
    filled = np.arange(CAPACITY) < FILLED
    np.testing.assert_allclose(np.asarray(state.critic_tree.leaves), np.where(filled, td ** 0.7, 0), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(state.actor_tree.leaves),
                               np.where(filled, (td + cfg.eps) ** -1.3, 0), rtol=1e-5)


def test_importance_weights_option():
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=N, candidates=0, anchor="none", importance_weights=True)
    td = np.linspace(0.05, 2.0, FILLED).astype(np.float32)
    out = replay.sample(buffer_with(cfg, td), jax.random.key(8))
    idx, w = np.asarray(out.critic_idx), np.asarray(out.critic_weight)
    expected = 1.0 / td[idx]
    np.testing.assert_allclose(w, expected / expected.max(), rtol=1e-5)
    default = replay.sample(buffer_with(dataclasses.replace(cfg, importance_weights=False), td), jax.random.key(8))
    np.testing.assert_array_equal(np.asarray(default.critic_weight), 1.0)


@pytest.mark.parametrize("candidates", [4, 0])
def test_vmap_over_buffers_equals_separate_buffers(candidates):
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=16, candidates=candidates)

    def run(key):
        k_td, k_sample = jax.random.split(key)
        state = replay.add(replay.init(cfg, example()), batch_of(FILLED))
        state = replay.set_priorities(state, jnp.arange(FILLED), jax.random.uniform(k_td, (FILLED,)))
        out = replay.sample(state, k_sample)
        state = replay.set_priorities(state, out.critic_idx, jnp.arange(16, dtype=jnp.float32))
        return state, out

    keys = jax.random.split(jax.random.key(9), 3)
    batched = jax.jit(jax.vmap(run))(keys)
    for i, key in enumerate(keys):
        alone = jax.jit(run)(key)
        for a, b in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(alone)):
            a, b = np.asarray(a)[i], np.asarray(b)
            if np.issubdtype(b.dtype, np.floating):  # a batched reduction may round its last bit otherwise
                np.testing.assert_allclose(a, b, rtol=1e-6, atol=0)
            else:  # indices, counts: exactly, so no buffer's draw leaks into another's
                np.testing.assert_array_equal(a, b)
    assert not np.array_equal(np.asarray(batched[1].critic_idx[0]), np.asarray(batched[1].critic_idx[1]))


@pytest.mark.parametrize("field, value, message", [
    ("lambda_min", 1.5, "lambda_min"), ("lambda_min", -0.1, "lambda_min"), ("alpha_critic", -1.0, "alpha_critic"),
    ("beta_actor", -0.5, "beta_actor"), ("eps", 0.0, "eps"), ("batch_size", 500, "cannot exceed capacity"),
    ("candidates", -1, "candidates"), ("n_cv", 1, "n_cv"), ("critic_stream", "high", "critic_stream"),
    ("actor_stream", "low", "actor_stream"), ("anchor", "sometimes", "anchor"), ("capacity", 2.5, "int"),
])
def test_bad_config_raises(field, value, message):
    kwargs = dict(capacity=256, batch_size=32)
    kwargs[field] = value
    with pytest.raises(ValueError, match=message):
        replay.ReplayConfig(**kwargs)


def test_bad_calls_raise():
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=N)
    state = replay.add(replay.init(cfg, example()), batch_of(10))
    with pytest.raises(ValueError, match="fewer than batch_size"):
        replay.sample(state, jax.random.key(0))
    with pytest.raises(ValueError, match="leading axis"):
        replay.add(state, example())
    with pytest.raises(ValueError, match="exceeds capacity"):
        replay.add(state, batch_of(CAPACITY + 1))
    with pytest.raises(ValueError, match="structure"):
        replay.add(state, {"obs": jnp.zeros((2, 3))})
    with pytest.raises(ValueError, match="equal length"):
        replay.set_priorities(state, jnp.arange(3), jnp.ones(4))
    with pytest.raises(ValueError, match="integer"):
        replay.set_priorities(state, jnp.ones(3), jnp.ones(3))


def filled_with(cfg, k):
    return replay.add(replay.init(cfg, example()), batch_of(k)) if k else replay.init(cfg, example())


@pytest.mark.parametrize("candidates", [4, 0])
def test_sample_jits_and_vmaps_over_keys_with_a_closed_over_state(candidates):
    # A closed-over state is a constant of the traced function: the eager size check must not trace it.
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=N, candidates=candidates)
    state = buffer_with(cfg, known_td())
    keys = jax.random.split(jax.random.key(10), 3)
    batched = jax.jit(jax.vmap(lambda k: replay.sample(state, k)))(keys)
    alone = jax.jit(lambda k: replay.sample(state, k))(keys[1])
    eager = replay.sample(state, keys[1])
    for a, b, c in zip(*(jax.tree_util.tree_leaves(x) for x in (batched, alone, eager))):
        np.testing.assert_allclose(np.asarray(a)[1], np.asarray(b), rtol=1e-6)
        np.testing.assert_allclose(np.asarray(b), np.asarray(c), rtol=1e-6)


def test_can_sample_is_traced_under_jit_and_vmap():
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=N)
    sizes = [0, 10, N - 1, N, FILLED]
    states = jax.tree.map(lambda *x: jnp.stack(x), *(filled_with(cfg, k) for k in sizes))
    got = jax.jit(jax.vmap(replay.can_sample))(states)
    assert got.dtype == jnp.bool_ and got.shape == (len(sizes),)
    np.testing.assert_array_equal(np.asarray(got), [k >= N for k in sizes])

    @jax.jit
    def grow(state, batch):  # the size is traced here: only a traced answer is possible
        return replay.can_sample(state), replay.can_sample(replay.add(state, batch))

    before, after = grow(filled_with(cfg, N - 4), batch_of(4))
    assert not bool(before) and bool(after)
    assert bool(replay.can_sample(filled_with(cfg, N))) and not bool(replay.can_sample(filled_with(cfg, 3)))


@pytest.mark.parametrize("candidates", [4, 0])
def test_jitted_sample_of_an_underfilled_buffer_is_flagged_invalid_and_finite(candidates):
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=N, candidates=candidates, importance_weights=True)
    sample = jax.jit(replay.sample)  # the state is an argument, so traced: no eager check can run
    for k in (0, 10, N):
        out = sample(filled_with(cfg, k), jax.random.key(11))
        assert bool(out.valid) == (k >= N) and out.valid.dtype == jnp.bool_
        assert out.critic_idx.shape == out.actor_idx.shape == (N,)
        assert np.all(np.asarray(out.critic_idx) < max(k, 1)) and np.all(np.asarray(out.actor_idx) < max(k, 1))
        for x in (out.critic_weight, out.actor_weight, out.lam, out.cv):
            assert np.all(np.isfinite(np.asarray(x)))
    assert bool(replay.sample(filled_with(cfg, N), jax.random.key(11)).valid)


def test_eager_sample_of_an_underfilled_buffer_says_what_to_do():
    cfg = replay.ReplayConfig(capacity=CAPACITY, batch_size=N)
    state = filled_with(cfg, 10)
    message = (f"replay.sample: the buffer holds 10 transitions, fewer than batch_size {N}; "
               "add more first (replay.can_sample tells under jit)")
    with pytest.raises(ValueError) as raised:
        replay.sample(state, jax.random.key(0))
    assert str(raised.value) == message
    # A closed-over state is concrete, so the check still runs (at trace time) inside jit.
    with pytest.raises(ValueError, match="holds 10 transitions"):
        jax.jit(lambda k: replay.sample(state, k))(jax.random.key(0))
    # Under vmap over a stack of buffers the size is traced: no error, one flag per buffer.
    stacked = jax.tree.map(lambda *x: jnp.stack(x), filled_with(cfg, FILLED), state)
    out = jax.jit(jax.vmap(replay.sample))(stacked, jax.random.split(jax.random.key(0), 2))
    np.testing.assert_array_equal(np.asarray(out.valid), [True, False])
