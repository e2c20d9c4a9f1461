"""What the fused computation's progress report costs: a chunk's time without it, and reporting every N iterations.

    python -m benchmarks.progress [--algo sac] [--runs 2] [--k 1] [--iterations 500] [--hidden 16,16] [--repeats 7]

The pendulum (tests/pendulum.py) in the fused computation as ``runner.FusedRunner`` builds it (``group.Group``'s
chunk, jitted, the state donated), one algorithm: a warm-up chunk fills the replay, then chunks of --iterations
iterations with updates are timed --repeats times per variant, the variants interleaved so that a busy machine's
drift hits all alike: no report (``on_steps=None``: no callback in the computation), and ``jax.debug.callback``
after every block of N iterations (``--every``, divisors of --iterations; default 1, 10 and
``runner.report_interval``'s, what FusedRunner uses). Prints the median ms per chunk and the overhead against no
report; writes JSON.
"""
from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import jax
import jax.numpy as jnp

from benchmarks import common
from benchmarks.train import ints
from dspear_jax import algorithms, runner, train
from dspear_jax.group import Group
from tests.pendulum_env import PendulumEnv


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.progress",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="sac")
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--k", type=int, default=1, help="envs per run")
    parser.add_argument("--iterations", type=int, default=500, help="iterations per chunk")
    parser.add_argument("--hidden", default="16,16", help="network widths (the paper: 256,256)")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--every", default="", help="report intervals in iterations (default 1,10,default)")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--capacity", type=int, default=0,
                        help="replay slots per run (0: total_steps, room for every step)")
    parser.add_argument("--out", default="benchmarks/out/progress.json")
    args = parser.parse_args(argv)

    base = algorithms.get(args.algo)
    config = dataclasses.replace(base, hidden=tuple(ints(args.hidden)),
                                 replay=dataclasses.replace(base.replay, batch_size=args.batch_size))
    chunk_steps = args.iterations * args.k
    tc = train.TrainConfig(total_steps=chunk_steps * (args.repeats + 2), warmup_steps=chunk_steps,
                           envs_per_seed=args.k, eval_every=chunk_steps, eval_episodes=2,
                           capacity=args.capacity or None)
    every = ints(args.every) if args.every else sorted({1, 10, runner.report_interval(
        args.iterations, jax.devices()[0].platform)} - {0})
    trainer = train.make_train(config, tc, PendulumEnv())
    heard = []
    chunks = {None: jax.jit(Group({args.algo: trainer}).chunk, donate_argnums=0)}
    chunks.update({n: jax.jit(Group({args.algo: trainer}, on_steps=heard.append, report_every=n).chunk,
                              donate_argnums=0) for n in every})
    init = jax.jit(jax.vmap(trainer.init))
    states, times = {}, {n: [] for n in chunks}
    for n, chunk in chunks.items():  # each variant: compile, fill the replay (warm-up chunk), one chunk of updates
        runs = {args.algo: init(jax.random.split(jax.random.PRNGKey(0), args.runs))}
        runs = chunk(runs, jnp.int32(0))[0]
        states[n] = jax.block_until_ready(chunk(runs, jnp.int32(chunk_steps))[0])
    for _ in range(args.repeats):
        for n, chunk in chunks.items():
            t0 = time.perf_counter()
            states[n] = jax.block_until_ready(chunk(states[n], jnp.int32(chunk_steps))[0])
            times[n].append(time.perf_counter() - t0)
    none_ms = 1e3 * statistics.median(times[None])
    results = []
    print(f"pendulum fused chunk, {args.algo} {args.hidden} batch {args.batch_size}, {args.runs} runs x {args.k} "
          f"env(s), {args.iterations} iterations, median of {args.repeats}, on {common.machine()['device']}")
    print(f"{'report every':>13} {'reports':>8} {'chunk ms':>9} {'overhead':>9}")
    for n, ts in times.items():
        ms = 1e3 * statistics.median(ts)
        reports = 0 if n is None else args.iterations // n
        results.append({"report_every": n, "reports_per_chunk": reports, "chunk_ms": ms,
                        "overhead": ms / none_ms - 1, "chunk_ms_all": [1e3 * t for t in ts]})
        print(f"{'none' if n is None else n:>13} {reports:8d} {ms:9.1f} {100 * (ms / none_ms - 1):8.1f}%")
    assert len(heard) == sum(r["reports_per_chunk"] for r in results) * (args.repeats + 2)
    common.write_report(args.out, args, results)
    return results


if __name__ == "__main__":
    main()
