"""Learner update throughput: every algorithm's full update step (replay sample, critic, priorities, actor,
temperature, targets) with seeds vmapped, on whatever device JAX has.

    python -m benchmarks.update [--algos dspear,sac] [--seeds 1,5,20,40] [--steps 200] [--repeats 3]
                                [--capacity 250000] [--hidden 256,256] [--batch 256] [--out FILE]

Each (algorithm, seed count) is a jitted ``lax.scan`` of ``--steps`` vmapped updates with train and replay states
donated, the way the training program runs it; the metrics are kept as scan outputs so nothing is dropped.
Compile is timed separately and excluded; the rate is the best of ``--repeats`` calls. Buffers are full of random
Lift-shaped transitions (obs 53, action 4) with random stored |δ|. seed-updates/s = seeds × updates/s.
On CPU keep it short: ``--seeds 1,5 --algos dspear,sac --capacity 20000 --steps 50``.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from dspear_jax import algorithms, learners, replay
from dspear_jax.transition import Transition

OBS, ACT = 53, 4


def filled_states(config: learners.LearnerConfig, n_seeds: int):
    """Per-seed train states and full replay states (random transitions and |δ|), stacked on a seed axis."""
    capacity = config.replay.capacity

    def one_seed(key):
        k = jax.random.split(key, 6)
        data = Transition(obs=jax.random.normal(k[0], (capacity, OBS)),
                          action=jax.random.uniform(k[1], (capacity, ACT), minval=-1.0, maxval=1.0),
                          reward=jax.random.uniform(k[2], (capacity,)),
                          next_obs=jax.random.normal(k[3], (capacity, OBS)),
                          terminal=jnp.zeros((capacity,)), truncated=jnp.zeros((capacity,)))
        rs = replay.add(replay.init(config.replay, jax.tree.map(lambda x: x[0], data)), data)
        rs = replay.set_priorities(rs, jnp.arange(capacity, dtype=jnp.int32),
                                   jax.random.exponential(k[4], (capacity,)))
        return learners.init_train_state(config, OBS, ACT, k[5]), rs

    return jax.jit(jax.vmap(one_seed))(jax.random.split(jax.random.key(0), n_seeds))


def bench(config: learners.LearnerConfig, n_seeds: int, steps: int, repeats: int) -> dict:
    update = jax.vmap(learners.make_update(config))

    def run(ts, rs, keys):
        def body(carry, step_keys):
            ts, rs, metrics = update(*carry, step_keys)
            return (ts, rs), metrics
        return jax.lax.scan(body, (ts, rs), keys)

    run = jax.jit(run, donate_argnums=(0, 1))
    ts, rs = filled_states(config, n_seeds)
    keys = jax.random.split(jax.random.key(1), (steps, n_seeds))
    start = time.perf_counter()
    compiled = run.lower(ts, rs, keys).compile()
    compile_s = time.perf_counter() - start
    (ts, rs), _ = jax.block_until_ready(compiled(ts, rs, keys))  # warm-up call
    best, best_cpu = np.inf, np.inf
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        (ts, rs), metrics = jax.block_until_ready(compiled(ts, rs, keys))
        best, best_cpu = min(best, time.perf_counter() - start), min(best_cpu, time.process_time() - start_cpu)
    assert np.isfinite(np.asarray(metrics["critic_loss"])).all()
    ms = 1e3 * best / steps
    # Process CPU time: on a shared CPU machine the steadier cost (all cores summed); meaningless on a GPU.
    return dict(seeds=n_seeds, ms_per_update=ms, cpu_ms_per_update=1e3 * best_cpu / steps, updates_per_s=1e3 / ms,
                seed_updates_per_s=n_seeds * 1e3 / ms, compile_s=compile_s)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.update",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", default=",".join(algorithms.names()), help="comma-separated algorithm names")
    parser.add_argument("--seeds", default="1,5,20,40", help="comma-separated numbers of vmapped seeds")
    parser.add_argument("--steps", type=int, default=200, help="updates per timed scan")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls; the best is reported")
    parser.add_argument("--capacity", type=int, default=algorithms.PAPER_CAPACITY, help="replay slots per seed")
    parser.add_argument("--batch", type=int, default=256, help="batch size N")
    parser.add_argument("--hidden", default="256,256", help="hidden layer widths")
    parser.add_argument("--out", default="benchmarks/out/update.json")
    args = parser.parse_args(argv)
    names = args.algos.split(",")
    for name in names:
        algorithms.get(name)  # fail fast on a typo, listing the valid names
    seed_counts = [int(s) for s in args.seeds.split(",")]
    hidden = tuple(int(w) for w in args.hidden.split(","))

    machine = common.machine()
    print(f"learner update (sample + critic + priorities + actor + α + targets); batch {args.batch}, "
          f"hidden {hidden}, capacity {args.capacity}, {machine['device']}, {machine['cpu_count']} CPUs")
    print(f"{'algorithm':16s} {'seeds':>5s} {'ms/update':>10s} {'cpu ms':>8s} {'updates/s':>10s} "
          f"{'seed-updates/s':>15s} {'compile s':>10s}", flush=True)
    rows = []
    for name in names:
        config = algorithms.get(name)
        config = dataclasses.replace(config, hidden=hidden, replay=dataclasses.replace(
            config.replay, capacity=args.capacity, batch_size=args.batch))
        for n_seeds in seed_counts:
            row = dict(algorithm=name, **bench(config, n_seeds, args.steps, args.repeats))
            rows.append(row)
            print(f"{name:16s} {n_seeds:5d} {row['ms_per_update']:10.3f} {row['cpu_ms_per_update']:8.2f} "
                  f"{row['updates_per_s']:10.1f} "
                  f"{row['seed_updates_per_s']:15.1f} {row['compile_s']:10.1f}", flush=True)
    common.write_report(args.out, args, rows)


if __name__ == "__main__":
    main()
