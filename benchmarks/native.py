"""Native C MuJoCo backend throughput and memory per env, with robosuite side by side in the same run.

    python -m benchmarks.native [--envs 1,100,1000] [--tasks Lift,Door] [--env-steps 2000] [--robosuite-steps 200]
                                [--no-robosuite] [--out FILE]

Native (``envs.native.NativeEnv``): one batch of N envs, fresh uniform random actions each step, timed after a
compile-and-warm-up step; about ``--env-steps`` env-steps per batch size (at least 5 control steps). robosuite:
one ``envs.robosuite_env.RobosuiteEnv`` in a host loop. Both report env-steps per second of wall time and per
second of process CPU time (all threads: the per-core rate, steadier on a shared machine), and the resident
memory the process grew by per env: each row runs in a fresh process; native's growth is the batch's (built,
reset, stepped, its batched functions compiled: an upper bound) after the shared task is built, robosuite's that of a
second env. Prints a table and writes JSON (default benchmarks/out/native.json).
"""
from __future__ import annotations

import argparse
import multiprocessing
import resource

import jax
import numpy as np

from benchmarks.common import write_report
from benchmarks.envs import Timer


def rss_bytes() -> int:
    """This process's resident memory now (Linux /proc; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize()
    except OSError:
        return 0


def _row(task: str, backend: str, n_envs: int, steps: int, timer: Timer, grown: int) -> dict:
    return dict(task=task, backend=backend, n_envs=n_envs, steps=steps, **timer.rates(steps, n_envs),
                env_steps_per_cpu_s=n_envs * steps / timer.cpu, rss_mb_per_env=grown / n_envs / 1e6)


def bench_native(task: str, n_envs: int, env_steps: int) -> dict:
    from envs import make, native

    native.shared_task(task)  # the scene and model, shared by every env: not an env's cost
    before = rss_bytes()
    env = make(task, backend="mujoco", n=n_envs)
    env.reset(np.asarray(jax.random.split(jax.random.PRNGKey(0), n_envs)))
    rng = np.random.default_rng(0)
    env.step(rng.uniform(-1.0, 1.0, (n_envs, env.action_size)))  # compiles this batch size's batched functions
    steps = max(5, env_steps // n_envs)
    actions = rng.uniform(-1.0, 1.0, (steps, n_envs, env.action_size)).astype(np.float32)
    with Timer() as timer:
        for action in actions:
            env.step(action)
    return _row(task, "mujoco (native)", n_envs, steps, timer, rss_bytes() - before)


def bench_robosuite(task: str, steps: int) -> dict:
    from envs.robosuite_env import RobosuiteEnv

    RobosuiteEnv(task)  # robosuite's imports and caches: the second env's growth is what one env costs
    before = rss_bytes()
    env = RobosuiteEnv(task)
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (steps + 10, env.action_size))
    state = env.reset(jax.random.PRNGKey(0))
    for action in actions[:10]:  # robosuite's first steps are slower
        state = env.step(state, action)
    with Timer() as timer:
        for action in actions[10:]:
            state = env.step(state, action)
    return _row(task, "robosuite (RobosuiteEnv)", 1, steps, timer, rss_bytes() - before)


def in_fresh_process(measure, *args) -> dict:
    """``measure(*args)`` in a spawned process, so that no row reuses memory another freed (RSS growth per row)."""
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        return pool.apply(measure, args)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.native",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="1,100,1000", help="comma-separated native batch sizes")
    parser.add_argument("--tasks", default="Lift,Door", help="comma-separated tasks")
    parser.add_argument("--env-steps", type=int, default=2000, help="timed env-steps per native batch size")
    parser.add_argument("--robosuite-steps", type=int, default=200, help="timed robosuite control steps")
    parser.add_argument("--no-robosuite", action="store_true", help="skip the robosuite measurement")
    parser.add_argument("--out", default="benchmarks/out/native.json")
    args = parser.parse_args(argv)
    tasks, sizes = args.tasks.split(","), [int(n) for n in args.envs.split(",")]
    for task in tasks:
        if task not in ("Lift", "Door"):
            parser.error(f"unknown task {task!r}; valid: Lift, Door")
    print(f"{'task':<6}{'backend':<26}{'envs':>6}{'ms/step':>10}{'env-steps/s':>13}{'per CPU-s':>11}"
          f"{'MB/env':>9}{'x robosuite':>13}")
    rows = []
    for task in tasks:
        reference = None if args.no_robosuite else in_fresh_process(bench_robosuite, task, args.robosuite_steps)
        measures = ([lambda: reference] if reference else []) + [
            lambda n=n: in_fresh_process(bench_native, task, n, args.env_steps) for n in sizes]
        for measure in measures:
            row = measure()
            if reference:
                row["per_core_vs_robosuite"] = row["env_steps_per_cpu_s"] / reference["env_steps_per_cpu_s"]
            print(f"{row['task']:<6}{row['backend']:<26}{row['n_envs']:>6}{row['ms_per_step']:>10.2f}"
                  f"{row['env_steps_per_s']:>13.1f}{row['env_steps_per_cpu_s']:>11.1f}{row['rss_mb_per_env']:>9.2f}"
                  f"{row.get('per_core_vs_robosuite', float('nan')):>13.2f}", flush=True)
            rows.append(row)
    write_report(args.out, args, rows)
    return rows


if __name__ == "__main__":
    main()
