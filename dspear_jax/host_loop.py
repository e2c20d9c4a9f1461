"""Training with environments stepped on the host (robosuite itself), around the same compiled pieces.

The fused program (``Trainer.chunk``) steps a JAX environment inside ``lax.scan``. An environment that only runs
on the host — robosuite on a CPU, where it steps ~6× faster than MJX — is driven here instead: per iteration one
jitted, vmapped ``choose_action`` for every run, a host step of each run's K environments, then one jitted,
vmapped ``record`` (store + K updates). Evaluation plays deterministic episodes on a separate host environment.

Resume: the learner, replay and RNG are checkpointed as for the fused program, but a host simulator's state
cannot be, so a resumed host run starts new training episodes where it stopped.
"""
from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from dspear_jax.train import ChunkLog, Outcome, RunState, Trainer


class HostRunner:
    """Drives ``n_runs`` vmapped runs of ``trainer`` over host environments made by ``make_env()``."""

    def __init__(self, trainer: Trainer, make_env: Callable[[], Any], n_runs: int, act_ahead: bool = False):
        """``act_ahead``: choose each action with the learner one update old, so that the update (dispatched
        asynchronously) runs while the host steps the environments; off by default (the paper acts with the
        current learner)."""
        tc = trainer.train_config
        self.act_ahead = act_ahead
        self.trainer, self.n_runs, self.k = trainer, n_runs, tc.envs_per_seed
        self.envs = [[make_env() for _ in range(self.k)] for _ in range(n_runs)]
        self.eval_env = make_env()
        self.horizon = self.eval_env.horizon
        self.states: list[list[Any]] | None = None
        self._choose = jax.jit(jax.vmap(trainer.choose_action, in_axes=(0, 0, None)))
        self._record = jax.jit(jax.vmap(trainer.record, in_axes=(0, 0, 0, None)), donate_argnums=0)
        self._greedy = jax.jit(lambda ts, obs: trainer.act(ts, obs, jax.random.PRNGKey(0), True))

    def _observations(self) -> jax.Array:
        return jnp.asarray(np.stack([[np.asarray(s.obs, np.float32) for s in row] for row in self.states]))

    def start(self, runs: RunState, key: jax.Array) -> RunState:
        """Reset every host environment (seeded from ``key``) and put their observations into ``runs``."""
        keys = jax.random.split(key, self.n_runs * self.k)
        self.states = [[env.reset(keys[r * self.k + k]) for k, env in enumerate(row)]
                       for r, row in enumerate(self.envs)]
        return runs.replace(env_state=self._observations())

    def train_steps(self, runs: RunState, start_step: int, n_steps: int):
        """``n_steps`` environment steps of every run, each with its update (after warm-up).

        Returns (runs, metrics averaged over the updates per run, (sum, count) of finished episode returns).
        """
        stats = []
        n_iterations = n_steps // self.k
        runs, action = self._choose(runs, runs.env_state, jnp.int32(start_step))
        for i in range(n_iterations):
            step = start_step + i * self.k
            action_host = np.asarray(action)
            self.states = [[env.step(st, action_host[r, k]) for k, (env, st) in enumerate(zip(row, srow))]
                           for r, (row, srow) in enumerate(zip(self.envs, self.states))]
            outcome = Outcome(*(jnp.asarray(np.stack([[np.asarray(f(s), np.float32) for s in row]
                                                       for row in self.states]))
                                for f in (lambda s: s.reward, lambda s: s.done, lambda s: s.truncated,
                                          lambda s: s.info["final_obs"])))
            next_obs = self._observations()
            more = i + 1 < n_iterations
            if more and self.act_ahead:
                runs, next_action = self._choose(runs, next_obs, jnp.int32(step + self.k))
            runs, stat = self._record(runs, action, outcome, jnp.int32(step))
            runs = runs.replace(env_state=next_obs)
            if more and not self.act_ahead:
                runs, next_action = self._choose(runs, next_obs, jnp.int32(step + self.k))
            stats.append(stat)
            if more:
                action = next_action
        metrics, trained, (ret_sum, ret_count) = jax.tree.map(lambda *x: np.stack(x, 1), *jax.device_get(stats))
        weight = trained.astype(np.float32)
        metrics = {k: (v * weight).sum(1) / np.maximum(weight.sum(1), 1.0) for k, v in metrics.items()}
        return runs, metrics, (ret_sum.sum(1), ret_count.sum(1))

    def chunk(self, runs: RunState, start_step: int) -> tuple[RunState, ChunkLog]:
        """``eval_every`` steps of every run, then an evaluation; the same log as ``Trainer.chunk``."""
        runs, metrics, (ret_sum, count) = self.train_steps(runs, start_step, self.trainer.train_config.eval_every)
        returns, eval_metrics = self.evaluate(runs, start_step)
        finite = np.array([all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(
            (jax.tree.map(lambda a: a[r], runs.learner.actor_params),
             jax.tree.map(lambda a: a[r], runs.learner.critic_params)))) for r in range(self.n_runs)])
        log = ChunkLog(step=np.asarray(runs.step), eval_returns=returns, eval_metrics=eval_metrics,
                       train_return=np.where(count > 0, ret_sum / np.maximum(count, 1.0), np.nan),
                       metrics=metrics, finite=finite)
        return runs, log

    def evaluate(self, runs: RunState, start_step: int):
        """Each run's deterministic episodes on the host evaluation env: (returns, per-episode metric means)."""
        tc = self.trainer.train_config
        returns = np.zeros((self.n_runs, tc.eval_episodes), np.float32)
        lengths = np.zeros_like(returns)
        metric_sums: dict[str, np.ndarray] = {}
        for r in range(self.n_runs):
            learner = jax.tree.map(lambda a: a[r], runs.learner)
            for e in range(tc.eval_episodes):
                state = self.eval_env.reset(jax.random.PRNGKey(1_000_003 * (start_step + 1) + 1_000 * r + e))
                while True:
                    state = self.eval_env.step(state, np.asarray(self._greedy(learner, jnp.asarray(state.obs))))
                    returns[r, e] += float(state.reward)
                    lengths[r, e] += 1
                    for name, value in state.metrics.items():
                        metric_sums.setdefault(name, np.zeros_like(returns))[r, e] += float(value)
                    if float(state.done) or lengths[r, e] >= self.horizon:
                        break
        return returns, {name: total / lengths for name, total in metric_sums.items()}
