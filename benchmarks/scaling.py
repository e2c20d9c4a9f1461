"""Scaling over devices: one task's fused computation (algorithms × seeds) on meshes of 1, 2, 4, ... devices.

    python -m benchmarks.scaling --env Lift --algos dspear,sac,td3,ddpg --seeds 5 --devices 1,2,4,8
    XLA_FLAGS=--xla_force_host_platform_device_count=4 python -m benchmarks.scaling --devices 1,2,4   # CPU check

For each device count it builds the CLI's own runner (``experiments.cli.build_runner``, ``--devices N``: the same code
a training run uses, seeds padded to fill every device), runs the first chunk (warm-up, and compilation), then
times ``--repeats`` chunks of ``--chunk`` steps with one update per step. Rate = algorithms × seeds × steps /
seconds (padding runs not counted). Prints a table with runs/s per device and the speed-up over the first row,
and writes JSON (``--out``).
"""
from __future__ import annotations

import argparse
import time

import jax

from benchmarks import common
from benchmarks.train import ints
from experiments import cli
from experiments.run_args import RunArgs


def measure(args, n_devices: int) -> dict:
    run_args = RunArgs(env=args.env, algo=args.algos, seeds=args.seeds, steps=args.chunk * (args.repeats + 1),
                       warmup=args.chunk, envs_per_seed=args.k, eval_every=args.chunk,
                       eval_episodes=args.eval_episodes, backend="mjx", devices=n_devices, progress=False)
    run_args.validate()
    runner = cli.build_runner(run_args)
    t0 = time.perf_counter()
    runs, logs, _ = runner.chunk(runner.init(), 0)
    jax.block_until_ready(logs)
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for c in range(1, args.repeats + 1):
        runs, logs, _ = runner.chunk(runs, c * args.chunk)
    jax.block_until_ready(logs)
    chunk_s = (time.perf_counter() - t0) / args.repeats
    runs_counted = len(runner.algos) * args.seeds
    return {"devices": len(runner.mesh.devices), "runs": runs_counted,
            "runs_padded": len(runner.algos) * runner.n_runs, "first_chunk_s": first_s, "chunk_s": chunk_s,
            "seed_env_steps_per_s": runs_counted * args.chunk / chunk_s}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.scaling",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Lift", choices=("Lift", "Door"))
    parser.add_argument("--algos", default="dspear,sac,td3,ddpg")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--devices", default="1,2,4,8", help="device counts (those above the machine's are skipped)")
    parser.add_argument("--k", type=int, default=1, help="envs per seed")
    parser.add_argument("--chunk", type=int, default=2000, help="environment steps per run per timed chunk")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", default="benchmarks/out/scaling.json")
    args = parser.parse_args(argv)

    available = len(jax.devices())
    counts = [n for n in ints(args.devices) if n <= available]
    if not counts:
        raise SystemExit(f"--devices {args.devices}: this machine has {available} device(s)")
    device = jax.devices()[0]
    print(f"{args.algos} × {args.seeds} seeds on {args.env}, K={args.k}, {available} × "
          f"{device.platform}:{device.device_kind}")
    print(f"{'devices':>7s} {'runs':>5s} {'padded':>6s} {'first chunk s':>13s} {'chunk s':>8s} "
          f"{'seed-env-steps/s':>17s} {'per device':>10s} {'speed-up':>8s}")
    results = []
    for n in counts:
        r = measure(args, n)
        r["speedup"] = r["seed_env_steps_per_s"] / (results[0]["seed_env_steps_per_s"] if results
                                                    else r["seed_env_steps_per_s"])
        results.append(r)
        print(f"{r['devices']:7d} {r['runs']:5d} {r['runs_padded']:6d} {r['first_chunk_s']:13.1f} "
              f"{r['chunk_s']:8.2f} {r['seed_env_steps_per_s']:17.1f} "
              f"{r['seed_env_steps_per_s'] / r['devices']:10.1f} {r['speedup']:8.2f}", flush=True)
    common.write_report(args.out, args, results)


if __name__ == "__main__":
    main()
