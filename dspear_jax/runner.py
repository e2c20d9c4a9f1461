"""The runners: several algorithms × seeds side by side, advanced one chunk at a time on a mesh of devices.

    from dspear_jax import algorithms, loop, runner, train
    runs = runner.FusedRunner({"dspear": algorithms.get("dspear"), "sac": algorithms.get("sac")},
                              train.TrainConfig(total_steps=50_000, envs_per_seed=10), env, seeds=range(3))
    result = loop.train(runs, checkpoint_dir="runs/mine/checkpoint", progress_fn=print)
    result.logs["dspear"]          # [ChunkLog], in step order, each batched over the 3 seeds

This module owns the runners; ``dspear_jax.loop`` the loop that drives them. A runner holds every algorithm's runs (seeds, and
values of a swept replay setting) on a mesh of devices and advances them one chunk (``eval_every`` environment
steps and its evaluation) at a time:
- ``FusedRunner``: a JAX environment (MJX, or any jittable task) stepped inside one compiled computation per
  chunk, all algorithms' environments and evaluations as one batch (``group.Group``); a chunk's evaluation
  completes ``lag`` chunks later (``lanes.EvalLanes``).
- ``HostSteppedRunner``: environments that run only on the host (robosuite itself) stepped around the same
  compiled learner pieces (``host_loop.HostLoop``); evaluations complete at once (``lag`` 0).
Both have one ``chunk(runs, start_step, on_step, safe)``: (runs, the logs completed by this chunk, this chunk's
logs); a host-stepped chunk can also be checkpointed and stopped within (``safe``, ``host_loop.SafePoints``), and
``host_state`` is what a checkpoint keeps beside the runs (the host envs' states, a chunk's progress). Nothing
here writes files.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from dspear_jax import host_loop, host_workers, learners, multihost, replay
from dspear_jax.group import Group
from dspear_jax.train import TrainConfig, make_train

# Iterations at least between a fused chunk's reports, by platform: each report is a hop to the host, so a CPU's
# short iterations report every few hundred, an accelerator's long MJX iterations every few seconds' worth. What a
# report costs: benchmarks/NOTES.md §13, "Progress reports as blocks of iterations".
MIN_ITERATIONS_PER_REPORT = {"cpu": 200, "accelerator": 20}


def report_interval(iterations: int, platform: str) -> int:
    """Iterations between a fused chunk's reports on ``platform``: the smallest divisor of ``iterations`` (the scan
    runs as blocks of it) of at least ``MIN_ITERATIONS_PER_REPORT``'s; 0 when only the whole chunk would do."""
    least = MIN_ITERATIONS_PER_REPORT.get(platform, MIN_ITERATIONS_PER_REPORT["accelerator"])
    return next((d for d in range(least, iterations) if iterations % d == 0), 0)


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A numeric replay setting swept inside the one computation: every algorithm runs seeds × ``values``."""

    field: str  # a field of replay.ReplayParams
    values: tuple[float, ...]

    def __post_init__(self):
        fields = [f.name for f in dataclasses.fields(replay.ReplayParams)]
        if self.field not in fields or not self.values or len(set(self.values)) != len(self.values):
            raise ValueError(f"Sweep: {self.field}={self.values}: the field must be one of {', '.join(fields)} "
                             "and the values distinct")

    def label(self, algo: str, value: float) -> str:
        return f"{algo}[{self.field}={value:g}]"


class Runner:
    """What both runners share: the runs of every algorithm on a mesh, their seeds, labels and plan.

    Each algorithm's run axis holds, in order, the seeds of every swept value (value-major), then any padding
    runs; ``labels`` maps each label (the algorithm, or ``algo[field=value]``) to (algorithm, first run)."""

    lag = 0  # chunks between a chunk and the completion of its log
    step_reports = True  # whether ``chunk`` calls its ``on_step`` within the chunk

    def __init__(self, learner_configs: Mapping[str, learners.LearnerConfig], train_config: TrainConfig, env,
                 seeds: Sequence[int], *, sweep: Sweep | None = None, devices: Sequence[jax.Device] | None = None,
                 n_runs: int | None = None, host_stepped: bool = False):
        """``n_runs``: runs per algorithm (a checkpoint's; default: seeds × values, padded by subclasses)."""
        self.seeds = tuple(int(s) for s in seeds)
        if not learner_configs or not self.seeds:
            raise ValueError("Runner: give at least one learner config and one seed")
        self.train_config, self.env, self.sweep = train_config, env, sweep
        self.algos = tuple(learner_configs)
        self.trainers = {a: make_train(c, train_config, env, host_stepped=host_stepped)
                         for a, c in learner_configs.items()}
        values = sweep.values if sweep else (None,)
        self.labels = {(sweep.label(a, v) if sweep else a): (a, i * len(self.seeds))
                       for a in self.algos for i, v in enumerate(values)}
        devices = list(devices or jax.devices())
        used = len(self.seeds) * len(values)
        self.n_runs = n_runs or self._runs_for(used, len(devices))
        # Runs are independent, so the run axis is split over a mesh (one device: a 1-device mesh).
        self.mesh = jax.sharding.Mesh(np.array(devices[:math.gcd(self.n_runs, len(devices))]), ("runs",))
        self.run_sharding = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec("runs"))
        run = np.arange(self.n_runs)
        padding = max(self.seeds) + 1 + run - used  # padding runs train on further seeds
        seed_of = np.where(run < used, np.asarray(self.seeds)[run % len(self.seeds)], padding)
        self._keys = self._place(np.asarray(jax.vmap(jax.random.PRNGKey)(jnp.asarray(seed_of))))
        self._sweep_values = (self._place(np.asarray([values[min(r // len(self.seeds), len(values) - 1)]
                                                      for r in run], np.float32)) if sweep else None)

        def init(keys, swept):  # swept: float32[n_runs] values of the swept field, or None
            runs = {}
            for a, t in self.trainers.items():
                r = jax.vmap(t.init)(keys)
                if sweep:  # the swept setting is an array of the replay state: one value per run
                    r = r.replace(buffer=r.buffer.replace(params=r.buffer.params.replace(**{sweep.field: swept})))
                runs[a] = r
            return runs

        self._init = jax.jit(init, out_shardings=self.run_sharding)

    @staticmethod
    def _runs_for(used: int, n_devices: int) -> int:
        return used

    @property
    def n_logged_runs(self) -> int:
        """Runs that are logged: seeds × algorithms × swept values (padding runs excluded)."""
        return len(self.labels) * len(self.seeds)

    def _place(self, array: np.ndarray) -> jax.Array:
        """A host array split along its run axis over the mesh (every process builds it whole, keeps its part)."""
        return jax.make_array_from_callback(array.shape, self.run_sharding, lambda index: array[index])

    def init(self) -> dict:
        """Every algorithm's runs at step 0 ({algo: RunState batched over runs})."""
        return self.restart(self._init(self._keys, self._sweep_values), 0)

    def template(self) -> dict:
        """The shapes of ``init()``'s result (to restore a checkpoint into)."""
        return jax.eval_shape(self._init, self._keys, self._sweep_values)

    def place(self, runs: dict) -> dict:
        """Put restored runs back on the mesh (a checkpoint restores onto the default device)."""
        return jax.device_put(runs, self.run_sharding)

    def restart(self, runs: dict, chunks_done: int, host_state: Any = None) -> dict:
        """Runs about to continue after ``chunks_done`` chunks; ``host_state``: the checkpoint's ``host_state()``
        (None: the fused computation's, or a host-stepped checkpoint written before host states were kept, whose
        envs then start new episodes)."""
        return runs

    def host_state(self, progress: dict | None = None) -> Any:
        """What a checkpoint keeps beside the runs for ``restart`` (picklable; None: nothing): the host envs'
        states, and ``progress``, a chunk's that ``host_loop.SafePoints.checkpoint`` was handed."""
        return None

    def split_logs(self, logs: dict) -> dict:
        """Whole (gathered) per-algorithm logs -> per-label logs of the logged seeds (padding dropped)."""
        n = len(self.seeds)
        return {label: jax.tree.map(lambda x: x[first:first + n], logs[algo])
                for label, (algo, first) in self.labels.items()}

    def plan(self, lower: bool = True, template: dict | None = None) -> dict:
        """What the runner will do and hold, without compiling or running it: iterations, the width of the
        batched env step, replay and state bytes, parameters, devices; with ``lower`` (fused only), the chunk and
        the drain traced and lowered (every shape and function checked) and the seconds that took. ``template``:
        ``self.template()`` if the caller has it (tracing ``init`` takes minutes for MJX on a CPU)."""
        tc = self.train_config
        template = self.template() if template is None else template
        nbytes = lambda tree: sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))  # noqa: E731
        one = {a: jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), r)  # one run of each
               for a, r in template.items()}
        k = tc.envs_per_seed
        lane_envs = self.lag * tc.eval_episodes
        width = len(self.algos) * self.n_runs
        return {
            "algorithms": list(self.algos), "runs_per_algorithm": self.n_runs, "logged_runs": self.n_logged_runs,
            "devices": f"{len(self.mesh.devices)} x {self.mesh.devices.flat[0].device_kind}",
            "chunks": tc.n_chunks, "iterations_per_chunk": tc.eval_every // k,
            "iterations": tc.n_chunks * (tc.eval_every // k),
            "env_batch": {"training": width * k, "evaluation_lanes": width * lane_envs,
                          "total": width * (k + lane_envs)},
            "replay_capacity": tc.buffer_capacity,
            "replay_bytes_per_run": {a: nbytes(r.buffer) for a, r in one.items()},
            "parameters_per_run": {a: sum(x.size for x in jax.tree.leaves(
                (r.learner.actor_params, r.learner.critic_params))) for a, r in one.items()},
            "state_bytes": nbytes(template),
        }

    def chunk(self, runs: dict, start_step: int, on_step: Callable[[StepReport], None] | None = None,
              safe: host_loop.SafePoints | None = None) -> tuple[dict, dict, dict | None]:
        """(runs, the logs completed by this chunk, this chunk's logs), dicts keyed by algorithm, batched over
        runs. A completed log of step 0 is an empty pipeline slot. ``on_step`` hears ``StepReport``s within the
        chunk (on the fused path from a thread of JAX's runtime, possibly after this returns, while the caller
        waits for the chunk's results). ``safe``: host-stepped chunks are checkpointed and stopped within by it
        (a stopped one returns this chunk's logs as None); a fused chunk is one compiled call, never stopped."""
        raise NotImplementedError

    def drain(self, runs: dict) -> tuple[dict, list[dict]]:
        """(runs, [logs]): the evaluations still in flight finished, in step order (after the last chunk)."""
        return runs, []

    def close(self) -> None:
        """Release what the runs ran on (host env worker processes); the next ``restart`` opens it again."""

    def _report(self, on_step, step: int, episodes_done: int = 0, episodes: int = 0) -> None:
        if on_step:
            on_step(StepReport(step=step, total_steps=self.train_config.total_steps, episodes_done=episodes_done,
                               episodes=episodes))


class FusedRunner(Runner):
    """JAX environments stepped inside one compiled computation per chunk (MJX on a GPU, any JAX environment)."""

    def __init__(self, learner_configs, train_config, env, seeds, *, step_reports: bool = True, **options):
        """``step_reports``: compile the reports of a chunk's progress (``chunk``'s ``on_step``) into the computation.
        Off, the computation holds no host callback, so JAX's persistent compilation cache can keep it for the next
        process (it keys a computation by its callbacks, which are new objects in every process: a computation with one
        compiles afresh each time)."""
        super().__init__(learner_configs, train_config, env, seeds, **options)
        self.step_reports = step_reports
        # All algorithms' environments step as one batch; the computation tells the host its step every few
        # iterations (report_interval), unless a chunk is too short to report within.
        every = report_interval(train_config.eval_every // train_config.envs_per_seed,
                                self.mesh.devices.flat[0].platform) if step_reports else 0
        # The compiled computation calls back into the latest chunk's ``on_step`` (a chunk's callbacks can run after
        # ``chunk`` returned: the computation runs asynchronously).
        self._on_step = None
        group = Group(self.trainers, on_steps=(lambda step: self._report(self._on_step, int(step))) if every else None,
                      report_every=every or 1)
        self._chunk = jax.jit(group.chunk, out_shardings=self.run_sharding, donate_argnums=0)
        self._drain = jax.jit(group.drain, out_shardings=self.run_sharding, donate_argnums=0)
        self.lag = next(iter(self.trainers.values())).lanes

    @staticmethod
    def _runs_for(used: int, n_devices: int) -> int:
        # More vmapped runs per device cost little; an idle device costs all of its share.
        return -(-used // n_devices) * n_devices

    def plan(self, lower: bool = True) -> dict:
        template = self.template()
        plan = {"backend": "fused (environment inside the compiled computation)", **super().plan(lower, template)}
        nbytes = lambda tree: sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))  # noqa: E731
        # Device memory: the state (donated, so held once) plus one batched env step's transients, which in MJX
        # are a few times the env state they update (4x is a rough, conservative multiple).
        env_bytes = sum(nbytes(r.env_state) + nbytes(r.evals.env_state) for r in template.values())
        plan["predicted_device_bytes"] = plan["state_bytes"] + 4 * env_bytes
        if lower:
            t0 = time.perf_counter()
            self._chunk.lower(template, jax.ShapeDtypeStruct((), jnp.int32))
            self._drain.lower(template)
            plan["lowered_s"] = round(time.perf_counter() - t0, 1)
        return plan

    def chunk(self, runs, start_step, on_step=None, safe=None):
        self._on_step = on_step
        return self._chunk(runs, jnp.int32(start_step))

    def drain(self, runs):
        runs, logs = self._drain(runs)
        logs = multihost.gather(logs)
        steps = np.asarray(next(iter(logs.values())).step)[0]  # [lanes]; every run's chunks end together
        return runs, [{a: jax.tree.map(lambda x, i=i: x[:, i], log) for a, log in logs.items()}
                      for i in np.argsort(steps) if steps[i] > 0]


class HostSteppedRunner(Runner):
    """Environments made by ``make_env()`` stepped on the host around compiled learner steps (robosuite)."""

    def __init__(self, learner_configs, train_config, make_env: Callable[[], Any], seeds, *, act_ahead=False,
                 workers: int = 0, **options):
        """``act_ahead``: act with the learner one update old so each update overlaps the next host env step.
        ``workers``: processes the host envs are spread over (``host_workers.WorkerPool``; 0 or 1: all in this
        process); with 2 or more, ``make_env`` must be picklable (a module-level function or class, or a
        ``functools.partial`` of one). The envs (and workers) open at ``restart`` and close at ``close``."""
        if not isinstance(workers, int) or workers < 0:
            raise ValueError(f"HostSteppedRunner: workers must be an int >= 0 (0 or 1: in this process), "
                             f"got {workers!r}")
        if workers > 1:
            host_workers.picklable(make_env)  # refused now rather than at the first chunk
        super().__init__(learner_configs, train_config, make_env(), seeds, host_stepped=True, **options)
        self.host = host_loop.HostLoop(self.trainers, self.n_runs, make_env, workers, act_ahead=act_ahead)
        self.restart_seed = self.seeds[0]
        self._progress: dict | None = None  # a checkpoint's chunk in progress, for the next chunk to continue

    def plan(self, lower: bool = True) -> dict:
        return {"backend": "host-stepped (environments on the host)", "workers": self.host.workers,
                **super().plan(lower)}

    def restart(self, runs, chunks_done, host_state=None):
        self.host.open()
        if host_state is not None:  # the same episodes, where they were
            self.host.set_env_states(host_state["envs"])
            self._progress = host_state["chunk"]
            return runs
        self._progress = None
        return self.host.start(runs, jax.random.fold_in(jax.random.PRNGKey(self.restart_seed), chunks_done))

    def host_state(self, progress=None):
        return {"envs": self.host.env_states(), "chunk": jax.device_get(progress)}

    def close(self):
        self.host.close()

    def chunk(self, runs, start_step, on_step=None, safe=None):
        progress, self._progress = self._progress, None
        return self.host.chunk(runs, start_step, report=on_step and (
            lambda steps, *episodes: self._report(on_step, start_step + steps, *episodes)), progress=progress,
            safe=safe)


@dataclasses.dataclass(frozen=True)
class StepReport:
    """What a chunk's ``on_step`` hears: every ``host_loop.REPORT_EVERY_S`` seconds and after each evaluation
    episode on the host path, every ``report_interval(iterations)`` iterations from inside the fused computation."""

    step: int  # environment steps per run done (several host-stepped algorithms: their mean)
    total_steps: int
    episodes_done: int = 0  # host path, evaluating: the chunk's evaluation episodes played so far (all runs)
    episodes: int = 0  # ... and how many it plays (0: not evaluating, or the fused computation's lanes)
