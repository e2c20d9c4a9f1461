"""The one typed CLI: train algorithms × seeds on a task in one compiled program, log, checkpoint, report.

    python -m experiments.lift --seeds 5                       # D-SPEAR, paper protocol
    python -m experiments.lift --algo dspear,sac,td3,ddpg      # side by side in one program
    python -m experiments.lift --resume runs/lift              # continue a stopped run
    python -m experiments.lift --seeds 1 --steps 2000 --warmup 1000 --eval-every 1000 --eval-episodes 2 --out runs/smoke
                                                               # a smoke: every output in a minute or two

Run time, approximately: the smoke 1.5 minutes on a 2-core CPU (most of it building robosuite and compiling); the
main job (--seeds 5, 250,000 steps) about 6 h of training on a quiet 2-core CPU (robosuite, 2 workers) plus its
evaluations, and 3-8 h of one H100 or H200 (MJX; one env per seed steps one control step after another, see
docs/results.md). Each launch first prints where its outputs go, the backend and why, and then an ETA from the
chunks measured.

Ctrl-C (SIGINT) or SIGTERM stops a run cleanly within seconds: checkpointed where it is (host-stepped backends:
mid-chunk, continued exactly; mjx: after the chunk in flight), the report written, one line saying how to go on,
exit status 130 (143 for SIGTERM). A second Ctrl-C kills it at once (the last complete checkpoint is kept).

``--help`` lists every flag (the fields of ``RunArgs``). Outputs under ``--out``: config.json, metrics.csv,
eval_episodes.csv, timing.csv, TensorBoard events (tb/), checkpoint/, policies/ (each algorithm and seed's actor,
``dspear_jax.policy.load``), and the report (table.md, curves.png, stability.png).
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import re
import signal
import sys
from typing import Annotated, Literal

import jax
import tyro

import envs
from dspear_jax import algorithms, checkpoint, host_workers, loop, multihost, replay, runner, train
from envs.scene import PhysicsConfig
from experiments import logs, report, rundir
from experiments.tasks import make_env, native_factory  # the envs (tests stand the pendulum in for make_env)

STOPPED = 3  # exit status of a run stopped, resumable, by --time-budget
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)  # stop a run cleanly; its exit status is then 128 + the signal


class UsageError(ValueError):
    """A bad flag value: reported as one line, exit status 2."""


# Hyperparameter flags: fields of learners.LearnerConfig and of replay.ReplayConfig, set on every algorithm.
LEARNER_FLAGS = ("actor_lr", "critic_lr", "alpha_lr", "gamma", "tau", "target_entropy", "exploration_noise",
                 "huber_delta")
REPLAY_FLAGS = ("alpha_critic", "beta_actor", "lambda_min")
# Config fields -> the flags that set them, so that a config's error names what the user typed.
CONFIG_FLAGS = {"total_steps": "steps", "warmup_steps": "warmup",
                **{name: name for name in ("envs_per_seed", "eval_every", "eval_episodes", "capacity", "hidden",
                                           "batch_size") + LEARNER_FLAGS + REPLAY_FLAGS}}


def in_flags(err: ValueError) -> str:
    """A config's ValueError in the flags' words: "TrainConfig: total_steps (2000) must be a multiple of eval_every
    (5000)" -> "--steps 2000 must be a multiple of --eval-every 5000"."""
    def flag(match):
        return f"--{CONFIG_FLAGS[match[1]].replace('_', '-')}" + (f" {match[2]}" if match[2] else "")

    return re.sub(rf"\b({'|'.join(CONFIG_FLAGS)})\b(?: \(([^()]*)\))?", flag, re.sub(r"^\w+Config: ", "", str(err)))


def task_name(text: str, flag: str = "--env") -> str:
    """The task ``text`` names, in any case (``--env lift``: the module is experiments.lift)."""
    names = {name.lower(): name for name in envs.NAMES}
    if str(text).lower() not in names:
        raise UsageError(f"unknown {flag} {text!r}; choose from {', '.join(envs.NAMES)} (any case)")
    return names[str(text).lower()]


def algorithm_default(name: str) -> str:
    """``--help``'s default of hyperparameter flag ``name``: what an unset flag leaves, read from every registered
    algorithm (one value for all of them, or each algorithm's)."""
    algos: dict[str, list[str]] = {}
    for algo in algorithms.names():
        config = algorithms.get(algo)
        value = getattr(config.replay if name in REPLAY_FLAGS else config, name)
        algos.setdefault("−dim(A)" if value is None else f"{value:g}", []).append(algo)
    if len(algos) == 1:
        return f"(default: {next(iter(algos))}, every algorithm)"
    each = [f"{value} {', '.join(names)}" for value, names in algos.items()]
    return f"(default: {'; '.join(each)})"


def hyperparameter(name: str):
    """tyro's settings of hyperparameter flag ``name``: its metavar, and each algorithm's default in ``--help``."""
    return tyro.conf.arg(metavar="FLOAT", help_behavior_hint=algorithm_default(name))


@dataclasses.dataclass(frozen=True)
class RunArgs:
    """Train algorithms on a task (defaults: the paper's protocol)."""

    env: Annotated[str, tyro.conf.arg(metavar="{Lift,Door}")] = "Lift"
    """Task (any case: --env lift)."""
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
    # The hyperparameters: unset, each algorithm keeps its own value (the paper's), which --help shows.
    actor_lr: Annotated[float | None, hyperparameter("actor_lr")] = None
    """Adam learning rate of the actor."""
    critic_lr: Annotated[float | None, hyperparameter("critic_lr")] = None
    """Adam learning rate of the critics."""
    alpha_lr: Annotated[float | None, hyperparameter("alpha_lr")] = None
    """Adam learning rate of the SAC temperature α (tanh-Gaussian actors only: D-SPEAR, SAC, the ablations)."""
    gamma: Annotated[float | None, hyperparameter("gamma")] = None
    """Discount γ."""
    tau: Annotated[float | None, hyperparameter("tau")] = None
    """Polyak rate of the target networks."""
    target_entropy: Annotated[float | None, hyperparameter("target_entropy")] = None
    """Temperature target of SAC and D-SPEAR (−dim(A) is −4 on Lift and Door)."""
    exploration_noise: Annotated[float | None, hyperparameter("exploration_noise")] = None
    """Std of TD3's and DDPG's Gaussian exploration noise (deterministic actors only)."""
    huber_delta: Annotated[float | None, hyperparameter("huber_delta")] = None
    """δ of the Huber critic loss (D-SPEAR and its ablations but mse)."""
    alpha_critic: Annotated[float | None, hyperparameter("alpha_critic")] = None
    """α_c of the critic stream, P(i) ∝ |δ_i|^α_c (D-SPEAR's priority critic stream)."""
    beta_actor: Annotated[float | None, hyperparameter("beta_actor")] = None
    """β_a of the actor stream, P(i) ∝ (|δ_i| + ε)^−β_a (D-SPEAR's inverse-priority actor stream)."""
    lambda_min: Annotated[float | None, hyperparameter("lambda_min")] = None
    """Floor of the adaptive anchor ratio λ (D-SPEAR and its ablations with an anchor)."""
    replay_sweep: str = ""
    """A numeric replay setting swept inside the one program, e.g. "lambda_min=0.25,0.5,0.75" (fields:
    alpha_critic, beta_actor, lambda_min, eps): every algorithm runs seeds × values as one vmapped program, the
    same seeds for every value, logged as e.g. dspear[lambda_min=0.25]."""
    backend: Literal["auto", "mjx", "robosuite", "mujoco"] = "auto"
    """Simulator for training: mjx (fused into the compiled program), robosuite (robosuite itself, stepped on the
    host around compiled learner steps), mujoco (the MJX scene in MuJoCo's C engine, a batch of envs stepped on the
    host: 9-14x robosuite per core at 100-1,000 envs, 1.2-1.4x at one). auto = mjx on a GPU; on a CPU robosuite
    for one env per seed (the reference simulator, and nearly as fast there) and mujoco for more (MJX compiles for
    many minutes and steps several times slower than robosuite on a CPU; a robosuite env holds ~400 MB). docs/design.md,
    "Native MuJoCo backend"."""
    physics: str = ""
    """Simulation overrides of the MJX scene (mjx and mujoco), "field=value,..." of envs.scene.PhysicsConfig (default: robosuite's 2 ms × 25
    substeps with 5 solver / 8 line-search iterations). "timestep=0.0025,substeps=20" passes every parity gate
    and is a little faster; "timestep=0.005,substeps=10" is 2-5x faster (one env, CPU) but fails the contact
    stress gate (benchmarks/NOTES.md §6)."""
    act_ahead: bool = False
    """robosuite backend: act with the learner one update old so each update overlaps the next host env step
    (64 vs 48 env-steps/s with D-SPEAR on 2 cores, benchmarks/NOTES.md §7; a one-update policy lag the paper
    does not have)."""
    workers: Annotated[int | None, tyro.conf.arg(
        metavar="INT", help_behavior_hint="(default: one per core, at most one per training env)")] = None
    """robosuite backend: processes the envs are stepped in, in parallel (each owns a fixed slice of the training
    envs; evaluation episodes go to whichever is free); 0 or 1: all in this process. Any count gives the same
    numbers (the default's measurements: benchmarks/NOTES.md §15)."""
    out: Annotated[str | None, tyro.conf.arg(metavar="DIR", help_behavior_hint="(default: runs/<env>)")] = None
    """Output directory. A folder that already holds a run is refused unless --resume or --overwrite (one where a
    launch stopped before it trained a step is taken over)."""
    overwrite: bool = False
    """Start afresh in an --out that already holds a run, deleting that run's outputs (config, CSVs, TensorBoard
    events, checkpoint, report); other files there are kept."""
    resume: Annotated[str | None, tyro.conf.arg(metavar="DIR", help_behavior_hint="(default: a new run)")] = None
    """Continue the run in this directory from its last checkpoint, with its saved flags. This launch may change
    --steps (a longer run: more chunks; the replay keeps its slots), and the flags of this launch only (progress,
    time budget, checkpoint interval, devices, processes, dry run); any other flag that differs is refused."""
    checkpoint_every: int = 1
    """Chunks between checkpoints (a checkpoint holds the whole replay: large)."""
    checkpoint_minutes: float = 2.0
    """Host-stepped backends (robosuite, mujoco): also checkpoint every this many minutes of wall-clock within a
    chunk, so a long chunk on a slow machine is resumable from within it, exactly (0 = at chunk ends only)."""
    progress: bool = True
    """Show a progress bar."""
    time_budget: float = 0.0
    """Minutes of wall-clock for this launch (0 = no limit): the run stops, checkpointed, before a chunk that
    would end past it (judged by the last chunk's time) and exits with status 3; --resume continues it. For
    machines that give commands a time limit."""
    drain_on_stop: bool = False
    """When --time-budget stops the run, first finish the evaluations still in flight (MJX evaluates each chunk
    while the next chunks train), so every chunk run so far is logged: for a machine whose checkpoint is lost when
    it goes. It takes one evaluation's time (500 steps of the evaluation envs) past the budget."""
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

    def __post_init__(self):
        if str(self.env).lower() in map(str.lower, envs.NAMES):  # frozen: the canonical name, however typed
            object.__setattr__(self, "env", task_name(self.env))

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
        """The registered config of ``algo`` with this run's network widths, batch size and every hyperparameter
        flag that was set (an unset one keeps the algorithm's value)."""
        learner = {name: getattr(self, name) for name in LEARNER_FLAGS if getattr(self, name) is not None}
        buffer = {name: getattr(self, name) for name in REPLAY_FLAGS if getattr(self, name) is not None}
        try:
            hidden = tuple(int(w) for w in self.hidden.split(","))
            config = algorithms.get(algo)
            return dataclasses.replace(config, hidden=hidden, **learner, replay=dataclasses.replace(
                config.replay, batch_size=self.batch_size, **buffer))
        except ValueError as err:
            said = in_flags(err)
            if said.startswith("--"):  # the config named the flag
                raise UsageError(f"{said} (--algo {algo})") from None
            given = ", ".join(f"--{n.replace('_', '-')} {v}" for n, v in {**learner, **buffer}.items())
            raise UsageError(f"--hidden {self.hidden!r} / --batch-size {self.batch_size}"
                             f"{' / ' + given if given else ''}: {said}") from None

    def validate(self) -> None:
        task_name(self.env)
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
        if self.checkpoint_minutes < 0:
            raise UsageError(f"--checkpoint-minutes must be >= 0 (0 = at chunk ends only), got "
                             f"{self.checkpoint_minutes}")
        if self.capacity < 0:
            raise UsageError(f"--capacity must be >= 0 (0 = --steps), got {self.capacity}")
        for name in ("seeds", "steps", "envs_per_seed", "eval_every", "eval_episodes", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise UsageError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        try:
            self.train_config()
        except ValueError as err:
            raise UsageError(in_flags(err)) from None
        if self.physics:
            if self.resolved_backend() == "robosuite":
                raise UsageError("--physics sets the MJX scene's simulation (mjx, mujoco); the robosuite backend uses "
                                 "robosuite's own")
            try:
                PhysicsConfig.parse(self.physics)
            except ValueError as err:
                raise UsageError(f"--physics {self.physics!r}: {err}") from None
        if self.act_ahead and self.resolved_backend() == "mjx":
            raise UsageError("--act-ahead applies to the host-stepped backends (robosuite, mujoco) only")
        if self.workers is not None and self.workers < 0:
            raise UsageError(f"--workers must be >= 0 (0 or 1: every env in this process), got {self.workers}")
        if self.workers is not None and self.resolved_backend() == "mjx":
            raise UsageError("--workers applies to the host-stepped backends (robosuite, mujoco) only; MJX steps "
                             "inside the compiled program")
        if self.distributed and self.resolved_backend() != "mjx":
            raise UsageError("--distributed needs --backend mjx: host-stepped envs run in one process")
        if self.warmup < self.batch_size:
            raise UsageError(f"--warmup ({self.warmup}) must be at least --batch-size ({self.batch_size})")
        out = self.out_dir()
        folder = out
        while folder and not os.path.exists(folder):  # the nearest part of the path that exists
            folder = os.path.dirname(folder)
        if folder and not os.path.isdir(folder):
            flag = "--resume" if self.resume else "--out"
            raise UsageError(f"{flag} {out}: {folder} is a file, not a folder; name a folder (new, or holding a run)")

    def train_config(self) -> train.TrainConfig:
        return train.TrainConfig(total_steps=self.steps, warmup_steps=self.warmup, envs_per_seed=self.envs_per_seed,
                                 eval_every=self.eval_every, eval_episodes=self.eval_episodes,
                                 capacity=self.capacity or None)

    def backend_choice(self) -> tuple[str, str]:
        """(the backend that trains, why): --backend's, or what auto chose on this machine and why."""
        if self.backend != "auto":
            return self.backend, f"--backend {self.backend}"
        if jax.default_backend() == "gpu":
            return "mjx", "auto on a GPU: the envs step inside the compiled program"
        if self.envs_per_seed == 1:
            return "robosuite", ("auto on a CPU with one env per seed: robosuite itself, the reference simulator, "
                                 "on the host")
        return "mujoco", (f"auto on a CPU with {self.envs_per_seed} envs per seed: the MJX scene in C MuJoCo, each "
                          "group's envs as one batch")

    def resolved_backend(self) -> str:
        return self.backend_choice()[0]

    def resolved_workers(self) -> int:
        """--workers, or its default: one per core, at most one per training env (a worker with none only
        evaluates)."""
        if self.workers is not None:
            return self.workers
        _, values = self.sweep()
        return min(os.cpu_count() or 1, len(self.algos()) * self.seeds * len(values) * self.envs_per_seed)

    def out_dir(self) -> str:
        return self.resume or self.out or os.path.join("runs", self.env.lower())


def build_runner(args: RunArgs, n_runs: int | None = None) -> runner.Runner:
    """The library runner of ``args``: fused (MJX) or host-stepped (robosuite, mujoco). ``n_runs``: runs per algorithm
    (a checkpoint's, whatever this machine's device count; default from seeds and devices)."""
    backend = args.resolved_backend()
    configs = {a: args.learner_config(a) for a in args.algos()}
    field, values = args.sweep()
    options = dict(sweep=runner.Sweep(field, values) if field else None, n_runs=n_runs,
                   devices=jax.devices()[:args.devices or None])
    seeds = range(args.seed, args.seed + args.seeds)
    if backend == "mjx":
        # No progress bar, no step reports: the program is then kept by the compilation cache for a resume.
        return runner.FusedRunner(configs, args.train_config(), make_env(args.env, backend, args.physics), seeds,
                                  step_reports=args.progress, **options)
    # Picklable makers (a partial of a module-level function, a dataclass): the worker processes build their envs.
    make = (native_factory(args.env, args.physics) if backend == "mujoco"
            else functools.partial(make_env, args.env, backend))
    return runner.HostSteppedRunner(configs, args.train_config(), make, seeds, act_ahead=args.act_ahead,
                                    workers=args.resolved_workers(), **options)


def restoring_runner(args: RunArgs, state: loop.ResumeState) -> runner.Runner:
    """The runner of the checkpoint ``state`` describes: its run count, whatever this machine's device count."""
    return build_runner(args, state.runs or args.seeds)


class StopSignals:
    """While entered: the first SIGINT or SIGTERM asks the run to stop at its next safe point (``requested``; the
    signal is kept in ``signal``), and a second of either kills the process at once (the signals' default action
    again). Left, the handlers are as they were. Signals can be handled in the main thread only: elsewhere
    nothing is installed."""

    def __init__(self):
        self.signal: int | None = None
        self._saved: dict = {}

    def requested(self) -> bool:
        return self.signal is not None

    def _handle(self, signum, frame) -> None:
        self.signal = signum
        for s in STOP_SIGNALS:
            signal.signal(s, signal.SIG_DFL)

    def __enter__(self):
        try:
            self._saved = {s: signal.signal(s, self._handle) for s in STOP_SIGNALS}
        except ValueError:  # not the main thread
            self._saved = {}
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._saved.items():
            signal.signal(s, handler)


def run(args: RunArgs, stop: StopSignals | None = None) -> tuple[str, loop.Result, bool]:
    """Train, log and report; returns the output directory, what ``loop.train`` returned (fewer steps than
    ``--steps`` where ``--time-budget`` or ``stop``'s signal stopped the run) and whether it holds a checkpoint."""
    out = args.out_dir()
    ckpt_dir = rundir.checkpoint_dir(out)
    writer_process = multihost.is_writer()
    if writer_process:
        os.makedirs(out, exist_ok=True)
    multihost.barrier("output-directory")
    tc = args.train_config()
    # A resumed run without a checkpoint (killed before its first) starts again from step 0 with its saved flags.
    state = rundir.resume_state(out) if args.resume else None
    done_chunks = state.chunks_done if state else 0
    if writer_process:
        print_summary(args, done_chunks)
    program = restoring_runner(args, state) if state else build_runner(args)
    if state and isinstance(program, runner.HostSteppedRunner) and checkpoint.read_host_state(ckpt_dir) is None:
        print(f"note: the checkpoint in {ckpt_dir} holds no host env states (written by an older version): the "
              "resumed run starts new training episodes", file=sys.stderr)
    if writer_process and not args.resume:
        rundir.write_config(out, {
            "args": dataclasses.asdict(args), "train": dataclasses.asdict(tc),
            "algorithms": {a: repr(program.trainers[a].learner_config) for a in program.algos},
            "backend": args.resolved_backend(),
            # the MJX scene's simulation as this version resolves --physics (its defaults may change later)
            "physics": (dataclasses.asdict(PhysicsConfig.parse(args.physics))
                        if args.resolved_backend() in ("mjx", "mujoco") else None),
            "device": str(jax.devices()[0]),
            "device_kind": jax.devices()[0].device_kind, "devices": len(program.mesh.devices),
            "processes": jax.process_count(), "jax": jax.__version__})
    elif writer_process and args.steps != saved_args(out).steps:  # extended: the config says how far it goes
        config = rundir.read_config(out)
        config["args"].update(steps=args.steps, capacity=args.capacity)
        config["train"] = dataclasses.asdict(tc)
        rundir.write_config(out, config)
    # Logs run behind the chunks by the runner's lag (the pipelined evaluation), unless the checkpoint's
    # evaluations were finished (a finished run, also when it is extended; a stop with --drain-on-stop).
    logged_chunks = state.logged(program.lag) if state else 0
    writer = (logs.RunLogger(out, truncate_after_step=logged_chunks * tc.eval_every,
                             timing_after_step=done_chunks * tc.eval_every) if writer_process else None)
    bar = logs.Progress(total=tc.total_steps, initial=done_chunks * tc.eval_every,
                        enabled=args.progress and writer_process, lines=writer_process, warmup=tc.warmup_steps)

    def progress(report: loop.ChunkReport):
        if writer:
            writer.write_timing(report.step, report.seconds, report.seed_env_steps, report.compile_seconds)
        bar.chunk_done(report.step, report.seconds, report.eval_returns, report.compile_seconds)

    def moved(report: runner.StepReport):
        bar.advance(report.step, f"eval {report.episodes_done}/{report.episodes}" if report.episodes else "")

    def export_policies(runs: dict, steps: int):
        """Each (algorithm, seed)'s actor alone beside every checkpoint, loadable with dspear_jax.policy.load, so a
        stopped or killed run has its latest policies; gathered by every process (a run's arrays may span
        several), written by process 0."""
        learners = multihost.gather({a: r.learner for a, r in runs.items()})
        if writer_process:
            rundir.write_policies(out, rundir.policies_of(program, learners, steps, args.env))

    try:
        result = loop.train(program, checkpoint_dir=ckpt_dir, checkpoint_every=args.checkpoint_every,
                              resume=state is not None, time_budget_s=60 * args.time_budget or None,
                              drain_on_stop=args.drain_on_stop, checkpoint_s=60 * args.checkpoint_minutes or None,
                              stop=stop and stop.requested,
                              log_fn=(lambda label, log: writer.write(label, args.seed, log)) if writer else None,
                              progress_fn=progress, step_fn=moved if program.step_reports else None,
                              checkpoint_fn=export_policies)
    finally:
        if writer:
            writer.close()
        bar.close()
    if writer_process:
        report.write_report(out)
    return out, result, rundir.checkpointed(out)


# Flags a resumed run takes from this launch: they change how it runs now, not what it computes.
LAUNCH_FLAGS = ("resume", "overwrite", "progress", "time_budget", "drain_on_stop", "checkpoint_every",
                "checkpoint_minutes", "devices", "distributed", "dry_run", "lower", "workers")


def saved_args(folder: str) -> RunArgs:
    """The flags saved in ``folder``/config.json; a one-line UsageError if there is no run or it is unreadable."""
    path = rundir.path(folder, rundir.CONFIG)
    if not os.path.exists(path) and not rundir.checkpointed(folder):
        raise UsageError(f"--resume {folder}: no run there (no config.json, no checkpoint)")
    try:
        return RunArgs(**rundir.read_config(folder)["args"])
    except FileNotFoundError:
        raise UsageError(f"--resume {folder}: {path} is missing; a run folder holds the config.json it was "
                         "started with") from None
    except (ValueError, KeyError, TypeError) as err:  # bad JSON, no "args", unknown or missing fields
        raise UsageError(f"--resume {folder}: {path} is not a readable run config ({type(err).__name__}: "
                         f"{str(err).splitlines()[0][:120]}); restore it, or start afresh with --out "
                         f"{folder} --overwrite") from None


def resumed(saved: RunArgs, given: RunArgs) -> RunArgs:
    """The run to continue: ``saved`` with this launch's flags, a longer ``--steps`` (the replay keeps its
    slots), or a one-line UsageError naming the first other flag that differs from the saved run."""
    changed = [f.name for f in dataclasses.fields(RunArgs)
               if f.name not in LAUNCH_FLAGS + ("steps",) and getattr(given, f.name) != getattr(saved, f.name)]
    if changed:
        name = changed[0]
        raise UsageError(f"--resume {given.resume}: --{name.replace('_', '-')} {getattr(given, name)!r} differs from "
                         f"the saved run's {getattr(saved, name)!r}; a resumed run keeps its settings (drop the flag, "
                         "or start a new run with another --out)")
    if given.steps < saved.steps:
        raise UsageError(f"--resume {given.resume}: --steps {given.steps:,} is fewer than the saved run's "
                         f"{saved.steps:,}; a run can be extended, not shortened")
    # More steps: the replay's slots are part of the checkpoint's shapes, so they stay as saved.
    capacity = saved.capacity or saved.steps
    return dataclasses.replace(given, capacity=capacity if given.steps != saved.steps else saved.capacity)


def with_recorded_physics(args: RunArgs) -> RunArgs:
    """A resumed run simulating as it ran: where the ``physics`` its config.json recorded differs from what its
    ``--physics`` resolves to under this version's defaults, the differing fields become its overrides (noted on
    stderr), so a changed default never changes a run halfway."""
    recorded = rundir.read_config(args.resume).get("physics")
    if not recorded:  # the robosuite backend, or a run from before config.json recorded it
        return args
    now = dataclasses.asdict(PhysicsConfig.parse(args.physics))
    if recorded == now:
        return args
    defaults = dataclasses.asdict(PhysicsConfig())
    overrides = ",".join(f"{k}={v}" for k, v in recorded.items() if v != defaults.get(k))
    print(f"note: --resume {args.resume} simulates as the run did (--physics {overrides!r}); this version's "
          f"defaults differ", file=sys.stderr)
    return dataclasses.replace(args, physics=overrides)


def claim_out_dir(args: RunArgs) -> None:
    """Refuse a fresh run into a folder that holds a run, unless --overwrite (which deletes that run's outputs); a
    folder where a launch stopped before it trained a step (``rundir.untrained``) is taken over, with a note."""
    out = args.out_dir()
    present = rundir.present(out)
    if not present:
        return
    if not args.overwrite and rundir.untrained(out):
        print(f"note: {out} holds a launch that never trained a step ({', '.join(present)}); starting afresh there",
              file=sys.stderr)
        rundir.remove_run(out)
        return
    if not args.overwrite:
        raise UsageError(f"{out} already holds a run ({', '.join(present[:3])}{', ...' if len(present) > 3 else ''}); "
                         f"continue it with --resume {out}, start afresh with --overwrite, or choose another --out")
    rundir.remove_run(out)


def print_summary(args: RunArgs, done_chunks: int) -> None:
    """A launch's first lines: where its outputs go, what trains on which backend (and why), its envs and workers,
    and how its time will be told (``done_chunks``: those a resumed run has done)."""
    def count(n: int, what: str) -> str:
        return f"{n:,} {what}{'s' * (n != 1)}"

    backend, why = args.backend_choice()
    tc = args.train_config()
    field, values = args.sweep()
    if backend == "mjx":
        devices = jax.devices()[:args.devices or None]
        where = f"inside the compiled program on {len(devices)} x {devices[0].device_kind}"
    else:
        workers = args.resolved_workers()
        where = f"in {workers} worker processes" if workers > 1 else "in this process"
    warmup_chunks = -(-tc.warmup_steps // tc.eval_every)  # chunks that begin before the first update
    swept = f" x {len(values)} values of {field}" if field else ""
    print("\n".join([
        f"{args.env}: {', '.join(args.algos())} x {count(args.seeds, 'seed')}{swept}, {args.steps:,} steps per run, "
        f"into {args.out_dir()}{' (resumed)' if args.resume else ''}",
        f"  backend: {backend} ({why})",
        f"  envs: {count(args.envs_per_seed, 'training env')} per run "
        f"({len(args.algos()) * args.seeds * len(values) * args.envs_per_seed:,} in all), stepped {where}; "
        f"{count(args.eval_episodes, 'evaluation episode')} every {args.eval_every:,} steps",
        f"  time: {tc.n_chunks - done_chunks} of {count(tc.n_chunks, 'chunk')} of {args.eval_every:,} steps to go; "
        "the ETA follows from the chunks measured"
        + (" (the first only warms up: no updates)" if warmup_chunks == 1 else
           f" (the first {warmup_chunks} only warm up: no updates)" if warmup_chunks else "")]),
        flush=True)


def mjx_on_cpu_note(args: RunArgs) -> str | None:
    """Before MJX compiles (or a dry run lowers) on a machine without an accelerator: that it takes minutes, and
    the way round it; None where nothing of the kind happens."""
    if args.resolved_backend() != "mjx" or jax.default_backend() != "cpu" or (args.dry_run and not args.lower):
        return None
    if args.dry_run:
        return "note: --dry-run traces and lowers the MJX program, minutes on a CPU; --no-lower prints the plan in seconds"
    return ("note: --backend mjx on a CPU compiles its program for many minutes (several GB of memory) before the "
            "first step and then steps slower than robosuite; --backend mujoco is the fast CPU path (the same MJX "
            "scene in C MuJoCo)")


def print_note(args: RunArgs) -> None:
    """``mjx_on_cpu_note`` on stderr, from the process that writes the outputs."""
    note = mjx_on_cpu_note(args) if multihost.is_writer() else None
    if note:
        print(note, file=sys.stderr, flush=True)


def print_plan(program: runner.Runner, args: RunArgs) -> None:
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
        prog = f"python -m experiments.{env.lower() if env else 'cli'}"  # not the file path argparse would show
        args = tyro.cli(RunArgs, args=argv, default=defaults, description=__doc__, prog=prog)
        if args.distributed:
            multihost.initialize()  # before anything asks JAX for its devices
        if args.resume:
            # Parsed again over the saved flags, so a field that differs from them is one this launch set.
            saved = saved_args(args.resume)
            given = tyro.cli(RunArgs, args=argv, default=dataclasses.replace(saved, resume=args.resume), prog=prog,
                             description=__doc__)
            # This launch's own flags come from this launch (or their defaults), never from the saved run.
            args = with_recorded_physics(dataclasses.replace(resumed(saved, given),
                                                             **{f: getattr(args, f) for f in LAUNCH_FLAGS}))
        if env and task_name(args.env) != env:
            raise UsageError(f"this entry point trains {env}; use python -m experiments.{args.env.lower()}")
        args.validate()
        if args.dry_run:
            print_note(args)
            state = rundir.resume_state(args.resume) if args.resume else None
            print_plan(restoring_runner(args, state) if state else build_runner(args), args)
            return 0
        # one launch at a time writes a run directory; the others' processes only read
        with rundir.exclusive(args.out_dir()) if multihost.is_writer() else contextlib.nullcontext():
            if not args.resume and multihost.is_writer():
                claim_out_dir(args)
            print_note(args)
            with StopSignals() as stop:
                out, result, checkpointed = run(args, stop)
    except (UsageError, rundir.Busy, FloatingPointError, FileNotFoundError, multihost.JoinError,
            checkpoint.LayoutError, host_workers.WorkerError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2 if isinstance(err, (UsageError, rundir.Busy)) else 1
    resume = f"python -m experiments.{args.env.lower()} --resume {out}"
    if result.stopped == "request":
        kept = ("nothing was checkpointed yet (resuming starts from step 0)" if not checkpointed else
                f"checkpointed at step {result.steps_done:,}" + (
                    ", after finishing the chunk in flight" if args.resolved_backend() == "mjx" else
                    " with the host envs' states (resumes exactly)"))
        print(f"stopped by {signal.Signals(stop.signal).name} at step {result.steps_done:,} of {args.steps:,}: "
              f"{kept}, {'report written' if report.missing(out) is None else 'no evaluation to report yet'}; "
              f"continue with {resume}", file=sys.stderr)
        return 128 + stop.signal
    if result.steps_done < args.steps:
        print(f"stopped by --time-budget at step {result.steps_done:,} of {args.steps:,} (checkpointed); continue "
              f"with {resume}", file=sys.stderr)
        return STOPPED
    print(f"wrote {out}")
    return 0
