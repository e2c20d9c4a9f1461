"""Sum-tree: batched updates equal sequential ones, exact sums, and never a zero-priority sample."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from dspear_jax import sumtree
from tests.stat_checks import goodness_of_fit_p

CAPACITY = 37  # not a power of two: padding leaves must never be sampled

update_jit = jax.jit(sumtree.update)
find_jit = jax.jit(sumtree.find)


def _apply_one_by_one(tree, idx, prio):
    for i, p in zip(idx, prio):
        tree = update_jit(tree, jnp.array([i]), jnp.array([p]))
    return tree


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, CAPACITY - 1), st.floats(0, 100, width=32)), min_size=1, max_size=24))
def test_batched_update_equals_sequential_including_duplicates(writes):
    idx = np.array([i for i, _ in writes], np.int32)
    prio = np.array([p for _, p in writes], np.float32)
    # Pad to a fixed length so one compilation serves every example: repeat the first write before the others,
    # which sequential semantics make a no-op.
    pad = 24 - len(idx)
    idx_p = np.concatenate([np.full(pad, idx[0]), idx]).astype(np.int32)
    prio_p = np.concatenate([np.full(pad, prio[0]), prio]).astype(np.float32)
    start = sumtree.build(sumtree.init(CAPACITY), jnp.arange(CAPACITY, dtype=jnp.float32))
    batched = update_jit(start, jnp.asarray(idx_p), jnp.asarray(prio_p))
    sequential = _apply_one_by_one(start, idx, prio)
    np.testing.assert_array_equal(np.asarray(batched.nodes), np.asarray(sequential.nodes))
    # The internal nodes are exactly what a bottom-up rebuild of the final leaves gives.
    rebuilt = sumtree.build(start, batched.leaves)
    np.testing.assert_array_equal(np.asarray(batched.nodes), np.asarray(rebuilt.nodes))


def test_last_writer_mask_keeps_last_occurrence():
    mask = sumtree.last_writer_mask(jnp.array([3, 1, 3, 2, 1, 3]))
    np.testing.assert_array_equal(np.asarray(mask), [False, False, False, True, True, True])


def test_sampling_frequencies_match_priorities():
    prio = np.zeros(CAPACITY, np.float32)
    prio[:30] = np.linspace(0.1, 3.0, 30)
    prio[[4, 9, 17]] = 0.0  # holes inside the filled part
    tree = sumtree.build(sumtree.init(CAPACITY), jnp.asarray(prio))
    draws = np.asarray(jax.jit(sumtree.sample, static_argnums=2)(tree, jax.random.key(0), 200_000))
    assert prio[draws].min() > 0
    assert goodness_of_fit_p(draws, prio) > 1e-3
    # The same test rejects a wrong distribution (power check: the assertion above can fail).
    assert goodness_of_fit_p(draws, (prio > 0).astype(np.float64)) < 1e-9


def test_find_at_boundaries_never_lands_on_empty_leaf():
    prio = np.zeros(CAPACITY, np.float32)
    prio[[0, 5, 6]] = [1e-7, 3.0, 1e-3]  # mass at the left, trailing zeros to the right
    tree = sumtree.build(sumtree.init(CAPACITY), jnp.asarray(prio))
    total = np.float32(tree.total)
    # Values at and beyond the total (what rounding of u·total can produce) and at every prefix-sum boundary.
    values = np.array([0.0, total, np.nextafter(total, np.float32(np.inf)), 2 * total, 1e-7, 3.0000001, 3.0],
                      np.float32)
    leaves = np.asarray(find_jit(tree, jnp.asarray(values)))
    assert np.all(prio[leaves] > 0), leaves


@pytest.fixture(scope="module")
def churned_tree():
    """A tree after 2^20 (> 10^6) random float32 updates spanning 12 orders of magnitude, many of them zeros."""
    capacity, filled, batch, steps = 4096, 3000, 256, 4096

    def body(tree, key):
        k_idx, k_mag, k_zero = jax.random.split(key, 3)
        idx = jax.random.randint(k_idx, (batch,), 0, filled)
        prio = 10.0 ** jax.random.uniform(k_mag, (batch,), minval=-8.0, maxval=4.0)
        prio = jnp.where(jax.random.bernoulli(k_zero, 0.3, (batch,)), 0.0, prio)
        return sumtree.update(tree, idx, prio), None

    tree, _ = jax.jit(lambda t, keys: jax.lax.scan(body, t, keys))(
        sumtree.init(capacity), jax.random.split(jax.random.key(7), steps))
    return tree, filled


def test_no_zero_priority_sample_after_a_million_updates(churned_tree):
    tree, filled = churned_tree
    leaves = np.asarray(tree.leaves)
    draws = np.asarray(jax.jit(sumtree.sample, static_argnums=2)(tree, jax.random.key(3), 1_000_000))
    assert draws.max() < filled
    assert leaves[draws].min() > 0
    # Worst case too: every value at or beyond the root.
    edge = jnp.full((4,), tree.total) * jnp.array([1.0, 1.0000001, 1.5, 2.0])
    assert leaves[np.asarray(find_jit(tree, edge))].min() > 0


def test_root_stays_exact_after_a_million_updates(churned_tree):
    tree, _ = churned_tree
    exact = np.asarray(tree.leaves, np.float64).sum()
    assert abs(float(tree.total) - exact) <= 1e-4 * exact
    rebuilt = sumtree.build(tree, tree.leaves)
    np.testing.assert_array_equal(np.asarray(tree.nodes), np.asarray(rebuilt.nodes))


def test_invalid_capacity_raises():
    with pytest.raises(ValueError, match="capacity"):
        sumtree.init(0)
