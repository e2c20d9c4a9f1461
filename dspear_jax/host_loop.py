"""Training with environments stepped on the host (robosuite itself), around the same compiled pieces.

The fused computation (``group.Group.chunk``) steps a JAX environment inside ``lax.scan``. An environment that only runs
on the host — robosuite, or the MJX scene in C MuJoCo, which on a CPU step faster than MJX (docs/design.md,
"Measured facts behind the defaults") — is driven here instead: per iteration one jitted, vmapped
``choose_action`` for every run, a host step of each run's K environments, then one jitted,
vmapped ``record`` (store + K updates). Evaluation plays deterministic episodes on separate host environments.
Where the environments run (this process, or worker processes stepping them in parallel) is
``dspear_jax.host_workers``'s business; the numbers are the same either way.

Resume: the learner, replay and RNG are checkpointed as for the fused computation, and beside them every training
env's whole state (``HostEnvs.get_state``), so a resumed run continues the same episodes and logs what an
uninterrupted run logs. A chunk can also be checkpointed and stopped within: at its safe points (between training
iterations, between evaluation episodes or a batch env's groups of them) ``SafePoints`` asks whether to stop and saves the chunk's ``Progress``
(iterations done, their statistics, the action chosen for the next), from which ``HostLoop.chunk`` resumes
exactly. An evaluation stopped part-way is played again whole (its episodes depend on the policy and key alone).
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from dspear_jax import episodes, host_workers, policy
from dspear_jax.train import RunState, Trainer, chunk_log, summarise

REPORT_EVERY_S = 1.0  # how often train_steps tells its caller how far it is


@struct.dataclass
class Progress:
    """How far one algorithm's runs are through a chunk's training: what continues it exactly (a pytree, so
    ``jax.device_get`` brings its arrays to the host for a checkpoint)."""

    iterations: int = struct.field(pytree_node=False, default=0)  # iterations done
    stats: tuple = ()  # each done iteration's statistics from ``Trainer.record`` (device or numpy arrays)
    action: Any = None  # the action chosen for the next iteration (None: to choose from ``runs.env_state``)


@dataclasses.dataclass(frozen=True)
class SafePoints:
    """How a host-stepped chunk is checkpointed and stopped from within, at its safe points: between training
    iterations and between evaluation episodes."""

    stop: Callable[[], bool]  # polled at every safe point: True stops the chunk there, checkpointed
    checkpoint: Callable[[dict, dict, int], None]  # (runs, {algo: Progress}, steps done in the chunk): save them
    every_s: float = math.inf  # wall-clock seconds between checkpoints within a chunk


def _stacked(stats: tuple):
    """A chunk's iterations' statistics on the host, stacked on axis 1 (``[runs, iterations]``)."""
    return jax.tree.map(lambda *x: np.stack(x, 1), *jax.device_get(stats))


class HostLoop:
    """Several algorithms' runs over host environments that it opens and steps, chunk by chunk: the host-stepped
    counterpart of ``group.Group`` with the same ``chunk`` (its evaluations complete at once, so the completed log
    is the current one). The algorithms go one after another, each over its own bank of envs
    (``host_workers.HostEnvs``: its ``n_runs`` × K training envs, flat and run-major, and its evaluation).
    """

    def __init__(self, trainers: Mapping[str, Trainer], n_runs: int, make_env: Callable[[], Any], workers: int = 0,
                 act_ahead: bool = False):
        """``make_env``, ``workers``: how ``open`` opens the envs (``host_workers.open_envs``). ``act_ahead``:
        choose each action with the learner one update old, so that the update (dispatched asynchronously) runs
        while the host steps the environments; off by default (the paper acts with the current learner)."""
        self.trainers, self.n_runs = dict(trainers), n_runs
        self.train_config = next(iter(trainers.values())).train_config
        self.k = self.train_config.envs_per_seed
        self.make_env, self.workers, self.act_ahead = make_env, workers, act_ahead
        self._envs: host_workers.InProcess | host_workers.WorkerPool | None = None
        self.banks: dict[str, host_workers.HostEnvs] = {}  # {algo: its envs}, while open

        def chosen(t: Trainer):
            # Only the runs' new keys and the actions come out: returning the whole RunState from a computation that
            # does not donate it copied every run's replay each iteration (179 of 301 ms for 5 seeds of 250,000
            # slots; benchmarks/NOTES.md §15).
            def choose(run, obs, step):
                run, action = t.choose_action(run, obs, step)
                return run.key, action

            return choose

        self._choose = {a: jax.jit(jax.vmap(chosen(t), in_axes=(0, 0, None))) for a, t in trainers.items()}
        self._record = {a: jax.jit(jax.vmap(t.record, in_axes=(0, 0, 0, None)), donate_argnums=0)
                        for a, t in trainers.items()}

    # ----- the envs ---------------------------------------------------------------------------------------------

    def open(self) -> None:
        """Open every algorithm's envs (and start the workers), unless they are open."""
        if self._envs is None:
            self._envs = host_workers.open_envs(self.make_env, [self.n_runs * self.k] * len(self.trainers),
                                                self.workers)
            self.banks = dict(zip(self.trainers, self._envs.banks))

    def close(self) -> None:
        """Close the envs (and end the workers); ``open`` opens them again."""
        if self._envs is not None:
            self._envs.close()
            self._envs, self.banks = None, {}

    def start(self, runs: dict, key: jax.Array) -> dict:
        """Every algorithm's runs on new episodes: each env reset (every algorithm's from ``key``), its observation
        put into ``runs``, the episode returns zeroed."""
        keys = np.asarray(jax.random.split(key, self.n_runs * self.k))
        return {a: run.replace(env_state=self._per_run(self.banks[a].reset(keys), run),
                               episode_return=jnp.zeros_like(run.episode_return)) for a, run in runs.items()}

    def env_states(self) -> list:
        """Every algorithm's envs' states (``HostEnvs.get_state``), in algorithm order, for ``set_env_states``."""
        return [bank.get_state() for bank in self.banks.values()]

    def set_env_states(self, states: list) -> None:
        for bank, bank_states in zip(self.banks.values(), states):
            bank.set_state(bank_states)

    # ----- one algorithm's runs -----------------------------------------------------------------------------------

    def _chosen(self, algo: str, runs: RunState, obs: jax.Array, step: jax.Array) -> tuple[RunState, jax.Array]:
        key, action = self._choose[algo](runs, obs, step)
        return runs.replace(key=key), action

    @staticmethod
    def _placed(x, runs: RunState) -> jax.Array:
        """``x`` on the runs' device(s), committed as the runs are: the jitted steps see one placement for every
        argument whether they come fresh from the envs, from a computation or from a checkpoint (each mix of
        committed and uncommitted arrays compiled ``record`` once more)."""
        return jax.device_put(x, runs.step.sharding)

    def _per_run(self, x: np.ndarray, runs: RunState) -> jax.Array:
        """[n_runs * K, ...] -> [n_runs, K, ...] on the runs' device."""
        return self._placed(x.reshape((self.n_runs, self.k) + x.shape[1:]), runs)

    def train_steps(self, algo: str, runs: RunState, start_step: int, n_steps: int,
                    on_steps: Callable[[int], None] | None = None):
        """``n_steps`` environment steps of every run of ``algo``, each with its update (after warm-up).

        ``on_steps(steps done so far in this call)`` is heard about every ``REPORT_EVERY_S`` seconds.
        Returns (runs, metrics averaged over the updates per run, (sum and count of finished episode returns, count
        of diverged steps)).
        """
        runs, progress = self.train_from(algo, runs, start_step, n_steps, Progress(), on_steps)
        return runs, *summarise(_stacked(progress.stats), axis=1, xp=np)

    def train_from(self, algo: str, runs: RunState, start_step: int, n_steps: int, progress: Progress,
                   on_steps: Callable[[int], None] | None = None,
                   safe_point: Callable[[RunState, Progress], bool] | None = None) -> tuple[RunState, Progress]:
        """``train_steps``' ``n_steps`` from ``start_step``, continued from ``progress``: (runs, progress). After
        every iteration but the last, ``safe_point(runs, progress)`` may stop it (True): the progress returned then
        has fewer iterations than ``n_steps // K``, and ``train_from(algo, runs, ..., progress)`` continues
        exactly."""
        stats = list(progress.stats)
        n_iterations = n_steps // self.k
        if progress.iterations == n_iterations:
            return runs, progress
        envs, record = self.banks[algo], self._record[algo]
        last_report = time.monotonic()
        if progress.action is None:
            runs, action = self._chosen(algo, runs, runs.env_state,
                                        jnp.int32(start_step + progress.iterations * self.k))
        else:
            action = self._placed(progress.action, runs)
        for i in range(progress.iterations, n_iterations):
            step = start_step + i * self.k
            stepped = envs.step(np.asarray(action).reshape(self.n_runs * self.k, -1))
            outcome = jax.tree.map(lambda x: self._per_run(x, runs), stepped)
            next_obs = outcome.obs
            more = i + 1 < n_iterations
            if more and self.act_ahead:
                runs, next_action = self._chosen(algo, runs, next_obs, jnp.int32(step + self.k))
            runs, stat = record(runs, action, outcome, jnp.int32(step))
            runs = runs.replace(env_state=next_obs)
            if more and not self.act_ahead:
                runs, next_action = self._chosen(algo, runs, next_obs, jnp.int32(step + self.k))
            stats.append(stat)
            if on_steps and time.monotonic() - last_report >= REPORT_EVERY_S:
                on_steps((i + 1) * self.k)
                last_report = time.monotonic()
            if more:
                action = next_action
                if safe_point:
                    done = Progress(i + 1, tuple(stats), action)
                    if safe_point(runs, done):
                        return runs, done
        return runs, Progress(n_iterations, tuple(stats))

    def evaluate(self, algo: str, runs: RunState, start_step: int,
                 on_episode: Callable[[int, int], None] | None = None, stop: Callable[[], bool] | None = None):
        """Each run's deterministic episodes on the host, from the evaluation keys of the chunk that started at
        ``start_step``: (returns [runs, episodes], per-episode metric means). ``on_episode(episodes played,
        episodes)`` is heard after each episode; where ``stop()`` turns true between episodes (or groups of them:
        ``host_workers.episode_groups``), None."""
        trainer = self.trainers[algo]
        tc, cfg, env = trainer.train_config, trainer.learner_config, trainer.env
        actor_params = jax.device_get(runs.learner.actor_params)
        policies = [policy.Policy(cfg.actor, cfg.hidden, env.observation_size, env.action_size,
                                  jax.tree.map(lambda a, r=r: a[r], actor_params)) for r in range(self.n_runs)]
        keys = [(r, key) for r in range(self.n_runs)
                for key in np.asarray(episodes.evaluation_keys(r, tc.eval_episodes, step=start_step))]
        played = self.banks[algo].evaluate(policies, keys, on_episode, stop)
        if played is None:
            return None
        per_run = lambda x: x.reshape(self.n_runs, tc.eval_episodes)  # noqa: E731
        lengths = per_run(played.lengths)
        return per_run(played.returns), {name: per_run(total) / lengths for name, total in played.metric_sums.items()}

    # ----- a chunk of every algorithm's runs ---------------------------------------------------------------------

    def chunk(self, runs: dict, start_step: int, report: Callable[..., None] | None = None,
              progress: dict | None = None, safe: SafePoints | None = None) -> tuple[dict, dict, dict | None]:
        """``eval_every`` steps of every algorithm's runs, then their evaluations: (runs, {algo: completed ChunkLog},
        {algo: this chunk's ChunkLog}), the two logs the same. ``report(steps, episodes_done=0, episodes=0)`` hears
        how far the chunk is: steps per run done in it (the algorithms' mean) and, while evaluating, the episodes
        played of the chunk's evaluation. ``progress`` ({algo: Progress}, a checkpoint's): continue the chunk from
        there. ``safe``: checkpoint the chunk within, and stop it when asked; a stopped chunk returns (runs, {},
        None), checkpointed by ``safe.checkpoint``."""
        tc, n = self.train_config, len(self.trainers)
        iterations = tc.eval_every // tc.envs_per_seed
        n_episodes = n * self.n_runs * tc.eval_episodes
        runs, progress = dict(runs), dict(progress or {})
        steps = lambda: sum(p.iterations for p in progress.values()) * tc.envs_per_seed // n  # noqa: E731
        last_saved = time.monotonic()

        def safe_point(a, run, done: Progress) -> bool:
            nonlocal last_saved
            runs[a], progress[a] = run, done
            stop = safe.stop()
            if stop or time.monotonic() - last_saved >= safe.every_s:
                safe.checkpoint(dict(runs), dict(progress), steps())
                last_saved = time.monotonic()
            return stop

        # Every algorithm trains, then every one is evaluated: once training is done, a stop needs no more than
        # the (replayable) evaluations.
        for i, a in enumerate(self.trainers):
            runs[a], progress[a] = self.train_from(
                a, runs[a], start_step, tc.eval_every, progress.get(a, Progress()),
                report and (lambda done, i=i: report((i * tc.eval_every + done) // n)),
                safe and (lambda run, done, a=a: safe_point(a, run, done)))
            if progress[a].iterations < iterations:
                return runs, {}, None
        logs = {}
        for i, a in enumerate(self.trainers):
            run = runs[a]
            evaluated = None if safe and safe.stop() else self.evaluate(a, run, start_step, report and (
                lambda done, total, i=i: report(tc.eval_every, i * total + done, n_episodes)), safe and safe.stop)
            if evaluated is None:
                safe.checkpoint(runs, progress, steps())
                return runs, {}, None
            logs[a] = chunk_log(np.asarray(run.step), summarise(_stacked(progress[a].stats), axis=1, xp=np),
                                (run.learner.actor_params, run.learner.critic_params), *evaluated, xp=np)
        return runs, logs, logs
