"""Dual-stream prioritised replay (D-SPEAR, paper Section III) as pure functions over an explicit state.

One shared buffer of transitions plus a stored |δ| per slot. ``sample`` returns two index batches of the same static
size N: the critic batch B_C = anchor ∪ critic stream and the actor batch B_A = anchor ∪ actor stream, where the
first ``n_anchor = ⌊λN⌋`` positions of both are the same uniformly drawn anchor slots and λ adapts to the
coefficient of variation of the stored |δ|: λ = 1 − clip(CV, 0, 1 − λ_min), so the more the |δ| spread, the more
of each batch comes from its prioritised stream (docs/design.md, "D-SPEAR, step by step", walks through it). The
uniform-only (SAC/TD3/DDPG) and PER-only samplers and the ablations are modes of this module (``critic_stream``,
``actor_stream``, ``anchor``), not copies.

Usage::

    cfg = ReplayConfig(capacity=250_000)
    state = init(cfg, example_transition)      # one transition, no batch axis
    state = add(state, transitions)            # leading batch axis
    out = sample(state, key)                   # jittable; vmap over a batch of states for several seeds
    state = set_priorities(state, out.critic_idx, td_abs)

Everything is jittable and vmappable; sizes (capacity, batch, candidate count) are static. ``sample`` needs
``size >= batch_size``: called on a concrete state it raises otherwise; under jit, where the size is traced, it
returns a batch of the usual shapes with ``out.valid`` False, and ``can_sample(state)`` (a traced bool, as in
flashbax) tells beforehand, e.g. to guard the update with ``jax.lax.cond``. Shapes and dtypes of the arguments are
checked at trace time (``dspear_jax.checks``), so a wrong one raises a one-line ValueError and costs nothing at run
time.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from dspear_jax import checks, sumtree

CRITIC_STREAMS = ("priority", "uniform")
ACTOR_STREAMS = ("inverse", "uniform", "shared")
ANCHOR_MODES = ("adaptive", "fixed", "none")


def _need(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(f"ReplayConfig: {message}")


@dataclasses.dataclass(frozen=True)
class ReplayStatic:
    """The settings a compiled replay is specialised on: sizes and modes. A ``ReplayState`` holds these as its
    ``config``; its numbers (α_c, β_a, λ_min, ε) it holds only as arrays, in ``ReplayState.params``, so what a state
    says it samples with is what it samples with, also when a sweep set them per run.

    Attributes:
      capacity: slots in the buffer (oldest overwritten when full; the paper's protocol never overwrites).
      batch_size: N, the size of both the critic and the actor batch.
      candidates: the paper's candidate sampling ratio: the streams are drawn from ``candidates * N`` slots drawn
        uniformly from the buffer. 0 draws them from the whole buffer through two sum-trees instead.
      n_cv: number of stored |δ| drawn uniformly to estimate the CV at each sample.
      critic_stream: "priority" (P_C) or "uniform".
      actor_stream: "inverse" (P_A), "uniform", or "shared" (the actor batch is the critic batch).
      anchor: "adaptive" (λ from the CV), "fixed" (λ = λ_min) or "none" (λ = 0: no anchor).
      importance_weights: if True, ``critic_weight``/``actor_weight`` carry importance-sampling weights
        1 / (n·P(i)) normalised by their batch maximum (anchor and uniform rows have P = 1/n); the paper uses
        none, so the default is all ones.
      initial_priority: |δ| given to the first slots, before any priority was written.
    """

    capacity: int
    batch_size: int = 256
    candidates: int = 4
    n_cv: int = 1000
    critic_stream: str = "priority"
    actor_stream: str = "inverse"
    anchor: str = "adaptive"
    importance_weights: bool = False
    initial_priority: float = 1.0

    def __post_init__(self):
        for name in ("capacity", "batch_size", "candidates", "n_cv"):
            value = getattr(self, name)
            _need(isinstance(value, int) and not isinstance(value, bool), f"{name} must be an int, got {value!r}")
        _need(self.capacity >= 1, f"capacity must be >= 1, got {self.capacity}")
        _need(self.batch_size >= 1, f"batch_size must be >= 1, got {self.batch_size}")
        _need(self.batch_size <= self.capacity,
              f"batch_size ({self.batch_size}) cannot exceed capacity ({self.capacity}); raise capacity")
        _need(self.candidates >= 0, f"candidates must be >= 0 (0 = whole buffer via sum-trees), got {self.candidates}")
        _need(self.n_cv >= 2, f"n_cv must be >= 2 to estimate a standard deviation, got {self.n_cv}")
        _need(self.initial_priority > 0.0, f"initial_priority must be > 0, got {self.initial_priority}")
        _need(self.critic_stream in CRITIC_STREAMS,
              f"critic_stream must be one of {CRITIC_STREAMS}, got {self.critic_stream!r}")
        _need(self.actor_stream in ACTOR_STREAMS,
              f"actor_stream must be one of {ACTOR_STREAMS}, got {self.actor_stream!r}")
        _need(self.anchor in ANCHOR_MODES, f"anchor must be one of {ANCHOR_MODES}, got {self.anchor!r}")

    @property
    def uses_trees(self) -> bool:
        """Whether the streams are drawn from the whole buffer (sum-trees) rather than a candidate set."""
        return self.candidates == 0


@dataclasses.dataclass(frozen=True)
class ReplayConfig(ReplayStatic):
    """Replay settings; defaults are the paper's (Table II) with N = 256: ``ReplayStatic``'s fields and the numbers.

    Attributes (besides ``ReplayStatic``'s):
      alpha_critic: α_c, critic stream P_C(i) ∝ |δ_i|^α_c (``critic_stream="priority"`` only).
      beta_actor: β_a, actor stream P_A(i) ∝ (|δ_i| + ε)^-β_a (``actor_stream="inverse"`` only).
      lambda_min: minimum anchor ratio: λ = 1 - clip(CV, 0, 1 - λ_min) (``anchor="adaptive"``), λ = λ_min
        (``anchor="fixed"``).
      eps: ε in the CV denominator and the actor priority.
    ``init`` keeps ``static()`` in the state and the numbers as ``ReplayParams`` arrays.
    """

    alpha_critic: float = 1.0
    beta_actor: float = 1.0
    lambda_min: float = 0.5
    eps: float = 1e-6

    def __post_init__(self):
        super().__post_init__()
        _need(0.0 <= self.lambda_min <= 1.0, f"lambda_min must lie in [0, 1], got {self.lambda_min}")
        _need(self.alpha_critic >= 0.0, f"alpha_critic must be >= 0 (0 = uniform), got {self.alpha_critic}")
        _need(self.beta_actor >= 0.0, f"beta_actor must be >= 0 (0 = uniform), got {self.beta_actor}")
        _need(self.eps > 0.0, f"eps must be > 0 (it keeps (|δ| + eps)^-beta finite), got {self.eps}")

    def static(self) -> ReplayStatic:
        return ReplayStatic(**{f.name: getattr(self, f.name) for f in dataclasses.fields(ReplayStatic)})

    def params(self) -> "ReplayParams":
        return ReplayParams(**{f.name: jnp.float32(getattr(self, f.name)) for f in dataclasses.fields(ReplayParams)})


@struct.dataclass
class ReplayParams:
    """The numeric settings as arrays, so a sweep over them is one vmapped computation (not one per value)."""

    alpha_critic: jax.Array
    beta_actor: jax.Array
    lambda_min: jax.Array
    eps: jax.Array


@struct.dataclass
class ReplayState:
    """The buffer. Array fields are pytree leaves (vmappable); the config is static.

    Fields:
      data: the stored transitions, the example pytree with a leading ``capacity`` axis.
      td_abs: float32[capacity], stored |δ| per slot (the source of every priority).
      insert_pos: int32, next slot to write.
      size: int32, number of filled slots.
      max_td: float32, largest |δ| seen so far: the priority of new slots.
      params: the numeric settings it samples with (``ReplayParams``; per run where a sweep set them).
      critic_tree, actor_tree: sum-trees over |δ|^α_c and (|δ|+ε)^-β_a of the filled slots (global mode only).
    """

    data: Any
    td_abs: jax.Array
    insert_pos: jax.Array
    size: jax.Array
    max_td: jax.Array
    params: ReplayParams
    critic_tree: sumtree.SumTree | None
    actor_tree: sumtree.SumTree | None
    config: ReplayStatic = struct.field(pytree_node=False)


@struct.dataclass
class SampleBatch:
    """What ``sample`` returns. Positions ``< n_anchor`` of both index arrays are the shared anchor slots."""

    critic_idx: jax.Array  # int32[N]
    actor_idx: jax.Array  # int32[N]
    n_anchor: jax.Array  # int32
    lam: jax.Array  # float32, anchor ratio λ
    cv: jax.Array  # float32, CV estimate of the stored |δ|
    critic: Any  # transitions at critic_idx
    actor: Any  # transitions at actor_idx
    critic_weight: jax.Array  # float32[N]
    actor_weight: jax.Array  # float32[N]
    valid: jax.Array  # bool, can_sample(state) when drawn; if False the rows repeat the filled slots (slot 0 if none)


def critic_priority(params: ReplayParams, td_abs: jax.Array) -> jax.Array:
    return td_abs**params.alpha_critic


def actor_priority(params: ReplayParams, td_abs: jax.Array) -> jax.Array:
    return (td_abs + params.eps) ** (-params.beta_actor)


def init(config: ReplayConfig, example: Any) -> ReplayState:
    """An empty buffer for transitions shaped like ``example`` (one transition, no batch axis)."""
    leaves = jax.tree_util.tree_leaves(example)
    if not leaves:
        raise ValueError("replay.init: the example transition has no arrays")
    data = jax.tree_util.tree_map(
        lambda x: jnp.zeros((config.capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example)
    tree = sumtree.init(config.capacity) if config.uses_trees else None
    return ReplayState(
        data=data,
        td_abs=jnp.zeros((config.capacity,), jnp.float32),
        insert_pos=jnp.int32(0),
        size=jnp.int32(0),
        max_td=jnp.float32(config.initial_priority),
        params=config.params(),
        critic_tree=tree,
        actor_tree=tree,
        config=config.static(),
    )


def _write_trees(state: ReplayState, idx: jax.Array, td_abs: jax.Array) -> ReplayState:
    if not state.config.uses_trees:
        return state
    return state.replace(
        critic_tree=sumtree.update(state.critic_tree, idx, critic_priority(state.params, td_abs)),
        actor_tree=sumtree.update(state.actor_tree, idx, actor_priority(state.params, td_abs)),
    )


def add(state: ReplayState, transitions: Any) -> ReplayState:
    """Write a batch of transitions (leading axis K, static) at the insertion point, with priority ``max_td``."""
    stored, stored_struct = jax.tree_util.tree_flatten(state.data)
    named, new_struct = jax.tree_util.tree_flatten_with_path(transitions)
    if new_struct != stored_struct:
        raise ValueError(f"replay.add: transitions have structure {new_struct}, the buffer stores {stored_struct}")
    names = ["transitions" + jax.tree_util.keystr(path) for path, _ in named]
    new = [x for _, x in named]
    for name, buf, x in zip(names, stored, new):
        checks.expect_shape("replay.add", name, x, ("batch",) + buf.shape[1:],
                            " (add takes a batch of transitions with a leading axis)")
    try:
        chex.assert_equal_shape_prefix(new, 1)
    except AssertionError:
        name, x = next((n, x) for n, x in zip(names, new) if jnp.shape(x)[0] != jnp.shape(new[0])[0])
        raise ValueError(f"replay.add: {name} has {jnp.shape(x)[0]} rows, {names[0]} has {jnp.shape(new[0])[0]}; "
                         "every leaf needs the same leading batch axis") from None
    k = jnp.shape(new[0])[0]
    if k > state.config.capacity:
        raise ValueError(f"replay.add: batch of {k} exceeds capacity {state.config.capacity}")

    pos = (state.insert_pos + jnp.arange(k, dtype=jnp.int32)) % state.config.capacity
    data = jax.tree_util.tree_map(lambda buf, x: buf.at[pos].set(jnp.asarray(x, buf.dtype)), state.data, transitions)
    new_td = jnp.full((k,), state.max_td, jnp.float32)
    state = state.replace(
        data=data,
        td_abs=state.td_abs.at[pos].set(new_td),
        insert_pos=(state.insert_pos + k) % state.config.capacity,
        size=jnp.minimum(state.size + k, state.config.capacity).astype(jnp.int32),
    )
    return _write_trees(state, pos, new_td)


def set_priorities(state: ReplayState, idx: jax.Array, td_abs: jax.Array) -> ReplayState:
    """Store new |δ| for slots ``idx``. A slot named twice keeps its last value (as a sequential loop would)."""
    idx = jnp.asarray(idx)
    td_abs = jnp.asarray(td_abs)
    checks.expect_shape("replay.set_priorities", "idx", idx, ("batch",))
    checks.expect_shape("replay.set_priorities", "td_abs", td_abs, idx.shape,
                        " (idx and td_abs are 1-D of equal length)")
    checks.expect_dtype("replay.set_priorities", "idx", idx, int, "an integer dtype")
    checks.expect_dtype("replay.set_priorities", "td_abs", td_abs, float, "a float dtype")
    idx = idx.astype(jnp.int32)
    td_abs = jnp.abs(td_abs).astype(jnp.float32)
    keep = sumtree.last_writer_mask(idx)
    stored = state.td_abs.at[jnp.where(keep, idx, state.config.capacity)].set(td_abs, mode="drop")
    state = state.replace(td_abs=stored, max_td=jnp.maximum(state.max_td, jnp.max(td_abs)))
    return _write_trees(state, idx, td_abs)


def can_sample(state: ReplayState) -> jax.Array:
    """Whether ``sample`` draws valid batches: ``size >= batch_size``, as a bool array (jittable, vmappable).

    flashbax's ``buffer.can_sample(state)``: under jit, guard the update with it (``jax.lax.cond``); a stack of
    buffers gives one bool each. A full batch is also all the CV estimate and the candidate draws need (they draw
    with replacement from the filled slots).
    """
    return state.size >= state.config.batch_size


def _check_can_sample(state: ReplayState) -> None:
    # Only a concrete size can be checked; a traced one is reported by ``SampleBatch.valid``. numpy reads a
    # concrete array without staging an op (jnp would, inside jit), so a state closed over by a jitted function
    # is checked at trace time instead of breaking the trace.
    if isinstance(state.size, jax.core.Tracer):
        return
    size = int(np.asarray(state.size))
    if size < state.config.batch_size:
        raise ValueError(f"replay.sample: the buffer holds {size} transitions, fewer than batch_size "
                         f"{state.config.batch_size}; add more first (replay.can_sample tells under jit)")


def _check_key(key) -> None:
    hint = " (one key; vmap sample to draw with several)"
    if jax.dtypes.issubdtype(jnp.result_type(key), jax.dtypes.prng_key):
        checks.expect_shape("replay.sample", "key", key, (), hint)
        return
    checks.expect_dtype("replay.sample", "key", key, jnp.uint32, "a PRNG key (jax.random.key or a uint32 raw key)")
    # A raw key is uint32[k] (k = 2 for the default threefry); its length is not checked, only that it is one key.
    checks.expect_shape("replay.sample", "key", key, (jnp.shape(key)[-1] if jnp.ndim(key) else 2,), hint)


def uniform_slots(key: jax.Array, n: int, size: jax.Array) -> jax.Array:
    """``n`` slots uniform on [0, size) from one 32-bit draw each.

    ``bits % size`` has a relative bias below size / 2^32 (< 1e-4 for a 250k buffer), far under what any test or
    run can see, and costs half of ``jax.random.randint``, which spends two draws per number to remove it.
    """
    bits = jax.random.bits(key, (n,), jnp.uint32)
    return (bits % jnp.maximum(size, 1).astype(jnp.uint32)).astype(jnp.int32)


def _draw_from_candidates(key, candidates, weights, n):
    """``n`` i.i.d. draws from ``candidates`` with P ∝ ``weights`` by inverse CDF; uniform if all weights are 0.

    Returns (indices, probability of each draw among the candidates).
    """
    total = jnp.sum(weights)
    weights = jnp.where(total > 0, weights, jnp.ones_like(weights))
    cdf = jnp.cumsum(weights)
    u = jax.random.uniform(key, (n,), jnp.float32) * cdf[-1]
    # side="right": the first position whose cdf exceeds u, so a zero-weight candidate (flat cdf) is never chosen.
    # "scan_unrolled": a binary search with no XLA while loop (each loop step would sync with the host on a GPU).
    pos = jnp.minimum(jnp.searchsorted(cdf, u, side="right", method="scan_unrolled"), candidates.shape[0] - 1)
    return candidates[pos], weights[pos] / cdf[-1]


def _draw_from_tree(key, tree, size, n):
    """``n`` i.i.d. draws from the whole buffer with P ∝ leaf priority; uniform if every priority is 0."""
    k_tree, k_uniform = jax.random.split(key)
    positive = tree.total > 0
    idx = jnp.where(positive, sumtree.sample(tree, k_tree, n), uniform_slots(k_uniform, n, size))
    prob = jnp.where(positive, tree.nodes[tree.n_leaves + idx] / tree.total, 1.0 / size)
    return idx, prob


def sample(state: ReplayState, key: jax.Array) -> SampleBatch:
    """Draw the critic and actor batches: λ from the CV of the stored |δ|, ⌊λN⌋ shared uniform anchor slots, the
    rest of each batch from its stream (docs/design.md, "D-SPEAR, step by step", steps 1–5).

    Needs ``size >= batch_size``. With a concrete size (an eager call, or a state closed over by a jitted
    function) a smaller buffer raises ValueError; with a traced one the batch keeps its static shapes, draws with
    replacement from the filled slots (slot 0 if none; weights stay finite) and has ``valid`` False
    (``can_sample`` tells beforehand).
    """
    _check_key(key)
    _check_can_sample(state)
    cfg, params = state.config, state.params
    n = cfg.batch_size
    k_cv, k_anchor, k_cand, k_critic, k_actor = jax.random.split(key, 5)
    # At least 1 so that an empty buffer (only reachable traced, and flagged invalid) gives finite probabilities.
    size = jnp.maximum(state.size, 1)

    # 1. CV of the stored |δ| from n_cv uniform slots; λ from it.
    td_cv = state.td_abs[uniform_slots(k_cv, cfg.n_cv, size)]
    cv = jnp.std(td_cv) / (jnp.mean(td_cv) + params.eps)
    if cfg.anchor == "adaptive":
        lam = 1.0 - jnp.clip(cv, 0.0, 1.0 - params.lambda_min)
    elif cfg.anchor == "fixed":
        lam = params.lambda_min
    else:
        lam = jnp.float32(0.0)
    # 2. ⌊λN⌋ anchor slots; N are always drawn and selected by position so shapes stay static.
    n_anchor = jnp.floor(lam * n).astype(jnp.int32)
    anchor_idx = uniform_slots(k_anchor, n, size)

    # 3–5. The streams, from a uniform candidate set of candidates·N slots or from the whole buffer.
    if cfg.uses_trees:
        def prioritised(k, tree, _priority_fn):
            return _draw_from_tree(k, tree, size, n)
    else:
        cand_idx = uniform_slots(k_cand, cfg.candidates * n, size)
        cand_td = state.td_abs[cand_idx]

        def prioritised(k, _tree, priority_fn):
            idx, prob_in_candidates = _draw_from_candidates(k, cand_idx, priority_fn(params, cand_td), n)
            # P(i) ≈ prob_in_candidates · (candidates·N / size): the candidate set is a uniform subsample.
            return idx, prob_in_candidates * (cand_idx.shape[0] / size)

    uniform_prob = jnp.full((n,), 1.0, jnp.float32) / size
    if cfg.critic_stream == "priority":
        critic_stream_idx, critic_prob = prioritised(k_critic, state.critic_tree, critic_priority)
    else:
        critic_stream_idx, critic_prob = uniform_slots(k_critic, n, size), uniform_prob

    in_anchor = jnp.arange(n) < n_anchor
    critic_idx = jnp.where(in_anchor, anchor_idx, critic_stream_idx)
    critic_prob = jnp.where(in_anchor, uniform_prob, critic_prob)

    if cfg.actor_stream == "shared":
        actor_idx, actor_prob = critic_idx, critic_prob
    else:
        if cfg.actor_stream == "inverse":
            actor_stream_idx, actor_prob = prioritised(k_actor, state.actor_tree, actor_priority)
        else:
            actor_stream_idx, actor_prob = uniform_slots(k_actor, n, size), uniform_prob
        actor_idx = jnp.where(in_anchor, anchor_idx, actor_stream_idx)
        actor_prob = jnp.where(in_anchor, uniform_prob, actor_prob)

    def weights(prob):
        if not cfg.importance_weights:
            return jnp.ones((n,), jnp.float32)
        w = 1.0 / (size * prob)
        return (w / jnp.max(w)).astype(jnp.float32)

    def gather(idx):
        return jax.tree_util.tree_map(lambda x: x[idx], state.data)

    return SampleBatch(
        critic_idx=critic_idx.astype(jnp.int32),
        actor_idx=actor_idx.astype(jnp.int32),
        n_anchor=n_anchor,
        lam=jnp.asarray(lam, jnp.float32),
        cv=cv.astype(jnp.float32),
        critic=gather(critic_idx),
        actor=gather(actor_idx),
        critic_weight=weights(critic_prob),
        actor_weight=weights(actor_prob),
        valid=can_sample(state),
    )
