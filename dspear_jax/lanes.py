"""Evaluation lanes: the fused computation's evaluations in flight, advanced one environment step per training
iteration.

This module owns ``EvalLanes`` and the lane arithmetic (a fresh lane, one step of a lane, its completed log): a lane's
episodes start from ``episodes.evaluation_keys`` and are summed by ``episodes.count``, as every deterministic
episode is; ``dspear_jax.group`` steps the lanes' environments in the same batch as the training environments.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from dspear_jax import episodes


@struct.dataclass
class EvalLanes:
    """The fused computation's evaluations in flight: ``L`` lanes of ``eval_episodes`` environments each.

    An evaluation is ``horizon`` sequential environment steps: on a GPU, where a step's latency barely depends
    on the batch, running them after each chunk would cost as much as hundreds of training iterations. So the
    evaluation that follows chunk c is started in a lane and advanced one step per training iteration, in the same
    batched environment step as the training envs; ``L = ceil(horizon / iterations per chunk)`` lanes suffice,
    and the log of chunk c is complete, and reported, at the end of chunk c + L (``Group.drain`` finishes the
    last ones). Each lane holds the policy as it was when its chunk ended, so its episodes are those the
    sequential evaluation would run (to float rounding; ``Group.evaluate`` is one lane run alone).

    Leading axis L on every field; ``pending`` is the log of the chunk the lane evaluates (step 0: empty lane).
    """

    actor_params: Any  # the policy when the lane's chunk ended
    env_state: Any  # [L, eval_episodes] environment states
    key: jax.Array  # [L] the evaluation key (the sequential evaluation's)
    steps: jax.Array  # int32[L], environment steps taken (the lane is done at ``horizon``)
    alive: jax.Array  # float32[L, eval_episodes], 1 until the episode's first ``done``
    total: jax.Array  # float32[L, eval_episodes], return so far
    metric_sums: dict[str, jax.Array]  # float32[L, eval_episodes] per env metric, summed over the alive steps
    alive_steps: jax.Array  # float32[L, eval_episodes], the steps counted in ``metric_sums``
    pending: Any  # a ChunkLog; [L] the lane's chunk's log; its evaluation fields are filled when the lane is done


def fresh(env, n_episodes: int, actor_params, key: jax.Array) -> EvalLanes:
    """One lane (no leading L axis, no pending log) about to evaluate ``actor_params``: ``n_episodes`` envs reset
    from the evaluation keys of ``key``, nothing counted yet."""
    states, sums = episodes.start(env, episodes.evaluation_keys(key, n_episodes))
    return EvalLanes(actor_params=actor_params, env_state=states, key=key, steps=jnp.int32(0), alive=sums.alive,
                     total=sums.total, metric_sums=sums.metric_sums, alive_steps=sums.alive_steps, pending=None)


def advance(evals: EvalLanes, stepped, horizon: int) -> EvalLanes:
    """One run's lanes after one step (``stepped``: their new env states); done lanes only keep stepping, counted
    nowhere."""
    counted = (evals.alive > 0) & (evals.steps < horizon)[:, None]
    return episodes.count(evals, stepped, counted).replace(env_state=stepped,
                                                            steps=jnp.minimum(evals.steps + 1, horizon))


def completed(evals: EvalLanes):
    """Every lane's pending log with its evaluation filled in (leading axis L)."""
    return evals.pending.replace(eval_returns=evals.total, eval_metrics=episodes.means(evals))
