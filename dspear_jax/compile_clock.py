"""The wall-clock JAX spends preparing computations while a block of code runs: tracing, lowering to MLIR, and compiling
or loading from the persistent compilation cache, so that a chunk's time splits into preparing and running.

    with CompileClock() as clock:
        runs = runner.chunk(runs, 0)
    clock.seconds  # of the block's wall-clock, the part spent preparing computations

JAX reports each of these stages as a span of time (``jax.monitoring``); spans nest (a jitted function traced
inside another's trace), so the clock counts the union of the spans, never a second spent twice.
"""
from __future__ import annotations

import threading
import time

from jax import monitoring

# The stages of preparing a computation, as jax.monitoring names them (the backend stage includes a cache load).
EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
          "/jax/core/compile/backend_compile_duration")

_running: list["CompileClock"] = []
_lock = threading.Lock()
_listening = False


def _hear(event: str, start: float, end: float, **_) -> None:
    if event in EVENTS:
        with _lock:
            for clock in _running:
                clock._spans.append((start, end))


def _listen() -> None:
    global _listening
    with _lock:
        if not _listening:  # jax.monitoring has no way to remove a listener: one for the process
            register = getattr(monitoring, "register_event_time_span_listener", None)
            if register is not None:  # a JAX without spans: every clock reads NaN (unknown), nothing breaks
                register(_hear)
            _listening = register is not None


class CompileClock:
    """A context manager; ``seconds`` after it exits: the time of the block spent preparing computations."""

    def __init__(self):
        self._spans: list[tuple[float, float]] = []
        self.seconds = 0.0

    def __enter__(self) -> "CompileClock":
        _listen()
        self._start = time.time()  # the spans' clock (jax's dispatch times them with time.time)
        with _lock:
            _running.append(self)
        return self

    def __exit__(self, *exc) -> None:
        end = time.time()
        with _lock:
            _running.remove(self)
        if not _listening:
            self.seconds = float("nan")
            return
        total, covered = 0.0, self._start
        for start, stop in sorted(self._spans):
            start, stop = max(start, covered), min(stop, end)
            if stop > start:
                total += stop - start
                covered = stop
        self.seconds = total
