"""A flat-array sum-tree: O(log n) proportional sampling and batched priority updates, jittable.

Layout: a 1-indexed binary heap in one float32 array of ``2 * n_leaves`` entries (entry 0 unused), where
``n_leaves`` is the capacity rounded up to a power of two; leaf ``i`` lives at ``n_leaves + i``.

Numerics (flashbax #52: float32 drift made a tree sample zero-priority items). Two rules make that impossible:
1. Every update *recomputes* each touched ancestor as ``left + right`` from its children instead of adding a
   delta, so no error accumulates over updates: the tree is always the exact float32 pairwise sum of its leaves,
   whatever the history (the root stays within a few ulps·log2(n) of the exact sum).
2. The descent never enters a zero-mass subtree: it goes right only if the right child has positive mass (and left
   if the left child has none). Starting from a root with positive mass, every step keeps positive mass, so the
   leaf reached has positive priority. Rounding in ``value - left`` can at worst bias the choice between two
   positive-mass children by an ulp, never select an empty one.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class SumTree:
    """Priorities of ``capacity`` leaves and their partial sums. ``nodes[1]`` is the total."""

    nodes: jax.Array  # float32[2 * n_leaves]
    capacity: int = struct.field(pytree_node=False)
    depth: int = struct.field(pytree_node=False)

    @property
    def n_leaves(self) -> int:
        return 1 << self.depth

    @property
    def total(self) -> jax.Array:
        return self.nodes[1]

    @property
    def leaves(self) -> jax.Array:
        return self.nodes[self.n_leaves : self.n_leaves + self.capacity]


def init(capacity: int) -> SumTree:
    """An all-zero tree over ``capacity`` leaves."""
    if capacity < 1:
        raise ValueError(f"sum-tree capacity must be >= 1, got {capacity}")
    depth = max(1, (capacity - 1).bit_length())
    return SumTree(nodes=jnp.zeros(2 << depth, jnp.float32), capacity=capacity, depth=depth)


def last_writer_mask(idx: jax.Array) -> jax.Array:
    """True at the last occurrence of each index in ``idx``: the write that a sequential loop would keep.

    Scatters with duplicate indices have no defined order on accelerators; masking the earlier duplicates makes a
    batched update deterministic and equal to applying the rows one after another.
    """
    n = idx.shape[0]
    order = jnp.argsort(idx, stable=True)  # equal indices keep their original order
    sorted_idx = idx[order]
    is_last_sorted = jnp.concatenate([sorted_idx[1:] != sorted_idx[:-1], jnp.ones((1,), bool)])
    return jnp.zeros((n,), bool).at[order].set(is_last_sorted)


def update(tree: SumTree, idx: jax.Array, priorities: jax.Array) -> SumTree:
    """Set leaves ``idx`` to ``priorities`` (>= 0); duplicates resolve to the last value, as sequential updates do."""
    idx = jnp.asarray(idx, jnp.int32)
    priorities = jnp.asarray(priorities, jnp.float32)
    keep = last_writer_mask(idx)
    # Dropped writes go to an out-of-range position, which mode="drop" ignores.
    leaf_pos = jnp.where(keep, tree.n_leaves + idx, tree.nodes.shape[0])
    nodes = tree.nodes.at[leaf_pos].set(priorities, mode="drop")

    def recompute_level(level, nodes):
        # Duplicated parents all write the same value (computed from the same children), so order is irrelevant.
        parent = (tree.n_leaves + idx) >> (level + 1)
        return nodes.at[parent].set(nodes[2 * parent] + nodes[2 * parent + 1])

    # Unrolled (the depth is static): an XLA while loop costs a device-to-host sync per level on a GPU.
    nodes = jax.lax.fori_loop(0, tree.depth, recompute_level, nodes, unroll=True)
    return tree.replace(nodes=nodes)


def build(tree: SumTree, priorities: jax.Array) -> SumTree:
    """Replace all leaves at once (O(n)): the bottom-up pairwise sums of ``priorities``."""
    leaves = jnp.zeros(tree.n_leaves, jnp.float32).at[: tree.capacity].set(priorities.astype(jnp.float32))
    levels = [leaves]
    while levels[-1].shape[0] > 1:
        child = levels[-1]
        levels.append(child[0::2] + child[1::2])
    nodes = jnp.concatenate([jnp.zeros((1,), jnp.float32)] + levels[::-1])
    return tree.replace(nodes=nodes)


def find(tree: SumTree, values: jax.Array) -> jax.Array:
    """Leaf index for each ``value`` in [0, total): the leaf whose prefix-sum interval contains it.

    Never returns a zero-priority leaf while ``total > 0`` (module docstring, rule 2).
    """
    values = jnp.asarray(values, jnp.float32)

    def descend(_, carry):
        node, value = carry
        left = tree.nodes[2 * node]
        right = tree.nodes[2 * node + 1]
        go_right = ((value >= left) & (right > 0)) | (left <= 0)
        value = jnp.where(go_right, value - left, value)
        return 2 * node + go_right.astype(jnp.int32), value

    start = jnp.ones(values.shape, jnp.int32)
    node, _ = jax.lax.fori_loop(0, tree.depth, descend, (start, values), unroll=True)
    return node - tree.n_leaves


def sample(tree: SumTree, key: jax.Array, n: int) -> jax.Array:
    """``n`` i.i.d. leaf indices with P(i) = priority_i / total (``total`` must be > 0)."""
    values = jax.random.uniform(key, (n,), jnp.float32) * tree.total
    return find(tree, values)
