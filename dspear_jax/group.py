"""Groups of algorithms: several algorithms' batches of runs on one environment as ONE compiled computation.

This module owns ``Group``: each iteration every algorithm chooses its actions, then all environments of all
runs of all algorithms (training envs and evaluation lanes) step as one batch, then each algorithm stores and
updates. It is built on the single run's pieces (``dspear_jax.train``): a run alone is a group of one algorithm with
one run, so there is one mechanism, and one meaning of a chunk (``Group.chunk``; the host-stepped loop's chunk,
``dspear_jax.host_loop``, returns the same).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from dspear_jax import episodes, lanes
from dspear_jax.lanes import EvalLanes
from dspear_jax.train import ChunkLog, RunState, TrainConfig, Trainer, chunk_log, summarise
from envs.base import Env


@dataclasses.dataclass(frozen=True)
class Group:
    """Several algorithms' batches of runs on one environment as ONE computation.

    ``runs`` maps each algorithm to its runs batched on a leading axis (any size per algorithm). Every iteration
    each algorithm chooses its actions, then all environments of all runs of all algorithms step as one batch,
    then each algorithm stores and updates: on a GPU a small batch of MJX environments costs nearly what one
    does (the step is latency-bound), so stepping the algorithms' environments together instead of one
    algorithm after the other divides the environment time by the number of algorithms. The evaluations in
    flight (``EvalLanes``) join the same batch. Per run the result is that of the run alone (a group of one
    algorithm's one run); ``evaluate`` runs one lane per run on its own.

    ``on_steps``: a host function that hears, from inside ``train_steps``' scan (``jax.debug.callback``), the
    environment steps per run done after every ``report_every`` iterations (a divisor of a chunk's: the scan runs
    as blocks of that many, with no per-iteration branch); None: the computation has no callback.
    """

    trainers: Mapping[str, Trainer]
    on_steps: Callable[[jax.Array], None] | None = None
    report_every: int = 1

    def __post_init__(self):
        first = next(iter(self.trainers.values()), None)
        if first is None:
            raise ValueError("Group: no trainers")
        for name, t in self.trainers.items():
            if t.train_config != first.train_config or t.env is not first.env:
                raise ValueError(f"Group: {name!r} has another train config or environment than the first "
                                 "trainer; a group shares both")

    @property
    def _cfg(self) -> TrainConfig:
        return next(iter(self.trainers.values())).train_config

    @property
    def _env(self) -> Env:
        return next(iter(self.trainers.values())).env

    @property
    def _lanes(self) -> int:
        return next(iter(self.trainers.values())).lanes

    def _step_together(self, env_states: dict, actions: dict) -> dict:
        """One ``env.step`` over every (algorithm, run, env) at once, as one flat batch (one ``vmap``, not one
        nested per axis); each algorithm's new states back."""
        names = list(self.trainers)
        sizes = [jax.tree.leaves(env_states[a])[0].shape[0] for a in names]
        if len(names) == 1:  # nothing to join: no stacked copy of the states
            return {names[0]: self._flat_step(env_states[names[0]], actions[names[0]], 2)}
        if len(set(sizes)) == 1:
            # Stacked on a new second axis, so the run axis stays first and keeps its sharding over devices (the
            # flat batch splits into contiguous blocks of whole runs; concatenating sharded run axes would move
            # runs between devices every step).
            stack = lambda trees: jax.tree.map(lambda *xs: jnp.stack(xs, axis=1), *trees)  # noqa: E731
            stepped = self._flat_step(stack([env_states[a] for a in names]), stack([actions[a] for a in names]), 3)
            return {a: jax.tree.map(lambda x, i=i: x[:, i], stepped) for i, a in enumerate(names)}
        concat = lambda trees: jax.tree.map(lambda *xs: jnp.concatenate(xs), *trees)  # noqa: E731
        stepped = self._flat_step(concat([env_states[a] for a in names]), concat([actions[a] for a in names]), 2)
        offsets = np.cumsum([0] + sizes)
        return {a: jax.tree.map(lambda x, o=o, n=n: x[o:o + n], stepped)
                for a, o, n in zip(names, offsets[:-1], sizes)}

    def _flat_step(self, env_states, actions: jax.Array, batch_axes: int):
        """``env.step`` over the first ``batch_axes`` axes of the states and actions, merged into one."""
        shape = actions.shape[:batch_axes]
        # Sizes spelled out, not -1: MJX states hold zero-size arrays, for which -1 is undefined.
        flat = lambda x: x.reshape((math.prod(shape),) + x.shape[batch_axes:])  # noqa: E731
        stepped = jax.vmap(self._env.step)(jax.tree.map(flat, env_states), flat(actions))
        return jax.tree.map(lambda x: x.reshape(shape + x.shape[1:]), stepped)

    def _lane_actions(self, learners_: dict, evals: dict) -> dict:
        """Each lane's deterministic actions from its own policy snapshot: {algo: [runs, L, episodes, A]}."""
        def of_run(t, ts, ev):
            return jax.vmap(lambda p, obs, k: t.act(ts.replace(actor_params=p), obs, k, True))(
                ev.actor_params, ev.env_state.obs, ev.key)

        return {a: jax.vmap(lambda ts, ev, t=t: of_run(t, ts, ev))(learners_[a], evals[a])
                for a, t in self.trainers.items()}

    @staticmethod
    def _flat(x: jax.Array) -> jax.Array:
        """[runs, L, episodes, ...] -> [runs, L * episodes, ...]: lanes as envs of one batch."""
        # Sizes spelled out, not -1: MJX states hold zero-size arrays, for which -1 is undefined.
        return x.reshape(x.shape[:1] + (x.shape[1] * x.shape[2],) + x.shape[3:])

    @staticmethod
    def _unflat(x: jax.Array, lanes: int) -> jax.Array:
        return x.reshape(x.shape[:1] + (lanes, x.shape[1] // lanes) + x.shape[2:])

    def _step_lanes(self, learners_: dict, evals: dict, n_steps: int) -> dict:
        """``n_steps`` steps of the lanes alone (no training envs), all algorithms' as one batch."""
        def one(evals, _):
            actions = self._lane_actions(learners_, evals)
            stepped = self._step_together({a: jax.tree.map(self._flat, ev.env_state) for a, ev in evals.items()},
                                          {a: self._flat(x) for a, x in actions.items()})
            return {a: jax.vmap(self._advance)(ev, jax.tree.map(
                lambda x, n=ev.steps.shape[1]: self._unflat(x, n), stepped[a])) for a, ev in evals.items()}, None

        return jax.lax.scan(one, evals, None, length=n_steps)[0]

    def _advance(self, evals: EvalLanes, stepped) -> EvalLanes:
        return lanes.advance(evals, stepped, self._env.horizon)

    def train_steps(self, runs: dict, start_step: jax.Array, n_steps: int):
        """``n_steps`` environment steps (static, a multiple of K) of every run from ``start_step``, each followed
        by its update, the evaluation lanes advancing one step in the same environment batch. Returns (runs,
        {algo: metrics averaged over each run's updates [runs]}, {algo: (sum and count of each run's finished
        training-episode returns, count of its diverged environment steps)})."""
        k_envs, n_lanes = self._cfg.envs_per_seed, self._lanes

        def iteration(runs, step):
            acted = {a: jax.vmap(t.choose_action, in_axes=(0, 0, None))(runs[a], runs[a].env_state.obs, step)
                     for a, t in self.trainers.items()}
            lane_actions = self._lane_actions({a: r.learner for a, r in runs.items()},
                                              {a: r.evals for a, r in runs.items()})
            join = lambda train, lane: jnp.concatenate([train, self._flat(lane)], axis=1)  # noqa: E731
            # Per run, the K training envs then the L x episodes evaluation envs: one batch.
            stepped = self._step_together(
                {a: jax.tree.map(join, run.env_state, run.evals.env_state) for a, (run, _) in acted.items()},
                {a: join(action, lane_actions[a]) for a, (_, action) in acted.items()})
            out = {}
            for a, t in self.trainers.items():
                run, action = acted[a]
                train_state = jax.tree.map(lambda x: x[:, :k_envs], stepped[a])
                lane_state = jax.tree.map(lambda x: self._unflat(x[:, k_envs:], n_lanes), stepped[a])
                run, stats = jax.vmap(t.record, in_axes=(0, 0, 0, None))(run, action, train_state, step)
                evals = jax.vmap(self._advance)(run.evals, lane_state)
                out[a] = (run.replace(env_state=train_state, evals=evals), stats)
            return {a: run for a, (run, _) in out.items()}, {a: stats for a, (_, stats) in out.items()}

        n_iterations = n_steps // k_envs
        steps = start_step + k_envs * jnp.arange(n_iterations, dtype=jnp.int32)
        if self.on_steps is None:
            runs, stats = jax.lax.scan(iteration, runs, steps)
        else:
            # Blocks of report_every iterations, the host told after each: a per-iteration lax.cond costs every
            # iteration, reporting or not (benchmarks/NOTES.md §12-13: 6x what the blocks cost on a CPU).
            if n_iterations % self.report_every:
                raise ValueError(f"Group: report_every ({self.report_every}) must divide the {n_iterations} "
                                 "iterations of train_steps")

            def block(runs, block_steps):
                runs, stats = jax.lax.scan(iteration, runs, block_steps)
                jax.debug.callback(self.on_steps, block_steps[-1] + k_envs)
                return runs, stats

            runs, stats = jax.lax.scan(block, runs, steps.reshape(n_iterations // self.report_every,
                                                                  self.report_every))
            stats = jax.tree.map(lambda x: x.reshape((n_iterations,) + x.shape[2:]), stats)
        summaries = {a: summarise(s, axis=0) for a, s in stats.items()}  # leading axes [iterations, runs]
        return runs, {a: m for a, (m, _) in summaries.items()}, {a: r for a, (_, r) in summaries.items()}

    def evaluate(self, learners_: dict, keys: dict) -> dict:
        """``eval_episodes`` deterministic episodes of ``horizon`` steps per run, at once (one lane each), all
        runs' episodes stepped together: {algo: (returns [runs, episodes], {metric: per-episode mean})}."""
        cfg, env = self._cfg, self._env
        lane = lambda ts, k: jax.tree.map(lambda x: x[None], lanes.fresh(env, cfg.eval_episodes, ts.actor_params, k))  # noqa: E731
        evals = {a: jax.vmap(lane)(learners_[a], keys[a]) for a in self.trainers}
        evals = self._step_lanes(learners_, evals, env.horizon)
        return {a: (ev.total[:, 0], jax.tree.map(lambda m: m[:, 0], episodes.means(ev))) for a, ev in evals.items()}

    def chunk(self, runs: dict, start_step: jax.Array) -> tuple[dict, dict, dict]:
        """``eval_every`` steps of every run; then this chunk's evaluation starts in a lane.

        Returns (runs, {algo: the log this chunk completed, that of the chunk L earlier, step 0 while the pipeline
        fills}, {algo: this chunk's log without its evaluation, for checks that must not wait}), logs batched
        over runs.
        """
        cfg = self._cfg
        runs, metrics, returns = self.train_steps(runs, start_step, cfg.eval_every)
        # The lane of chunk c is c mod L: the lane it reuses was started L chunks ago and has finished.
        lane = (start_step // cfg.eval_every) % self._lanes
        done, current, out = {}, {}, {}
        for a, t in self.trainers.items():
            run = runs[a]
            no_eval = jnp.zeros((run.step.shape[0], cfg.eval_episodes))  # [runs, episodes]: the lane fills it in
            current[a] = chunk_log(run.step, (metrics[a], returns[a]),
                                   (run.learner.actor_params, run.learner.critic_params), no_eval,
                                   {m: no_eval for m in run.evals.metric_sums})
            done[a] = jax.tree.map(lambda x: x[:, lane], jax.vmap(lanes.completed)(run.evals))
            out[a] = jax.vmap(lambda r, log, t=t: self._start_lane(t, r, log, lane))(run, current[a])
        return out, done, current

    def _start_lane(self, t: Trainer, run: RunState, log: ChunkLog, lane: jax.Array) -> RunState:
        """One run: its evaluation of the policy as it is now starts in ``lane``, from a key split from the run's
        (``episodes.evaluation_keys``' fused rule)."""
        k_eval, k_next = jax.random.split(run.key)
        fresh = lanes.fresh(t.env, self._cfg.eval_episodes, run.learner.actor_params, k_eval).replace(pending=log)
        return run.replace(key=k_next, evals=jax.tree.map(lambda f, v: f.at[lane].set(v), run.evals, fresh))

    def drain(self, runs: dict) -> tuple[dict, dict]:
        """Finish every evaluation in flight (``horizon`` more steps of the lanes alone, no training): (runs
        with empty lanes, {algo: ChunkLog [runs, L], step 0 where a lane was empty}). Order by ``step``."""
        evals = self._step_lanes({a: r.learner for a, r in runs.items()}, {a: r.evals for a, r in runs.items()},
                                 self._env.horizon)
        runs = {a: run.replace(evals=evals[a]) for a, run in runs.items()}
        logs = {a: jax.vmap(lanes.completed)(run.evals) for a, run in runs.items()}
        emptied = {a: run.replace(evals=run.evals.replace(
            pending=run.evals.pending.replace(step=jnp.zeros_like(run.evals.pending.step))))
            for a, run in runs.items()}
        return emptied, logs
