"""The one typed CLI: train algorithms × seeds on a task in one compiled computation, log, checkpoint, report.

    python -m experiments.lift --seeds 5                       # D-SPEAR, paper protocol
    python -m experiments.lift --algo dspear,sac,td3,ddpg      # side by side in one computation
    python -m experiments.lift --resume runs/lift              # continue a stopped run
    python -m experiments.lift --seeds 1 --steps 2000 --warmup 1000 --eval-every 1000 --eval-episodes 2 --out runs/smoke
                                                               # a smoke: every output of a run, small

Run times of the smoke and of the main job, on a CPU and on a GPU: README.md, "Set-up on a fresh machine". Each
launch first prints where its outputs go, the backend and why, and then an ETA from the chunks measured.

Ctrl-C (SIGINT) or SIGTERM stops a run cleanly within seconds: checkpointed where it is (host-stepped backends:
mid-chunk, continued exactly; mjx: after the chunk in flight), the report written, one line saying how to go on,
exit status 130 (143 for SIGTERM). A second Ctrl-C kills it at once (the last complete checkpoint is kept).

``--help`` lists every flag (the fields of ``experiments.run_args.RunArgs``). Outputs under ``--out``: config.json,
metrics.csv, eval_episodes.csv, timing.csv, TensorBoard events (tb/), checkpoint/, policies/ (each algorithm and
seed's actor, ``dspear_jax.policy.load``), and the report (table.md, curves.png, stability.png).
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import signal
import sys

import jax
import tyro

from dspear_jax import checkpoint, compile_cache, host_workers, loop, multihost
from dspear_jax.runner import FusedRunner, HostSteppedRunner, Runner, StepReport, Sweep
from envs.scene import PhysicsConfig
from experiments import logs, report, resume, rundir
from experiments.run_args import RunArgs, UsageError, task_name
from experiments.tasks import make_env, native_factory  # the envs (tests stand the pendulum in for make_env)

STOPPED = 3  # exit status of a run stopped, resumable, by --time-budget
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)  # stop a run cleanly; its exit status is then 128 + the signal


def build_runner(args: RunArgs, physics: PhysicsConfig | None = None, n_runs: int | None = None) -> Runner:
    """The library runner of ``args``: fused (MJX) or host-stepped (robosuite, mujoco), the MJX scene (mjx, mujoco)
    simulated with ``physics`` (default: ``args.physics_config``). ``n_runs``: runs per algorithm (a checkpoint's,
    whatever this machine's device count; default from seeds and devices)."""
    backend, physics = args.resolved_backend(), physics or args.physics_config
    configs = {a: args.learner_config(a) for a in args.algos()}
    field, values = args.sweep()
    options = dict(sweep=Sweep(field, values) if field else None, n_runs=n_runs,
                   devices=jax.devices()[:args.devices or None])
    seeds = range(args.seed, args.seed + args.seeds)
    if backend == "mjx":
        # No progress bar, no step reports: the computation is then kept by the compilation cache for a resume.
        return FusedRunner(configs, args.train_config(), make_env(args.env, backend, physics), seeds,
                           step_reports=args.progress, **options)
    # Picklable makers (a partial of a module-level function, a dataclass): the worker processes build their envs.
    make = (native_factory(args.env, physics) if backend == "mujoco"
            else functools.partial(make_env, args.env, backend))
    return HostSteppedRunner(configs, args.train_config(), make, seeds, act_ahead=args.act_ahead,
                             workers=args.resolved_workers(), **options)


def restoring_runner(args: RunArgs, state: loop.ResumeState, physics: PhysicsConfig | None = None) -> Runner:
    """The runner of the checkpoint ``state`` describes: its run count, whatever this machine's device count
    (``physics``: as ``build_runner``'s)."""
    return build_runner(args, physics, state.runs or args.seeds)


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


def run(args: RunArgs, physics: PhysicsConfig, stop: StopSignals | None = None) -> tuple[str, loop.Result, bool]:
    """Train with the MJX scene (mjx, mujoco) simulated with ``physics``, log and report; returns the output
    directory, what ``loop.train`` returned (fewer steps than ``--steps`` where ``--time-budget`` or ``stop``'s signal
    stopped the run) and whether it holds a checkpoint."""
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
    runner = restoring_runner(args, state, physics) if state else build_runner(args, physics)
    if state and isinstance(runner, HostSteppedRunner) and checkpoint.read_host_state(ckpt_dir) is None:
        print(f"note: the checkpoint in {ckpt_dir} holds no host env states (written by an older version): the "
              "resumed run starts new training episodes", file=sys.stderr)
    if writer_process and not args.resume:
        rundir.write_config(out, {
            "args": args.flags(), "train": dataclasses.asdict(tc),
            "algorithms": {a: repr(runner.trainers[a].learner_config) for a in runner.algos},
            "backend": args.resolved_backend(),
            # the MJX scene's simulation as this version resolves --physics (its defaults may change later)
            "physics": dataclasses.asdict(physics) if args.resolved_backend() in ("mjx", "mujoco") else None,
            "device": str(jax.devices()[0]),
            "device_kind": jax.devices()[0].device_kind, "devices": len(runner.mesh.devices),
            "processes": jax.process_count(), "jax": jax.__version__})
    elif writer_process and args.steps != resume.saved_args(out).steps:  # extended: the config says how far it goes
        config = rundir.read_config(out)
        config["args"].update(steps=args.steps, capacity=args.capacity)
        config["train"] = dataclasses.asdict(tc)
        rundir.write_config(out, config)
    # Logs run behind the chunks by the runner's lag (the pipelined evaluation), unless the checkpoint's
    # evaluations were finished (a finished run, also when it is extended; a stop with --drain-on-stop).
    logged_chunks = state.logged(runner.lag) if state else 0
    writer = (logs.RunLogger(out, truncate_after_step=logged_chunks * tc.eval_every,
                             timing_after_step=done_chunks * tc.eval_every) if writer_process else None)
    bar = logs.Progress(total=tc.total_steps, initial=done_chunks * tc.eval_every,
                        enabled=args.progress and writer_process, lines=writer_process, warmup=tc.warmup_steps)

    def progress(report: loop.ChunkReport):
        if writer:
            writer.write_timing(report.step, report.seconds, report.seed_env_steps, report.compile_seconds)
        bar.chunk_done(report.step, report.seconds, report.eval_returns, report.compile_seconds)

    def moved(report: StepReport):
        bar.advance(report.step, f"eval {report.episodes_done}/{report.episodes}" if report.episodes else "")

    def export_policies(runs: dict, steps: int):
        """Each (algorithm, seed)'s actor alone beside every checkpoint, loadable with dspear_jax.policy.load, so a
        stopped or killed run has its latest policies; gathered by every process (a run's arrays may span
        several), written by process 0."""
        learners = multihost.gather({a: r.learner for a, r in runs.items()})
        if writer_process:
            rundir.write_policies(out, rundir.policies_of(runner, learners, steps, args.env))

    try:
        result = loop.train(runner, checkpoint_dir=ckpt_dir, checkpoint_every=args.checkpoint_every,
                              resume=state is not None, time_budget_s=60 * args.time_budget or None,
                              drain_on_stop=args.drain_on_stop, checkpoint_s=60 * args.checkpoint_minutes or None,
                              stop=stop and stop.requested,
                              log_fn=(lambda label, log: writer.write(label, args.seed, log)) if writer else None,
                              progress_fn=progress, step_fn=moved if runner.step_reports else None,
                              checkpoint_fn=export_policies)
    finally:
        if writer:
            writer.close()
        bar.close()
    if writer_process:
        report.write_report(out)
    return out, result, rundir.checkpointed(out)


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
        where = f"inside the compiled computation on {len(devices)} x {devices[0].device_kind}"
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
        return ("note: --dry-run traces and lowers the MJX computation, minutes on a CPU; --no-lower prints the plan "
                "in seconds")
    return ("note: --backend mjx on a CPU compiles its computation for many minutes (several GB of memory) before the "
            "first step and then steps slower than robosuite; --backend mujoco is the fast CPU path (the same MJX "
            "scene in C MuJoCo)")


def print_note(args: RunArgs) -> None:
    """``mjx_on_cpu_note`` on stderr, from the process that writes the outputs."""
    note = mjx_on_cpu_note(args) if multihost.is_writer() else None
    if note:
        print(note, file=sys.stderr, flush=True)


def print_plan(runner: Runner, args: RunArgs) -> None:
    """``--dry-run``'s report: the plan, one line per quantity, bytes in MiB/GiB."""
    def size(n):
        return f"{n / 2**30:.2f} GiB" if n >= 2**30 else f"{n / 2**20:.1f} MiB"

    plan = runner.plan(lower=args.lower)
    print(f"dry run of {args.env} into {args.out_dir()}{' (resumed)' if args.resume else ''}: nothing was compiled "
          "or run")
    for name, value in plan.items():
        if name.endswith("bytes") or name.endswith("bytes_per_run"):
            value = ({a: size(v) for a, v in value.items()} if isinstance(value, dict) else size(value))
        print(f"  {name.replace('_', ' ')}: {value}")


def main(argv=None, env: str | None = None) -> int:
    """Entry point: parse flags (``env`` fixes the task for experiments.lift/door), run, exit status."""
    defaults = RunArgs(env=env) if env else RunArgs()
    compile_cache.enable()
    try:
        prog = f"python -m experiments.{env.lower() if env else 'cli'}"  # not the file path argparse would show
        args = tyro.cli(RunArgs, args=argv, default=defaults, description=__doc__, prog=prog)
        if args.distributed:
            multihost.initialize()  # before anything asks JAX for its devices
        if args.resume:
            # Parsed again over the saved flags, so a field that differs from them is one this launch set.
            saved = resume.saved_args(args.resume)
            given = tyro.cli(RunArgs, args=argv, default=dataclasses.replace(saved, resume=args.resume), prog=prog,
                             description=__doc__)
            # This launch's own flags come from this launch (or their defaults), never from the saved run.
            launch = {f: getattr(args, f) for f in resume.LAUNCH_FLAGS}
            args = dataclasses.replace(resume.resumed(saved, given), **launch)
        if env and task_name(args.env) != env:
            raise UsageError(f"this entry point trains {env}; use python -m experiments.{args.env.lower()}")
        args.validate()
        physics = resume.recorded_physics(args) if args.resume else args.physics_config
        if args.dry_run:
            print_note(args)
            state = rundir.resume_state(args.resume) if args.resume else None
            print_plan(restoring_runner(args, state, physics) if state else build_runner(args, physics), args)
            return 0
        # one launch at a time writes a run directory; the others' processes only read
        with rundir.exclusive(args.out_dir()) if multihost.is_writer() else contextlib.nullcontext():
            if not args.resume and multihost.is_writer():
                resume.claim_out_dir(args)
            print_note(args)
            with StopSignals() as stop:
                out, result, checkpointed = run(args, physics, stop)
    except (UsageError, rundir.Busy, FloatingPointError, FileNotFoundError, multihost.JoinError,
            checkpoint.LayoutError, host_workers.WorkerError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2 if isinstance(err, (UsageError, rundir.Busy)) else 1
    go_on = f"python -m experiments.{args.env.lower()} --resume {out}"
    if result.stopped == "request":
        kept = ("nothing was checkpointed yet (resuming starts from step 0)" if not checkpointed else
                f"checkpointed at step {result.steps_done:,}" + (
                    ", after finishing the chunk in flight" if args.resolved_backend() == "mjx" else
                    " with the host envs' states (resumes exactly)"))
        print(f"stopped by {signal.Signals(stop.signal).name} at step {result.steps_done:,} of {args.steps:,}: "
              f"{kept}, {'report written' if report.missing(out) is None else 'no evaluation to report yet'}; "
              f"continue with {go_on}", file=sys.stderr)
        return 128 + stop.signal
    if result.steps_done < args.steps:
        print(f"stopped by --time-budget at step {result.steps_done:,} of {args.steps:,} (checkpointed); continue "
              f"with {go_on}", file=sys.stderr)
        return STOPPED
    print(f"wrote {out}")
    return 0
