"""The training loop: a runner's runs trained to their last step, chunk by chunk, with checkpoints and callbacks.

    from dspear_jax import loop
    result = loop.train(runner, checkpoint_dir="runs/mine/checkpoint", progress_fn=print)

``train(runner, ...)`` drives either runner of ``dspear_jax.runner``: resume from a checkpoint, finiteness checks
before each checkpoint, a time budget, a stop on request, and the callbacks it is given (each completed log, each
chunk, progress within a chunk, each checkpoint). Nothing here writes files but checkpoints.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable

import jax
import numpy as np

from dspear_jax import checkpoint, host_loop, multihost
from dspear_jax.compile_clock import CompileClock
from dspear_jax.runner import Runner, StepReport
from dspear_jax.train import ChunkLog


@dataclasses.dataclass
class ChunkReport:
    """What ``progress_fn`` hears after each chunk."""

    step: int  # environment steps per run done
    total_steps: int
    seconds: float  # this chunk's wall-clock (the first includes compilation)
    compile_seconds: float  # the part of it JAX spent tracing, lowering and compiling (or loading) computations
    seed_env_steps: int  # environment steps of the logged runs in this chunk
    eval_returns: dict[str, float]  # label -> mean return of the evaluations completed in this chunk


@dataclasses.dataclass
class Result:
    """What ``train`` returns."""

    runs: dict  # every algorithm's final RunStates (batched over runs, padding included)
    logs: dict[str, list[ChunkLog]]  # label -> the logs completed in this call, in step order (padding dropped)
    steps_done: int  # environment steps per run done (fewer than total_steps if stopped: a budget, a request)
    chunks_done: int
    stopped: str | None = None  # "budget" (the time budget), "request" (``stop``), None (ran to the end)


def check_finite(label: str, log, first_seed: int) -> None:
    """Stop with a clear message if any run's parameters or losses went non-finite."""
    quantities = {"parameters": ~np.asarray(log.finite)}
    for name in ("critic_loss", "actor_loss", "q_mean"):
        quantities[name] = ~np.isfinite(np.asarray(log.metrics[name]))
    for name, bad in quantities.items():
        if bad.any():
            seed = first_seed + int(np.argmax(bad))
            raise FloatingPointError(f"{label} seed {seed}: non-finite {name} by step "
                                     f"{int(np.asarray(log.step)[0])}; the last good checkpoint is kept")


@dataclasses.dataclass(frozen=True)
class ResumeState:
    """Where a checkpoint leaves a run: what ``train`` saves beside the runs (the checkpoint's host dict,
    ``to_host``) and continues from.

    Fields:
      chunks_done: chunks completed.
      total_chunks: chunks of the whole run, as its reader counts them now (not saved: a run extended after the
        save has more than it had then).
      runs: runs per algorithm, padding included: build the runner that restores the checkpoint with
        ``n_runs=runs``, whatever this machine's device count (None: a checkpoint of a version that did not save it).
      chunks_logged: the chunks whose logs had all been handed to ``log_fn`` when it was saved: every chunk done
        where the evaluations in flight had been finished (the last chunk, a stop with ``drain_on_stop``), else all
        but the runner's ``lag`` (None: a checkpoint of a version that did not always save it; see ``logged``).
      chunk_steps: steps per run done of the chunk after ``chunks_done``, where it was saved within that chunk (a
        host-stepped chunk's checkpoint); None where it was saved at a chunk's end.
    """

    chunks_done: int
    total_chunks: int
    runs: int | None = None
    chunks_logged: int | None = None
    chunk_steps: int | None = None

    @property
    def finished(self) -> bool:
        """Whether the checkpoint holds every chunk of the run."""
        return self.chunks_done >= self.total_chunks

    def logged(self, lag: int) -> int:
        """``chunks_logged``, or where the checkpoint did not save it what ``train`` had logged: every chunk of a
        finished run (its last chunk finished the evaluations in flight), else all but the runner's ``lag``."""
        if self.chunks_logged is not None:
            return self.chunks_logged
        return self.chunks_done if self.finished else max(self.chunks_done - lag, 0)

    def to_host(self) -> dict:
        """The checkpoint's host dict (``checkpoint.save``'s ``host``): every field but ``total_chunks``."""
        host = {"chunks_done": self.chunks_done, "runs": self.runs, "chunks_logged": self.chunks_logged}
        return host if self.chunk_steps is None else {**host, "chunk_steps": self.chunk_steps}

    @classmethod
    def from_host(cls, host: dict, total_chunks: int) -> "ResumeState":
        """The state a checkpoint's host dict saved, of this version or an older one."""
        return cls(chunks_done=host["chunks_done"], total_chunks=total_chunks, runs=host.get("runs"),
                   chunks_logged=host.get("chunks_logged"), chunk_steps=host.get("chunk_steps"))


def resume_state(checkpoint_dir: str, total_chunks: int) -> ResumeState:
    """The ``ResumeState`` of the newest complete checkpoint in ``checkpoint_dir`` (FileNotFoundError if none), of
    a run of ``total_chunks`` chunks."""
    return ResumeState.from_host(checkpoint.read_host(checkpoint_dir), total_chunks)


def train(runner: Runner, *, checkpoint_dir: str | None = None, checkpoint_every: int = 1, resume: bool = False,
          time_budget_s: float | None = None, drain_on_stop: bool = False, checkpoint_s: float | None = None,
          stop: Callable[[], bool] | None = None,
          log_fn: Callable[[str, Any], None] | None = None, progress_fn: Callable[[ChunkReport], None] | None = None,
          step_fn: Callable[[StepReport], None] | None = None,
          checkpoint_fn: Callable[[dict, int], None] | None = None) -> Result:
    """Train ``runner``'s runs to ``total_steps`` (or until the time budget), chunk by chunk.

    ``checkpoint_dir``: saved every ``checkpoint_every`` chunks, at the end, and when the budget stops the run;
    ``resume``: continue from it (build the runner with ``n_runs=resume_state(dir, n_chunks).runs``).
    ``time_budget_s``: stop, checkpointed, before a chunk that would end past it (judged by the last chunk's time);
    ``drain_on_stop``: the budget's stop first finishes the evaluations in flight, so every chunk done is logged
    (when the checkpoint cannot outlive the machine); the drain steps up to ``runner.lag`` chunks' evaluations, so
    the budget keeps that many chunks' time for it and stops the run so much earlier: the drain ends inside it.
    ``checkpoint_s``: also checkpoint every that many seconds of wall-clock within a host-stepped chunk (a fused
    chunk is one compiled call). ``stop()``: polled at every safe point (between chunks; within a host-stepped chunk
    between its iterations and evaluation episodes); True stops the run there, checkpointed (a host-stepped chunk
    with its progress, which a resume continues exactly; the fused computation after the chunk in flight, and its
    evaluations in flight as the budget's stop does), and ``Result.stopped`` says "request". ``log_fn(label, log)``
    hears every completed log (a ChunkLog batched over that label's seeds), in step order; ``progress_fn`` a
    ``ChunkReport`` per chunk, ``step_fn`` ``StepReport``s within each chunk (on the fused path from a thread of
    JAX's runtime, while the main thread waits for the chunk); ``checkpoint_fn(runs, steps done)`` after every
    checkpoint is saved (say, to export the policies beside it). Every process of a multi-process run calls this;
    logs are gathered on all. The runner is closed (``Runner.close``) when this returns or raises.
    """
    try:
        return _train(runner, checkpoint_dir, checkpoint_every, resume, time_budget_s, drain_on_stop, checkpoint_s,
                      stop, log_fn, progress_fn, step_fn, checkpoint_fn)
    finally:
        runner.close()


def _train(runner, checkpoint_dir, checkpoint_every, resume, time_budget_s, drain_on_stop, checkpoint_s, stop,
           log_fn, progress_fn, step_fn, checkpoint_fn) -> Result:
    tc = runner.train_config
    if step_fn and not runner.step_reports:
        raise ValueError("train: step_fn is given but the runner was built with step_reports=False; build it with "
                         "step_reports=True or leave step_fn out")
    # partial_steps: the steps per run done of the chunk after ``done`` (a checkpoint within it, the one resumed)
    if resume:
        if not checkpoint_dir or not checkpoint.exists(checkpoint_dir):
            raise FileNotFoundError(f"train: nothing to resume in {checkpoint_dir}")
        runs, host = checkpoint.restore(checkpoint_dir, runner.template())
        resumed = ResumeState.from_host(host, tc.n_chunks)
        start, partial_steps = resumed.chunks_done, resumed.chunk_steps or 0
        runs = runner.restart(runner.place(runs), start, checkpoint.read_host_state(checkpoint_dir))
    else:
        runs, start, partial_steps = runner.init(), 0, 0
    deadline = time.monotonic() + time_budget_s if time_budget_s else math.inf
    all_logs: dict[str, list] = {label: [] for label in runner.labels}
    chunk_s, done, saved, stopped = 0.0, start, start, None
    first_seed = runner.seeds[0]

    def save(runs, drained: bool = False, progress: dict | None = None, chunk_steps: int = 0):
        """``drained``: the evaluations in flight were finished (so were they after the last chunk): every chunk
        of this checkpoint is logged. ``progress``: the chunk after ``done`` is part-way, ``chunk_steps`` in."""
        state = ResumeState(chunks_done=done, total_chunks=tc.n_chunks, runs=runner.n_runs,
                            chunks_logged=done if drained or done == tc.n_chunks else max(done - runner.lag, 0),
                            chunk_steps=None if progress is None else chunk_steps)
        checkpoint.save(checkpoint_dir, runs, state.to_host(), runner.host_state(progress))
        if checkpoint_fn:
            checkpoint_fn(runs, done * tc.eval_every + chunk_steps)

    def checkpoint_within(runs, progress, chunk_steps):
        nonlocal partial_steps
        if checkpoint_dir:
            save(runs, progress=progress, chunk_steps=chunk_steps)
        partial_steps = chunk_steps

    safe = host_loop.SafePoints(stop=stop or (lambda: False), checkpoint=checkpoint_within,
                                every_s=checkpoint_s or math.inf)

    def emit(completed: list[dict]) -> dict[str, float]:
        """Hand every completed log to ``log_fn`` (empty pipeline slots skipped); label -> mean return."""
        evaluated = {}
        for chunk_logs in completed:
            if int(np.asarray(next(iter(chunk_logs.values())).step)[0]) == 0:
                continue  # the pipeline is still filling
            for label, log in runner.split_logs(chunk_logs).items():
                log = jax.device_get(log)
                all_logs[label].append(log)
                if log_fn:
                    log_fn(label, log)
                evaluated[label] = float(np.mean(log.eval_returns))
        return evaluated

    # A drain is at most ``lag`` chunks of evaluation steps, each no longer than a chunk (the step is the same, the
    # updates are not run): the budget holds the next chunk and, for a stop that drains, that drain after it.
    chunks_reserved = 1 + (runner.lag if drain_on_stop else 0)
    for c in range(start, tc.n_chunks):
        # Every process stops at the same chunk: process 0's clock (and its stop request) decides.
        over_budget = c > start and multihost.agree(time.monotonic() + chunks_reserved * chunk_s > deadline)
        if over_budget or multihost.agree(bool(stop and stop())):
            stopped = "budget" if over_budget else "request"
            if drain_on_stop and done > start:
                runs, drained = runner.drain(runs)
                emit(drained)
                if checkpoint_dir:  # the drained state: its lanes are empty, its logs all written
                    save(runs, drained=True)
                    saved = done
            break
        t0 = time.perf_counter()
        with CompileClock() as compiling:
            runs, completed, current = runner.chunk(runs, c * tc.eval_every, step_fn, safe)
            if current is None:  # stopped within the chunk, checkpointed there
                stopped, saved = "request", done
                break
            for label, log in runner.split_logs(multihost.gather(current)).items():
                check_finite(label, log, first_seed)  # now, before this chunk's parameters are checkpointed
            completed = [multihost.gather(completed)]
            if c + 1 == tc.n_chunks:  # the last chunk: finish the evaluations still in flight
                runs, drained = runner.drain(runs)
                completed += drained
        evaluated = emit(completed)
        chunk_s = time.perf_counter() - t0
        done, partial_steps = c + 1, 0
        if progress_fn:
            progress_fn(ChunkReport(step=done * tc.eval_every, total_steps=tc.total_steps, seconds=chunk_s,
                                    compile_seconds=compiling.seconds,
                                    seed_env_steps=tc.eval_every * runner.n_logged_runs, eval_returns=evaluated))
        if checkpoint_dir and (done % checkpoint_every == 0 or done == tc.n_chunks):
            save(runs)
            saved = done
    if checkpoint_dir and saved < done:  # stopped between checkpoints
        save(runs)
    return Result(runs=runs, logs=all_logs, steps_done=done * tc.eval_every + partial_steps,
                  chunks_done=done, stopped=stopped)
