"""Deterministic evaluation episodes: the resets they start from, and one played and summed on either kind of env.

This module owns the evaluation-key rule (``evaluation_keys``), the return accumulation (float32 sums of the reward
and of each env metric over an episode's counted steps: up to and including its first ``done``, ``horizon`` steps
at most) and the episode of a policy's deterministic action ``act(obs)`` from a reset:

- on a host env (robosuite, C MuJoCo; also a JAX env stepped one call at a time): ``play`` yields its states as the
  episode goes (``experiments.render`` draws them), ``play_episode`` sums the whole episode (``host_workers``: the
  host-stepped loop's evaluations, ``experiments.evaluate``'s robosuite and mujoco backends), and
  ``play_lockstep`` sums several side by side on a host batch env (C MuJoCo's), to the same numbers;
- on a JAX env, inside a computation: ``play_batch`` plays many episodes at once (``experiments.evaluate``'s mjx
  backend), summed step by step by ``count``, which the fused computation's evaluation lanes (``dspear_jax.lanes``,
  many episodes in flight inside a chunk) sum theirs with too.
"""
from __future__ import annotations

from typing import Any, Callable, Iterator, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


def evaluation_keys(source: jax.Array | int, episodes: int, step: int | None = None) -> jax.Array:
    """The reset keys [episodes] of one evaluation's episodes, by the rule of who evaluates:

    - ``source`` a JAX key (the fused computation's lane: the key its run drew when the chunk ended): its split;
    - ``source`` an int and a ``step`` (the host-stepped loop's evaluation of the chunk that started at ``step``;
      ``source`` the run's index on the run axis): ``PRNGKey(1_000_003 (step + 1) + 1_000 source + e)``;
    - ``source`` an int, no ``step`` (``experiments.evaluate`` and ``experiments.render``; ``source`` the policy's
      seed): ``PRNGKey(10_000 source + e)``.

    Three rules, not one, because each made results that stay: the fused runs' and the host-stepped runs'
    metrics.csv and eval_episodes.csv under experiments/results, and the offline episodes docs/policies.md
    documents (the videos show the robosuite evaluation's episodes). One rule would change two of them.
    """
    if isinstance(source, jax.Array):
        return jax.random.split(source, episodes)
    # Python ints: the host rule's values pass 2**32 (PRNGKey takes them whole; an int32 array would wrap).
    first = 10_000 * source if step is None else 1_000_003 * (step + 1) + 1_000 * source
    return jnp.stack([jax.random.PRNGKey(first + e) for e in range(episodes)])


# ----- a host env, one step at a time ---------------------------------------------------------------------------

class Played(NamedTuple):
    """One episode summed so far on a host env, in float32 (the logs' precision)."""

    total: np.float32  # the return
    steps: int
    metric_sums: dict[str, np.float32]  # each env metric summed over the steps


def add(played: Played, state) -> Played:
    """``played`` with one more step, whose ``state`` carries its reward and metrics."""
    sums = dict(played.metric_sums)
    for name, value in state.metrics.items():
        sums[name] = sums.get(name, np.float32(0)) + np.float32(float(value))
    return Played(played.total + np.float32(float(state.reward)), played.steps + 1, sums)


def play(env, act: Callable[[Any], Any], key, steps: int | None = None) -> Iterator[tuple[Any, Played]]:
    """One deterministic episode of ``act`` (obs -> action) on the host env ``env`` as it goes: (state, the episode
    summed so far) after ``env.reset(key)``, then after each step, until a step is done or ``steps`` (default
    ``env.horizon``) have been taken."""
    state, played = env.reset(key), Played(np.float32(0), 0, {})
    yield state, played
    while played.steps < (env.horizon if steps is None else steps):
        state = env.step(state, np.asarray(act(state.obs)))
        played = add(played, state)
        yield state, played
        if float(state.done):
            return


def play_episode(env, act: Callable[[Any], Any], key) -> Played:
    """``play``'s episode to its end, summed."""
    for _, played in play(env, act, key):
        pass
    return played


def play_lockstep(batch, acts: Sequence[Callable[[Any], Any]], keys: Sequence) -> list[Played]:
    """Episodes played side by side on a host batch env (``envs.native.NativeEnv``: ``reset(keys[n]) -> obs[n]``,
    ``step(actions[n]) -> State`` of the batch, ``horizon``): episode e of ``acts[e]`` from ``keys[e]``, each summed
    as ``play_episode`` sums it on one env. Each action is ``acts[e]`` of one observation, as ``play_episode``
    takes it (a policy's matmul of one row rounds otherwise than of many). The sums are ``play_episode``'s where
    the batch env steps each env as a batch of one does; C MuJoCo's do, but the task's functions, compiled for n
    envs, may round otherwise than for one (in the last float bit). A step of n envs costs about one env's host
    calls (benchmarks/NOTES.md §36): what makes evaluation on C MuJoCo cheap."""
    if len(acts) != len(keys) or not len(keys) or len(keys) != batch.n:
        raise ValueError(f"play_lockstep: {len(acts)} policies and {len(keys)} keys for a batch of {batch.n} envs; "
                         "pass one policy and one key per env of the batch")
    obs = batch.reset(jnp.stack(list(keys)))  # raw or typed keys: the batch env unwraps them
    played, ended = [Played(np.float32(0), 0, {}) for _ in keys], np.zeros(len(keys), bool)
    for _ in range(batch.horizon):
        state = batch.step(np.stack([np.asarray(act(o)) for act, o in zip(acts, obs)]))
        for e in np.flatnonzero(~ended):
            played[e] = add(played[e], _row(state, e))
        ended |= np.asarray(state.done) > 0
        if ended.all():
            break
        obs = state.obs
    return played


class _Row(NamedTuple):
    """One env's reward and metrics of a batch's State: what ``add`` reads."""

    reward: Any
    metrics: dict


def _row(state, e: int) -> _Row:
    return _Row(state.reward[e], {name: value[e] for name, value in state.metrics.items()})


# ----- JAX envs, many episodes at once inside a computation -----------------------------------------------------

@struct.dataclass
class EpisodeSums:
    """Episodes' sums so far inside a computation, float32 of any leading shape (``lanes.EvalLanes`` has these
    fields)."""

    alive: jax.Array  # 1 until the episode's first ``done``
    total: jax.Array  # the return so far
    metric_sums: dict[str, jax.Array]  # each env metric summed over the counted steps
    alive_steps: jax.Array  # the steps counted


def start(env, keys: jax.Array) -> tuple[Any, EpisodeSums]:
    """The JAX env's episodes reset from ``keys`` [episodes], nothing counted yet: (states, sums)."""
    states = jax.vmap(env.reset)(keys)
    zeros = jnp.zeros(keys.shape[0])
    return states, EpisodeSums(alive=jnp.ones(keys.shape[0]), total=zeros,
                               metric_sums={m: zeros for m in states.metrics}, alive_steps=zeros)


def count(sums, stepped, counted: jax.Array):
    """``sums`` (an ``EpisodeSums``, or anything with its fields) after one step of its episodes, to new states
    ``stepped``, counted where ``counted``. Selected with ``where``, not multiplied by a mask, so nothing an
    uncounted step does (a NaN included) reaches a sum."""
    add_counted = lambda total, x: jnp.where(counted, total + x, total)  # noqa: E731
    return sums.replace(
        total=add_counted(sums.total, stepped.reward),
        metric_sums={m: add_counted(v, stepped.metrics[m]) for m, v in sums.metric_sums.items()},
        alive_steps=add_counted(sums.alive_steps, 1.0),
        alive=jnp.where(counted & (stepped.done > 0), 0.0, sums.alive))


def means(sums) -> dict[str, jax.Array]:
    """Each metric's mean over the counted steps of each episode."""
    return {m: v / jnp.maximum(sums.alive_steps, 1.0) for m, v in sums.metric_sums.items()}


def play_batch(env, act: Callable[[jax.Array], jax.Array], keys: jax.Array) -> EpisodeSums:
    """Deterministic episodes of the JAX env ``env`` from ``keys`` [episodes], all at once: ``env.horizon`` steps,
    each episode counted up to its first ``done``. ``act(obs [episodes, obs_size]) -> actions``; trace it inside a
    jitted function."""
    def one(carry, _):
        states, sums = carry
        states = jax.vmap(env.step)(states, act(states.obs))
        return (states, count(sums, states, sums.alive > 0)), None

    return jax.lax.scan(one, start(env, keys), None, length=env.horizon)[0][1]
