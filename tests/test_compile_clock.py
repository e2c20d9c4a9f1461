import time

import jax
import jax.numpy as jnp
import pytest

from dspear_jax import compile_clock
from dspear_jax.compile_clock import CompileClock


def chain(x):
    for i in range(150):  # a computation that takes a visible time to trace and compile
        x = jnp.sin(x) * 1.01 + i
    return x


def test_the_clock_counts_preparing_a_computation_once_and_running_it_not_at_all():
    jitted = jax.jit(chain)
    with CompileClock() as first:
        t0 = time.time()
        jitted(jnp.ones(3)).block_until_ready()
        first_wall = time.time() - t0
    with CompileClock() as second:
        jitted(jnp.ones(3)).block_until_ready()
    assert 0.01 < first.seconds <= first_wall and second.seconds == 0.0


def test_overlapping_spans_are_counted_once_and_only_within_the_block():
    # Spans as jax.monitoring reports them (start, end in time.time()); nested stages overlap.
    with CompileClock() as clock:
        now = time.time()
        for start, end in [(now - 5.0, now + 0.2), (now + 0.1, now + 0.3), (now + 0.15, now + 0.25),
                           (now + 0.5, now + 0.6)]:
            compile_clock._hear(compile_clock.EVENTS[0], start, end)
        compile_clock._hear("/jax/some/other/event", now, now + 1.0)
        time.sleep(0.7)
    # [block start, now + 0.3] and [now + 0.5, now + 0.6]: the span begun before the block counts from its start
    assert clock.seconds == pytest.approx(0.3 + (now - clock._start) + 0.1, abs=1e-6)


def test_a_clock_inside_another_sees_only_its_own_block():
    with CompileClock() as outside:
        jax.jit(chain)(jnp.ones(5)).block_until_ready()
        with CompileClock() as inside:
            pass
    assert outside.seconds > 0.01 and inside.seconds == 0.0
