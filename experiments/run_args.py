"""The CLI's flags: ``RunArgs``, the schema tyro parses (its fields are the flags, their docstrings the --help), and
what follows from them (each algorithm's learner config, the training config, the backend, the physics); one-line
``UsageError``s in the flags' words.

The hyperparameter flags (--actor-lr, --lambda-min, ...) are fields of the library's ``LearnerConfig`` and
``ReplayConfig`` (``HYPERPARAMETERS``), typed and documented there: ``overrides_of`` builds their schema from those
fields, so a flag can neither drift from the setting it sets nor be documented twice.
"""
from __future__ import annotations

import dataclasses
import functools
import inspect
import itertools
import os
import re
import typing
from typing import Annotated, Any, Literal, Mapping

import jax
import tyro

import envs
from dspear_jax import algorithms, learners, replay, train
from envs.scene import PhysicsConfig


class UsageError(ValueError):
    """A bad flag value: reported as one line, exit status 2."""


# The library's settings that flags set on every algorithm, by the config that holds them (the rest stay each
# algorithm's). Each flag is the config's field: its name, type and --help text come from there.
HYPERPARAMETERS = {
    learners.LearnerConfig: ("actor_lr", "critic_lr", "alpha_lr", "gamma", "tau", "target_entropy",
                             "exploration_noise", "huber_delta"),
    replay.ReplayConfig: ("alpha_critic", "beta_actor", "lambda_min"),
}
# Config fields -> the flags that set them, so that a config's error names what the user typed.
CONFIG_FLAGS = {"total_steps": "steps", "warmup_steps": "warmup",
                **{name: name for name in ("envs_per_seed", "eval_every", "eval_episodes", "capacity", "hidden",
                                           "batch_size", *itertools.chain(*HYPERPARAMETERS.values()))}}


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
        value = getattr(config.replay if name in HYPERPARAMETERS[replay.ReplayConfig] else config, name)
        algos.setdefault("−dim(A)" if value is None else f"{value:g}", []).append(algo)
    if len(algos) == 1:
        return f"(default: {next(iter(algos))}, every algorithm)"
    each = [f"{value} {', '.join(names)}" for value, names in algos.items()]
    return f"(default: {'; '.join(each)})"


def field_docs(config: type) -> dict[str, str]:
    """Field name -> its entry in the "Attributes:" (or "Fields:") section of the docstring of the dataclass
    ``config`` or of a base, as one line of plain text: where the library documents its configs' fields."""
    docs = {}
    for cls in reversed(config.__mro__):
        section = re.search(r"^(?:Attributes|Fields)\b[^\n]*:\n((?:  .*\n?)+)", inspect.getdoc(cls) or "", re.M)
        for name, text in re.findall(r"^  (\w+): (.*(?:\n   +.*)*)", section[1] if section else "", re.M):
            docs[name] = " ".join(text.replace("``", "").split())  # without reST's literal marks
    return docs


def overrides_of(config: type) -> type:
    """A frozen dataclass of ``HYPERPARAMETERS[config]``, fields of the library config ``config``: each flag's value
    set on every algorithm, or None (unset: each algorithm keeps its own). A field's type is the library field's, its
    --help text the library's doc of it (``field_docs``), its default there each algorithm's (``algorithm_default``)."""
    types, docs = typing.get_type_hints(config), field_docs(config)

    def field(name: str):
        kind = next(t for t in typing.get_args(types[name]) or (types[name],) if t is not type(None))
        flag = tyro.conf.arg(metavar=kind.__name__.upper(), help=docs[name], help_behavior_hint=algorithm_default(name))
        return name, Annotated[kind | None, flag], dataclasses.field(default=None)

    cls = dataclasses.make_dataclass(f"{config.__name__}Overrides", [field(n) for n in HYPERPARAMETERS[config]],
                                     frozen=True)
    cls.__module__ = __name__  # where it is defined (so that pickle finds it), not dataclasses'
    return cls


LearnerConfigOverrides = overrides_of(learners.LearnerConfig)
ReplayConfigOverrides = overrides_of(replay.ReplayConfig)


def set_by_flags(group: Any) -> dict[str, Any]:
    """The fields of an ``overrides_of`` dataclass that a flag set (not None), by name."""
    return {f.name: getattr(group, f.name) for f in dataclasses.fields(group) if getattr(group, f.name) is not None}


@dataclasses.dataclass(frozen=True)
class RunArgs:
    """Train algorithms on a task (defaults: the paper's protocol)."""

    env: Annotated[str, tyro.conf.arg(metavar="{Lift,Door}")] = "Lift"
    """Task (any case: --env lift)."""
    algo: str = "dspear"
    """Algorithm, or a comma list run side by side in one computation (names: see dspear_jax.algorithms)."""
    seeds: int = 5
    """Seeds per algorithm, vmapped in one computation."""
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
    """Replay slots per run (0 = --steps: no transition is ever overwritten, as in the paper). The compiled
    computation's shapes depend on it, not on --steps, so a short run with the capacity of a long one compiles
    the same computation (a smoke test that fills the compilation cache)."""
    hidden: str = "256,256"
    """Hidden layer widths of every network (the paper: 256,256; smaller nets make CPU runs faster)."""
    batch_size: int = 256
    """Batch size N of both the critic and the actor batch."""
    # The hyperparameters' flags keep their own names (no "--learner." prefix): --actor-lr, --lambda-min.
    learner: Annotated[LearnerConfigOverrides, tyro.conf.OmitArgPrefixes] = LearnerConfigOverrides()
    """Learner settings (dspear_jax.learners.LearnerConfig) set on every algorithm; unset, each algorithm keeps
    its own, the paper's, which --help shows."""
    replay: Annotated[ReplayConfigOverrides, tyro.conf.OmitArgPrefixes] = ReplayConfigOverrides()
    """Replay settings (dspear_jax.replay.ReplayConfig) set on every algorithm; unset, each algorithm keeps its
    own, the paper's, which --help shows."""
    replay_sweep: str = ""
    """A numeric replay setting swept inside the one computation, e.g. "lambda_min=0.25,0.5,0.75" (fields:
    alpha_critic, beta_actor, lambda_min, eps): every algorithm runs seeds × values as one vmapped computation, the
    same seeds for every value, logged as e.g. dspear[lambda_min=0.25]."""
    backend: Literal["auto", "mjx", "robosuite", "mujoco"] = "auto"
    """Simulator for training: mjx (fused into the compiled computation), robosuite (robosuite itself, stepped on the
    host around compiled learner steps), mujoco (the MJX scene in MuJoCo's C engine, a batch of envs stepped on the
    host). auto = mjx on a GPU; on a CPU robosuite for one env per seed (the reference simulator, about as fast as
    mujoco for one env) and mujoco for more (a batch steps several times faster per core than as many robosuite
    envs, each of which holds hundreds of MB; MJX compiles for many minutes on a CPU and steps slower than both).
    Speeds and sizes: docs/design.md, "Native MuJoCo backend"."""
    physics: str = ""
    """Simulation overrides of the MJX scene (mjx, mujoco): "field=value,..." of envs.scene.PhysicsConfig over its
    defaults (robosuite's 2 ms × 25 substeps, and the solver settings that pass the task-level fidelity gates:
    docs/design.md, "Physics defaults"). Which other settings pass the parity and stress gates, and how much faster
    they step: benchmarks/NOTES.md §6, "MJX physics settings and the controller's linear algebra"."""
    act_ahead: bool = False
    """Host-stepped backends (robosuite, mujoco): act with the learner one update old, so that each update overlaps
    the next host env step (a one-update policy lag the paper does not have). What it gains: benchmarks/NOTES.md
    §5, "--act-ahead: overlap the host env step with the update", and §7, "Peers, side by side on the CPU"."""
    workers: Annotated[int | None, tyro.conf.arg(
        metavar="INT", help_behavior_hint="(default: one per core, at most one per training env)")] = None
    """Host-stepped backends (robosuite, mujoco): processes the envs are stepped in, in parallel (each owns a fixed
    slice of the training envs; evaluation episodes go to whichever is free); 0 or 1: all in this process. Any
    count gives the same numbers (why the default: docs/design.md, "Host-stepped environments over worker
    processes")."""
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
    it goes. It takes one evaluation's time (500 steps of the evaluation envs), which the budget keeps for it: the
    run stops that much earlier (as many chunks' time as a chunk's evaluation lags, 10 for the tables)."""
    devices: int = 0
    """Devices the runs are split over: the first N (0 = all). Every device holds the same number of runs, so
    the seeds are padded up to a multiple of N with further seeds, trained and dropped (mjx only)."""
    dry_run: bool = False
    """Check every flag, build the runner (environments, learners, replay, evaluation lanes), trace and lower
    one chunk and the drain without compiling or running them, print the plan (iterations, env batch width,
    replay and state bytes, parameters, devices, predicted device memory) and exit 0."""
    lower: bool = True
    """With --dry-run: trace and lower the fused computation (minutes for MJX on a CPU); --no-lower stops after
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
        learner, buffer = set_by_flags(self.learner), set_by_flags(self.replay)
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
        if self.physics and self.resolved_backend() == "robosuite":
            raise UsageError("--physics sets the MJX scene's simulation (mjx, mujoco); the robosuite backend uses "
                             "robosuite's own")
        self.physics_config  # parsed here, so that a bad --physics is refused with the other flags
        if self.act_ahead and self.resolved_backend() == "mjx":
            raise UsageError("--act-ahead applies to the host-stepped backends (robosuite, mujoco) only")
        if self.workers is not None and self.workers < 0:
            raise UsageError(f"--workers must be >= 0 (0 or 1: every env in this process), got {self.workers}")
        if self.workers is not None and self.resolved_backend() == "mjx":
            raise UsageError("--workers applies to the host-stepped backends (robosuite, mujoco) only; MJX steps "
                             "inside the compiled computation")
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
            return "mjx", "auto on a GPU: the envs step inside the compiled computation"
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

    def flags(self) -> dict[str, Any]:
        """Every flag by its name, the overrides' among them: one flat dict (config.json's "args", the layout every
        run folder holds)."""
        flags = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            flags.update(dataclasses.asdict(value) if dataclasses.is_dataclass(value) else {f.name: value})
        return flags

    @classmethod
    def from_flags(cls, flags: Mapping[str, Any]) -> RunArgs:
        """The RunArgs of a flat dict of flags (``flags()``; config.json's "args", of this version or an older one),
        a flag it lacks at its default; a TypeError names one that is no flag."""
        rest = dict(flags)
        groups = {f.name: type(f.default)(**{g.name: rest.pop(g.name) for g in dataclasses.fields(f.default)
                                               if g.name in rest})
                  for f in dataclasses.fields(cls) if dataclasses.is_dataclass(f.default)}
        return cls(**rest, **groups)

    @functools.cached_property
    def physics_config(self) -> PhysicsConfig:
        """The MJX scene's simulation settings (mjx, mujoco) --physics gives over this version's defaults, parsed
        once; a one-line UsageError for a bad value. A resumed run simulates with what it recorded instead
        (``experiments.resume.recorded_physics``)."""
        try:
            # robosuite simulates with its own settings (--physics is refused there): C MuJoCo's stand in, unused
            return PhysicsConfig.parse(self.physics, engine="mjx" if self.resolved_backend() == "mjx" else "mujoco")
        except ValueError as err:
            raise UsageError(f"--physics {self.physics!r}: {err}") from None
