"""Learner update throughput: every algorithm's full update step (replay sample, critic, priorities, actor,
temperature, targets) with seeds vmapped, on whatever device JAX has.

    python -m benchmarks.update [--algos dspear,sac] [--seeds 1,5,20,40] [--steps 200] [--repeats 3]
                                [--capacity 250000] [--hidden 256,256] [--batch 256] [--together] [--out FILE]

Each (algorithm, seed count) is a jitted ``lax.scan`` of ``--steps`` vmapped updates with train and replay states
donated, the way the training computation runs it; the metrics are kept as scan outputs so nothing is dropped.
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


def bench(configs: dict[str, learners.LearnerConfig], n_seeds: int, steps: int, repeats: int) -> dict:
    """One scan of ``steps`` iterations, each doing one vmapped update of every algorithm in ``configs`` (one
    algorithm: its own scan, as the training computation has it; several: all in one loop body)."""
    updates = {a: jax.vmap(learners.make_update(c)) for a, c in configs.items()}

    def run(states, keys):
        def body(states, step_keys):
            out = {a: updates[a](ts, rs, step_keys) for a, (ts, rs) in states.items()}
            return {a: (ts, rs) for a, (ts, rs, _) in out.items()}, {a: m for a, (_, _, m) in out.items()}
        return jax.lax.scan(body, states, keys)

    run = jax.jit(run, donate_argnums=0)
    states = {a: filled_states(c, n_seeds) for a, c in configs.items()}
    keys = jax.random.split(jax.random.key(1), (steps, n_seeds))
    start = time.perf_counter()
    compiled = run.lower(states, keys).compile()
    compile_s = time.perf_counter() - start
    states, _ = jax.block_until_ready(compiled(states, keys))  # warm-up call
    best, best_cpu = np.inf, np.inf
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        states, metrics = jax.block_until_ready(compiled(states, keys))
        best, best_cpu = min(best, time.perf_counter() - start), min(best_cpu, time.process_time() - start_cpu)
    assert all(np.isfinite(np.asarray(m["critic_loss"])).all() for m in metrics.values())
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
    parser.add_argument("--together", action="store_true",
                        help="also time every algorithm's update in one loop body (the lever of fusing a group's "
                             "updates), beside the sum of their own loops'")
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
    configs = {name: dataclasses.replace(algorithms.get(name), hidden=hidden, replay=dataclasses.replace(
        algorithms.get(name).replay, capacity=args.capacity, batch_size=args.batch)) for name in names}
    groups = [[name] for name in names] + ([names] if args.together and len(names) > 1 else [])
    rows = []
    for n_seeds in seed_counts:
        for group in groups:
            label = "+".join(group)
            row = dict(algorithm=label, **bench({a: configs[a] for a in group}, n_seeds, args.steps, args.repeats))
            if len(group) > 1:  # the lever: one loop of all updates against each algorithm's own loop, summed
                own = sum(r["ms_per_update"] for r in rows if r["seeds"] == n_seeds and r["algorithm"] in group)
                row["ms_in_own_loops"], row["speedup_over_own_loops"] = own, own / row["ms_per_update"]
            rows.append(row)
            print(f"{label:16s} {n_seeds:5d} {row['ms_per_update']:10.3f} {row['cpu_ms_per_update']:8.2f} "
                  f"{row['updates_per_s']:10.1f} {row['seed_updates_per_s']:15.1f} {row['compile_s']:10.1f}"
                  + (f"   {row['speedup_over_own_loops']:.2f}x their own loops' {row['ms_in_own_loops']:.3f} ms"
                     if len(group) > 1 else ""), flush=True)
    common.write_report(args.out, args, rows)


if __name__ == "__main__":
    main()
