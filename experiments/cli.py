"""The one typed CLI: train algorithms × seeds on a task in one compiled program, log, checkpoint, report.

    python -m experiments.lift --seeds 5                       # D-SPEAR, paper protocol
    python -m experiments.lift --algo dspear,sac,td3,ddpg      # side by side in one program
    python -m experiments.lift --resume runs/lift              # continue a stopped run

``--help`` lists every flag (the fields of ``RunArgs``). Outputs under ``--out``: config.json, metrics.csv,
eval_episodes.csv, timing.csv, TensorBoard events (tb/), checkpoint/, and the report (table.md, curves.png,
stability.png).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from dspear_jax import algorithms, checkpoint, host_loop, multihost, replay, train
from envs.scene import PhysicsConfig
from experiments import logs, report

CHECKPOINT_DIR = "checkpoint"
STOPPED = 3  # exit status of a run stopped, resumable, by --time-budget


class UsageError(ValueError):
    """A bad flag value: reported as one line, exit status 2."""


@dataclasses.dataclass(frozen=True)
class RunArgs:
    """Train algorithms on a task (defaults: the paper's protocol)."""

    env: Literal["Lift", "Door"] = "Lift"
    """Task."""
    algo: str = "dspear"
    """Algorithm, or a comma list run side by side in one program (names: see dspear_jax.algorithms)."""
    seeds: int = 5
    """Seeds per algorithm, vmapped in one program."""
    seed: int = 0
    """Base seed; run i of every algorithm uses seed + i."""
    steps: int = 250_000
    """Environment steps per run."""
    warmup: int = 5_000
    """Uniform-random steps before the first update."""
    envs_per_seed: int = 1
    """K environments per run stepped together, K updates per iteration (UTD 1; same step budget)."""
    eval_every: int = 5_000
    """Steps between deterministic evaluations (one compiled chunk each)."""
    eval_episodes: int = 10
    """Evaluation episodes per evaluation (a batch of parallel envs)."""
    capacity: int = 0
    """Replay slots per run (0 = --steps: no transition is ever overwritten, as in the paper). The program's
    shapes depend on it, not on --steps, so a short run with the capacity of a long one compiles the same
    program (a smoke test that fills the compilation cache)."""
    hidden: str = "256,256"
    """Hidden layer widths of every network (the paper: 256,256; smaller nets make CPU runs faster)."""
    batch_size: int = 256
    """Batch size N of both the critic and the actor batch."""
    replay_sweep: str = ""
    """A numeric replay setting swept inside the one program, e.g. "lambda_min=0.25,0.5,0.75" (fields:
    alpha_critic, beta_actor, lambda_min, eps): every algorithm runs seeds × values as one vmapped program, the
    same seeds for every value, logged as e.g. dspear[lambda_min=0.25]."""
    backend: Literal["auto", "mjx", "robosuite"] = "auto"
    """Simulator for training: mjx (fused into the compiled program), robosuite (stepped on the host around
    compiled learner steps), auto = mjx on a GPU, robosuite on a CPU (MJX compiles for many minutes and steps
    ~6x slower than robosuite there)."""
    physics: str = ""
    """MJX simulation overrides, "field=value,..." of envs.scene.PhysicsConfig (default: robosuite's 2 ms × 25
    substeps with 5 solver / 8 line-search iterations). "timestep=0.0025,substeps=20" passes every parity gate
    and is a little faster; "timestep=0.005,substeps=10" is 2-5x faster (one env, CPU) but fails the contact
    stress gate (benchmarks/NOTES.md §6)."""
    act_ahead: bool = False
    """robosuite backend: act with the learner one update old so each update overlaps the next host env step
    (64 vs 48 env-steps/s with D-SPEAR on 2 cores, benchmarks/NOTES.md §7; a one-update policy lag the paper
    does not have)."""
    out: str | None = None
    """Output directory (default runs/<env>)."""
    resume: str | None = None
    """Continue the run in this directory from its last checkpoint."""
    checkpoint_every: int = 1
    """Chunks between checkpoints (a checkpoint holds the whole replay: large)."""
    progress: bool = True
    """Show a progress bar."""
    time_budget: float = 0.0
    """Minutes of wall-clock for this launch (0 = no limit): the run stops, checkpointed, before a chunk that
    would end past it (judged by the last chunk's time) and exits with status 3; --resume continues it. For
    machines that give commands a time limit."""
    devices: int = 0
    """Devices the runs are split over: the first N (0 = all). Every device holds the same number of runs, so
    the seeds are padded up to a multiple of N with further seeds, trained and dropped (mjx only)."""
    dry_run: bool = False
    """Check every flag, build the program (environments, learners, replay, evaluation lanes), trace and lower
    one chunk and the drain without compiling or running them, print the plan (iterations, env batch width,
    replay and state bytes, parameters, devices, predicted device memory) and exit 0."""
    lower: bool = True
    """With --dry-run: trace and lower the fused program (minutes for MJX on a CPU); --no-lower stops after
    building it."""
    distributed: bool = False
    """Join a multi-process (multi-host) run: every process runs the same command, the runs are split over all
    processes' devices, process 0 writes the outputs (a directory all processes share). The processes find each
    other through JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID, or a cluster JAX detects. mjx only."""

    def algos(self) -> tuple[str, ...]:
        names = tuple(a.strip() for a in self.algo.split(",") if a.strip())
        unknown = [a for a in names if a not in algorithms.names()]
        if not names or unknown:
            raise UsageError(f"unknown --algo {','.join(unknown) or repr(self.algo)}; "
                             f"choose from: {', '.join(algorithms.names())}")
        if len(set(names)) != len(names):
            raise UsageError(f"--algo names an algorithm twice: {self.algo}")
        return names

    def sweep(self) -> tuple[str | None, tuple[float | None, ...]]:
        """(field, values) of --replay-sweep; (None, (None,)) without one."""
        if not self.replay_sweep:
            return None, (None,)
        field, _, text = self.replay_sweep.partition("=")
        fields = [f.name for f in dataclasses.fields(replay.ReplayParams)]
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            values = ()
        if field not in fields or not values:
            raise UsageError(f"--replay-sweep {self.replay_sweep!r}: use FIELD=V1,V2,... with FIELD one of "
                             f"{', '.join(fields)}")
        if len(set(values)) != len(values):
            raise UsageError(f"--replay-sweep {self.replay_sweep!r} names a value twice")
        return field, values

    def learner_config(self, algo: str):
        """The registered config of ``algo`` with this run's network widths and batch size."""
        try:
            hidden = tuple(int(w) for w in self.hidden.split(","))
            config = algorithms.get(algo)
            return dataclasses.replace(config, hidden=hidden,
                                       replay=dataclasses.replace(config.replay, batch_size=self.batch_size))
        except ValueError as err:
            raise UsageError(f"--hidden {self.hidden!r} / --batch-size {self.batch_size}: {err}") from None

    def validate(self) -> None:
        field, values = self.sweep()
        for algo in self.algos():
            config = self.learner_config(algo)
            for value in values if field else ():
                try:  # the replay config checks each value's range
                    dataclasses.replace(config.replay, **{field: value})
                except ValueError as err:
                    raise UsageError(f"--replay-sweep {self.replay_sweep!r}: {err}") from None
        if self.devices < 0 or self.devices > len(jax.devices()):
            raise UsageError(f"--devices {self.devices}: this machine has {len(jax.devices())} (0 = all)")
        if self.devices and self.distributed:
            raise UsageError("--devices with --distributed: a multi-process run uses every process's devices")
        if self.time_budget < 0:
            raise UsageError(f"--time-budget must be >= 0 minutes, got {self.time_budget}")
        if self.capacity < 0:
            raise UsageError(f"--capacity must be >= 0 (0 = --steps), got {self.capacity}")
        for name in ("seeds", "steps", "envs_per_seed", "eval_every", "eval_episodes", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise UsageError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        try:
            self.train_config()
        except ValueError as err:
            raise UsageError(str(err)) from None
        if self.physics:
            if self.resolved_backend() != "mjx":
                raise UsageError("--physics sets the MJX simulation; the robosuite backend uses robosuite's own")
            try:
                PhysicsConfig.parse(self.physics)
            except ValueError as err:
                raise UsageError(f"--physics {self.physics!r}: {err}") from None
        if self.act_ahead and self.resolved_backend() == "mjx":
            raise UsageError("--act-ahead applies to the robosuite backend (host-stepped envs) only")
        if self.distributed and self.resolved_backend() != "mjx":
            raise UsageError("--distributed needs --backend mjx: host-stepped envs run in one process")
        if self.warmup < self.batch_size:
            raise UsageError(f"--warmup ({self.warmup}) must be at least --batch-size ({self.batch_size})")

    def resumed(self) -> "RunArgs":
        """With ``--resume DIR``: the run's saved flags, except this launch's progress bar, time budget, devices and
        processes."""
        if not self.resume:
            return self
        if not checkpoint.exists(os.path.join(self.resume, CHECKPOINT_DIR)):
            raise UsageError(f"--resume {self.resume}: no checkpoint there "
                             f"({os.path.join(self.resume, CHECKPOINT_DIR)})")
        with open(os.path.join(self.resume, "config.json")) as f:
            saved = json.load(f)["args"]
        return dataclasses.replace(RunArgs(**saved), resume=self.resume, progress=self.progress,
                                   time_budget=self.time_budget, devices=self.devices, distributed=self.distributed,
                                   dry_run=self.dry_run, lower=self.lower)

    def train_config(self) -> train.TrainConfig:
        return train.TrainConfig(total_steps=self.steps, warmup_steps=self.warmup, envs_per_seed=self.envs_per_seed,
                                 eval_every=self.eval_every, eval_episodes=self.eval_episodes,
                                 capacity=self.capacity or None)

    def resolved_backend(self) -> str:
        if self.backend != "auto":
            return self.backend
        return "mjx" if jax.default_backend() == "gpu" else "robosuite"

    def out_dir(self) -> str:
        return self.resume or self.out or os.path.join("runs", self.env.lower())


def make_env(name: str, backend: str, physics: str = ""):
    import envs

    if backend == "mjx":
        return envs.make(name, backend=backend, physics=PhysicsConfig.parse(physics))
    return envs.make(name, backend=backend)


class Program:
    """All algorithms' vmapped runs: one jitted program per chunk (MJX), or host-stepped envs around jitted
    learner steps (robosuite, ``dspear_jax.host_loop``).

    Each algorithm's run axis holds, in order, the seeds of every --replay-sweep value (value-major), then any
    padding runs; ``groups`` names the slice of each (algorithm, value)."""

    def __init__(self, args: RunArgs, n_runs: int | None = None):
        """``n_runs``: runs per algorithm (a resumed run's, from its checkpoint); default from seeds and devices."""
        self.args = args
        self.algos = args.algos()
        tc = args.train_config()
        backend = args.resolved_backend()
        self.host = backend != "mjx"
        env = make_env(args.env, backend, args.physics)
        self.trainers = {a: train.make_train(args.learner_config(a), tc, env, host_stepped=self.host)
                         for a in self.algos}
        field, values = args.sweep()
        # label -> (algorithm, first run): the runs [first, first + seeds) of that algorithm.
        self.groups = {(f"{a}[{field}={v:g}]" if field else a): (a, i * args.seeds)
                       for a in self.algos for i, v in enumerate(values)}
        # Runs are independent, so the run axis is split over a mesh of all devices, every process's (one
        # device: the same program on a 1-device mesh). Each device holds as many runs: the fused program pads
        # the runs to a multiple of the device count (more vmapped runs per device cost little; idle devices
        # cost all of theirs); host-stepped runs, which pay for every extra run on the host, take the most
        # devices that divide the runs instead.
        devices = jax.devices()[:args.devices or None]
        used = args.seeds * len(values)
        if n_runs is None:
            n_runs = used if self.host else -(-used // len(devices)) * len(devices)
        self.n_runs = n_runs
        if self.host:
            self.runners = {a: host_loop.HostRunner(t, lambda: make_env(args.env, backend), n_runs,
                                                    act_ahead=args.act_ahead)
                            for a, t in self.trainers.items()}
        self.mesh = jax.sharding.Mesh(np.array(devices[:math.gcd(n_runs, len(devices))]), ("runs",))
        self.run_sharding = jax.sharding.NamedSharding(self.mesh, jax.sharding.PartitionSpec("runs"))
        run = np.arange(n_runs)
        seeds = args.seed + np.where(run < used, run % args.seeds, run)  # every value trains the same seeds
        self._keys = self._place(np.asarray(jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds))))
        sweep = (self._place(np.asarray([values[min(r // args.seeds, len(values) - 1)] for r in run], np.float32))
                 if field else None)

        def init(keys, sweep):  # sweep: float32[n_runs] values of the swept field, or None
            runs = {}
            for a, t in self.trainers.items():
                r = jax.vmap(t.init)(keys)
                if field:  # the swept setting is an array of the replay state: one value per run
                    r = r.replace(buffer=r.buffer.replace(params=r.buffer.params.replace(**{field: sweep})))
                runs[a] = r
            return runs

        self._init = jax.jit(init, out_shardings=self.run_sharding)
        self._sweep = sweep
        # All algorithms' environments step as one batch (train.Group): on a GPU that costs about one
        # algorithm's step, where one algorithm after another cost each of theirs.
        group = train.Group(self.trainers)
        self._chunk = jax.jit(group.chunk, out_shardings=self.run_sharding, donate_argnums=0)
        self._drain = jax.jit(group.drain, out_shardings=self.run_sharding, donate_argnums=0)
        # Chunks whose log is still waiting for its pipelined evaluation (train.EvalLanes) after a chunk.
        self.lag = 0 if self.host else next(iter(self.trainers.values())).lanes

    @property
    def n_logged_runs(self) -> int:
        """Runs that are logged: seeds × algorithms × swept values (padding runs excluded)."""
        return len(self.groups) * self.args.seeds

    @classmethod
    def restoring(cls, args: RunArgs, ckpt_dir: str) -> "Program":
        """The program of the checkpoint in ``ckpt_dir``: its run count, whatever this machine's device count."""
        return cls(args, checkpoint.read_host(ckpt_dir).get("runs", args.seeds))

    def plan(self, lower: bool = True) -> dict:
        """What this program will do and hold, without compiling or running it (``--dry-run``): iterations,
        the width of the batched env step, replay/state bytes, parameters, devices; with ``lower``, the chunk and
        the drain traced and lowered (every shape and every function checked) and the seconds that took."""
        tc = self.args.train_config()
        template = self.template()
        nbytes = lambda tree: sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))  # noqa: E731
        one = {a: jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), r)  # one run of each
               for a, r in template.items()}
        n_algos, k = len(self.algos), tc.envs_per_seed
        lane_envs = 0 if self.host else self.lag * tc.eval_episodes
        plan = {
            "backend": "robosuite (host-stepped)" if self.host else "mjx (fused)",
            "algorithms": list(self.algos), "runs_per_algorithm": self.n_runs, "logged_runs": self.n_logged_runs,
            "devices": f"{len(self.mesh.devices)} x {jax.devices()[0].device_kind}",
            "chunks": tc.n_chunks, "iterations_per_chunk": tc.eval_every // k,
            "iterations": tc.n_chunks * (tc.eval_every // k),
            "env_batch": {"training": n_algos * self.n_runs * k, "evaluation_lanes": n_algos * self.n_runs * lane_envs,
                          "total": n_algos * self.n_runs * (k + lane_envs)},
            "replay_capacity": tc.buffer_capacity,
            "replay_bytes_per_run": {a: nbytes(r.buffer) for a, r in one.items()},
            "parameters_per_run": {a: sum(x.size for x in jax.tree.leaves(
                (r.learner.actor_params, r.learner.critic_params))) for a, r in one.items()},
            "state_bytes": nbytes(template),
        }
        if not self.host:
            # Device memory: the state (donated, so held once) plus one batched env step's transients, which in
            # MJX are a few times the env state they update (4x is a rough, conservative multiple).
            env_bytes = sum(nbytes(r.env_state) + nbytes(r.evals.env_state) for r in template.values())
            plan["predicted_device_bytes"] = plan["state_bytes"] + 4 * env_bytes
        if lower and not self.host:
            t0 = time.perf_counter()
            self._chunk.lower(template, jax.ShapeDtypeStruct((), jnp.int32))
            self._drain.lower(template)
            plan["lowered_s"] = round(time.perf_counter() - t0, 1)
        return plan

    def _place(self, array: np.ndarray) -> jax.Array:
        """A host array split along its run axis over the mesh (every process builds it whole, keeps its part)."""
        return jax.make_array_from_callback(array.shape, self.run_sharding, lambda index: array[index])

    def split_logs(self, logs: dict) -> dict:
        """Whole (gathered) per-algorithm logs -> per-label logs of ``seeds`` runs each (padding dropped)."""
        seeds = self.args.seeds
        return {label: jax.tree.map(lambda x: x[first:first + seeds], logs[algo])
                for label, (algo, first) in self.groups.items()}

    def init(self):
        return self.start_host_envs(self._init(self._keys, self._sweep), 0)

    def place(self, runs):
        """Put restored runs back on the mesh (a checkpoint restores onto the default device)."""
        return jax.device_put(runs, self.run_sharding)

    def start_host_envs(self, runs, chunks_done: int):
        """Host envs start (or, on resume, restart) their episodes; the fused program keeps its env state."""
        if not self.host:
            return runs
        key = jax.random.fold_in(jax.random.PRNGKey(self.args.seed), chunks_done)
        return {a: r.start(runs[a].replace(episode_return=jnp.zeros_like(runs[a].episode_return)), key)
                for a, r in self.runners.items()}

    def template(self):
        return jax.eval_shape(self._init, self._keys, self._sweep)

    def chunk(self, runs, start_step: int):
        """(runs, completed logs, this chunk's logs), dicts keyed by algorithm. The fused program completes the
        log of the chunk ``lag`` chunks earlier (its evaluation ran during the chunks since; step 0: none yet);
        this chunk's log lacks its evaluation. Host-stepped envs evaluate at once: both are this chunk's."""
        if not self.host:
            return self._chunk(runs, jnp.int32(start_step))
        out = {a: r.chunk(runs[a], start_step) for a, r in self.runners.items()}
        logs = {a: log for a, (_, log) in out.items()}
        return {a: r for a, (r, _) in out.items()}, logs, logs

    def drain(self, runs):
        """(runs, [logs]): the evaluations still in flight finished, their logs in step order (after the last
        chunk)."""
        if self.host:
            return runs, []
        runs, logs = self._drain(runs)
        logs = multihost.gather(logs)
        steps = np.asarray(next(iter(logs.values())).step)[0]  # [lanes]; every run's chunks end together
        return runs, [{a: jax.tree.map(lambda x, i=i: x[:, i], log) for a, log in logs.items()}
                      for i in np.argsort(steps) if steps[i] > 0]


def finished(run_dir: str) -> bool:
    """Whether the run in ``run_dir`` has checkpointed all its steps."""
    with open(os.path.join(run_dir, "config.json")) as f:
        saved = json.load(f)["args"]
    chunks_done = checkpoint.read_host(os.path.join(run_dir, CHECKPOINT_DIR))["chunks_done"]
    return chunks_done * saved["eval_every"] >= saved["steps"]


def check_finite(algo: str, log, seed0: int) -> None:
    """Stop with a clear message if any run's parameters or losses went non-finite."""
    quantities = {"parameters": ~np.asarray(log.finite)}
    for name in ("critic_loss", "actor_loss", "q_mean"):
        quantities[name] = ~np.isfinite(np.asarray(log.metrics[name]))
    for name, bad in quantities.items():
        if bad.any():
            seed = seed0 + int(np.argmax(bad))
            raise FloatingPointError(f"{algo} seed {seed}: non-finite {name} by step {int(np.asarray(log.step)[0])}; "
                                     "the last good checkpoint is kept")


def run(args: RunArgs) -> tuple[str, int]:
    """Train, log and report; returns the output directory and the steps per run done so far (fewer than
    ``--steps`` where ``--time-budget`` stopped the run)."""
    out = args.out_dir()
    ckpt_dir = os.path.join(out, CHECKPOINT_DIR)
    writer_process = multihost.is_writer()
    if writer_process:
        os.makedirs(out, exist_ok=True)
    multihost.barrier("output-directory")
    tc = args.train_config()
    program = Program.restoring(args, ckpt_dir) if args.resume else Program(args)

    if args.resume:
        runs, host = checkpoint.restore(ckpt_dir, program.template())
        done_chunks = host["chunks_done"]
        runs = program.start_host_envs(program.place(runs), done_chunks)
    else:
        runs, done_chunks = program.init(), 0
        if writer_process:
            with open(os.path.join(out, "config.json"), "w") as f:
                json.dump({"args": dataclasses.asdict(args), "train": dataclasses.asdict(tc),
                           "algorithms": {a: repr(args.learner_config(a)) for a in program.algos},
                           "backend": args.resolved_backend(), "device": str(jax.devices()[0]),
                           "devices": len(program.mesh.devices), "processes": jax.process_count(),
                           "jax": jax.__version__}, f, indent=2)
    # Logs run behind the chunks by program.lag (the pipelined evaluation); a finished run has drained them all.
    logged_chunks = done_chunks if done_chunks == tc.n_chunks else max(done_chunks - program.lag, 0)
    writer = (logs.RunLogger(out, truncate_after_step=logged_chunks * tc.eval_every,
                             timing_after_step=done_chunks * tc.eval_every) if writer_process else None)
    bar = logs.Progress(total=tc.total_steps, initial=done_chunks * tc.eval_every,
                        enabled=args.progress and writer_process, lines=writer_process)
    deadline = time.monotonic() + 60 * args.time_budget if args.time_budget else math.inf
    chunk_s, chunks_done, saved_chunks = 0.0, done_chunks, done_chunks
    try:
        for c in range(done_chunks, tc.n_chunks):
            # Every process stops at the same chunk: process 0's clock decides.
            if c > done_chunks and multihost.agree(time.monotonic() + chunk_s > deadline):
                break
            t0 = time.perf_counter()
            runs, completed, current = program.chunk(runs, c * tc.eval_every)
            for algo, log in program.split_logs(multihost.gather(current)).items():
                check_finite(algo, log, args.seed)  # now, before this chunk's parameters are checkpointed
            completed = [multihost.gather(completed)]
            if c + 1 == tc.n_chunks:  # the last chunk: finish the evaluations still in flight
                runs, drained = program.drain(runs)
                completed += drained
            evaluated = {}
            for chunk_logs in completed:
                if int(np.asarray(next(iter(chunk_logs.values())).step)[0]) == 0:
                    continue  # the pipeline is still filling
                for algo, log in program.split_logs(chunk_logs).items():
                    if writer:
                        writer.write(algo, args.seed, log)
                    evaluated[algo] = float(np.mean(log.eval_returns))
            chunk_s = time.perf_counter() - t0
            if writer:
                writer.write_timing((c + 1) * tc.eval_every, chunk_s, tc.eval_every * program.n_logged_runs)
            bar.update(tc.eval_every, chunk_s, evaluated)
            chunks_done = c + 1
            if chunks_done % args.checkpoint_every == 0 or chunks_done == tc.n_chunks:
                checkpoint.save(ckpt_dir, runs, {"chunks_done": chunks_done, "runs": program.n_runs})
                saved_chunks = chunks_done
        if saved_chunks < chunks_done:  # stopped by the time budget between checkpoints
            checkpoint.save(ckpt_dir, runs, {"chunks_done": chunks_done, "runs": program.n_runs})
    finally:
        if writer:
            writer.close()
        bar.close()
    if writer_process:
        report.write_report(out)
    return out, chunks_done * tc.eval_every


def print_plan(program: Program, args: RunArgs) -> None:
    """``--dry-run``'s report: the plan, one line per quantity, bytes in MiB/GiB."""
    def size(n):
        return f"{n / 2**30:.2f} GiB" if n >= 2**30 else f"{n / 2**20:.1f} MiB"

    plan = program.plan(lower=args.lower)
    print(f"dry run of {args.env} into {args.out_dir()}{' (resumed)' if args.resume else ''}: nothing was compiled "
          "or run")
    for name, value in plan.items():
        if name.endswith("bytes") or name.endswith("bytes_per_run"):
            value = ({a: size(v) for a, v in value.items()} if isinstance(value, dict) else size(value))
        print(f"  {name.replace('_', ' ')}: {value}")


def main(argv=None, env: str | None = None) -> int:
    """Entry point: parse flags (``env`` fixes the task for experiments.lift/door), run, exit status."""
    defaults = RunArgs(env=env) if env else RunArgs()
    try:
        args = tyro.cli(RunArgs, args=argv, default=defaults, description=__doc__)
        if args.distributed:
            multihost.initialize()  # before anything asks JAX for its devices
        args = args.resumed()
        if env and args.env != env:
            raise UsageError(f"this entry point trains {env}; use python -m experiments.{args.env.lower()}")
        args.validate()
        if args.dry_run:
            print_plan(Program.restoring(args, os.path.join(args.resume, CHECKPOINT_DIR)) if args.resume
                       else Program(args), args)
            return 0
        out, steps_done = run(args)
    except (UsageError, FloatingPointError, FileNotFoundError, multihost.JoinError, checkpoint.LayoutError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2 if isinstance(err, UsageError) else 1
    if steps_done < args.steps:
        print(f"stopped by --time-budget at step {steps_done:,} of {args.steps:,} (checkpointed); continue with "
              f"python -m experiments.{args.env.lower()} --resume {out}", file=sys.stderr)
        return STOPPED
    print(f"wrote {out}")
    return 0
