"""The CPU main job against worker processes: host-stepped robosuite training with its envs over N workers.

    python -m benchmarks.workers [--env Lift] [--seeds 5] [--k 1] [--steps 100] [--repeats 5] [--workers 0,1,2]

For each worker count a ``benchmarks.train.HostJob`` (the CLI's ``HostSteppedRunner``: ``--seeds`` runs of ``--k``
robosuite envs each, the replay filled past warm-up, the update compiled), its envs in this process (0) or over
N spawned workers (1: one worker holding every env, the pipe's cost without parallelism); default counts 0, 1,
... os.cpu_count(). All jobs are open at once and timed in turn, round after round (``--repeats`` blocks of
``--steps`` env steps per run with learning, then ``--eval-repeats`` evaluations of ``--eval-episodes``
deterministic episodes per run), so that the load of a shared machine, which drifts, weighs on every count
alike; medians are reported. Also the round trip alone: a step of as many no-op envs (a robosuite-sized
payload) over the same workers. Prints seed-env-steps/s and evaluation seconds with their ratios to workers=0
and the load average; writes JSON.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import time
import types

import numpy as np

OBS_SIZE, ACTION_SIZE = 42, 4  # robosuite Lift's


class NoOpEnv:
    """An env that does nothing, with robosuite Lift's sizes: what a step costs besides the simulation."""

    observation_size, action_size, horizon = OBS_SIZE, ACTION_SIZE, 500

    def reset(self, key):
        obs = np.zeros(OBS_SIZE, np.float32)
        return types.SimpleNamespace(obs=obs, reward=0.0, done=0.0, truncated=0.0, info={"final_obs": obs},
                                     metrics={})

    def step(self, state, action):
        return state


def round_trip_ms(n_envs: int, workers: int, steps: int = 2000) -> float:
    """Milliseconds per step of ``n_envs`` no-op envs over ``workers`` processes (0: in this process)."""
    from dspear_jax import host_workers

    with host_workers.open_envs(NoOpEnv, [n_envs], workers) as envs:
        bank = envs.banks[0]
        bank.reset(np.zeros((n_envs, 2), np.uint32))  # waits for the workers to start
        actions = np.zeros((n_envs, ACTION_SIZE), np.float32)
        t0 = time.perf_counter()
        for _ in range(steps):
            bank.step(actions)
        return 1e3 * (time.perf_counter() - t0) / steps


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.workers",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Lift", choices=("Lift", "Door"))
    parser.add_argument("--algo", default="dspear")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--k", type=int, default=1, help="envs per seed")
    parser.add_argument("--steps", type=int, default=100, help="env steps per run with learning in a timed block")
    parser.add_argument("--repeats", type=int, default=5, help="timed blocks per worker count")
    parser.add_argument("--eval-episodes", type=int, default=1, help="episodes per run of a timed evaluation")
    parser.add_argument("--eval-repeats", type=int, default=2, help="timed evaluations per worker count (0: none)")
    parser.add_argument("--workers", default=",".join(str(n) for n in range((os.cpu_count() or 1) + 1)))
    parser.add_argument("--out", default="benchmarks/out/workers.json")
    args = parser.parse_args(argv)
    # Imported here, not at the top: spawned workers import this module again (it is their __main__).
    import statistics

    from benchmarks import common
    from benchmarks.train import HostJob, ints

    counts = ints(args.workers)
    trips = {w: round_trip_ms(args.seeds * args.k, w) for w in counts}
    loads = [os.getloadavg()[0]]
    blocks, evals = {w: [] for w in counts}, {w: [] for w in counts}
    with contextlib.ExitStack() as stack:
        jobs = {}
        for w in counts:
            jobs[w] = HostJob(args.env, args.algo, args.seeds, args.k, args.steps, False, workers=w,
                              eval_episodes=args.eval_episodes)
            stack.callback(jobs[w].close)
        for _ in range(args.repeats):
            for w, job in jobs.items():
                blocks[w].append(job.block())
            loads.append(os.getloadavg()[0])
        for _ in range(args.eval_repeats):
            for w, job in jobs.items():
                evals[w].append(job.evaluate())
            loads.append(os.getloadavg()[0])
    steps = jobs[counts[0]].block_steps
    print(f"robosuite {args.env}, {args.algo}, {args.seeds} seeds x {args.k} env(s), blocks of {steps} steps with "
          f"learning (median of {args.repeats}), evaluations of {args.eval_episodes} episode(s) per run (median of "
          f"{args.eval_repeats}), on {common.machine()['device']}, {os.cpu_count()} cores, 1-minute load average "
          f"{min(loads):.1f}-{max(loads):.1f}")
    print(f"{'workers':>7} {'no-op step ms':>14} {'seed-env-steps/s':>17} {'vs 0':>6} {'eval s':>8} {'vs 0':>6}")
    results = []
    for w in counts:
        block_s = statistics.median(blocks[w])
        r = {"workers": w, "round_trip_ms": trips[w], "block_s": block_s, "blocks_s": blocks[w],
             "compile_s": jobs[w].compile_s, "seed_env_steps_per_s": args.seeds * steps / block_s}
        r["speedup"] = r["seed_env_steps_per_s"] / (results or [r])[0]["seed_env_steps_per_s"]
        line = f"{w:7d} {trips[w]:14.3f} {r['seed_env_steps_per_s']:17.1f} {r['speedup']:5.2f}x"
        if evals[w]:
            r.update(eval_s=statistics.median(evals[w]), evals_s=evals[w])
            r["eval_speedup"] = (results or [r])[0]["eval_s"] / r["eval_s"]
            line += f" {r['eval_s']:8.1f} {r['eval_speedup']:5.2f}x"
        print(line)
        results.append(r)
    common.write_report(args.out, args, {"load_averages": loads, "rows": results})
    return results


if __name__ == "__main__":
    main()
