"""Evaluation episodes on C MuJoCo: played one after another on one env against side by side on one batch env.

    python -m benchmarks.evaluation [--tasks Lift,Door] [--episodes 10] [--horizon 500] [--out FILE]

Each task's committed D-SPEAR policy (seed 0, trained in robosuite: ``POLICIES``) plays ``--episodes`` episodes of
``--horizon`` steps from the evaluation keys of its seed, in this process: ``episodes.play_episode`` on one native
env (``envs.native.Factory()``, what evaluations played before batches) and ``episodes.play_lockstep`` on
``make_batch(episodes)`` (``host_workers``' evaluation of envs that batch). Both are timed after a warm-up episode
that compiles their batch sizes' functions. Reported: env-steps per second of wall and of process CPU time, the
ratio, and the largest relative difference of the two ways' returns (the last float bits that a batch's compiled
functions may round otherwise). Prints a table and writes JSON (default benchmarks/out/evaluation.json).
"""
from __future__ import annotations

import argparse

from benchmarks.common import write_report
from benchmarks.envs import Timer

POLICIES = {"Lift": "experiments/results/cpu_lift_30k/policies/dspear_seed0.policy",
            "Door": "experiments/results/cpu_door_30k/policies/dspear_seed0.policy"}


def bench(task: str, n_episodes: int, horizon: int) -> list[dict]:
    import numpy as np

    from dspear_jax import episodes, policy
    from envs.native import Factory
    from envs.task import EnvConfig

    pi = policy.load(POLICIES[task])
    factory = Factory(task, EnvConfig(horizon=horizon))
    keys = list(np.asarray(episodes.evaluation_keys(int(pi.meta.get("seed", 0)), n_episodes)))
    alone_env, batch = factory(), factory.make_batch(n_episodes)
    episodes.play_episode(alone_env, pi.act, keys[0])  # warm-up: compiles a batch of one's functions
    episodes.play_lockstep(batch, [pi.act] * n_episodes, keys)  # and the batch's
    with Timer() as alone_timer:
        alone = [episodes.play_episode(alone_env, pi.act, key) for key in keys]
    with Timer() as together_timer:
        together = episodes.play_lockstep(batch, [pi.act] * n_episodes, keys)
    steps = sum(p.steps for p in alone)
    returns_alone = np.array([p.total for p in alone], np.float64)
    gap = np.max(np.abs(np.array([p.total for p in together]) - returns_alone) / np.maximum(np.abs(returns_alone), 1e-6))
    rows = []
    for way, timer, played in (("one after another", alone_timer, alone), ("side by side", together_timer, together)):
        rows.append(dict(task=task, way=way, episodes=n_episodes, env_steps=steps, wall_s=timer.wall,
                         cpu_s=timer.cpu, env_steps_per_s=steps / timer.wall, env_steps_per_cpu_s=steps / timer.cpu,
                         mean_return=float(np.mean([p.total for p in played]))))
    rows[1]["speedup"] = rows[1]["env_steps_per_s"] / rows[0]["env_steps_per_s"]
    rows[1]["cpu_speedup"] = rows[1]["env_steps_per_cpu_s"] / rows[0]["env_steps_per_cpu_s"]
    rows[1]["max_relative_return_gap"] = float(gap)
    return rows


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.evaluation",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="Lift,Door", help="comma-separated tasks")
    parser.add_argument("--episodes", type=int, default=10, help="episodes each way (the programs evaluate 10)")
    parser.add_argument("--horizon", type=int, default=500, help="steps an episode (the tasks' horizon: 500)")
    parser.add_argument("--out", default="benchmarks/out/evaluation.json")
    args = parser.parse_args(argv)
    tasks = args.tasks.split(",")
    for task in tasks:
        if task not in POLICIES:
            parser.error(f"unknown task {task!r}; valid: {', '.join(POLICIES)}")
    if args.episodes < 1 or args.horizon < 1:
        parser.error("--episodes and --horizon must be at least 1")
    print(f"{'task':<6}{'way':<19}{'episodes':>9}{'env-steps/s':>13}{'per CPU-s':>11}{'x':>7}{'return':>9}"
          f"{'gap':>9}")
    rows = []
    for task in tasks:
        for row in bench(task, args.episodes, args.horizon):
            print(f"{row['task']:<6}{row['way']:<19}{row['episodes']:>9}{row['env_steps_per_s']:>13.1f}"
                  f"{row['env_steps_per_cpu_s']:>11.1f}{row.get('speedup', 1.0):>7.2f}{row['mean_return']:>9.2f}"
                  f"{row.get('max_relative_return_gap', 0.0):>9.1e}", flush=True)
            rows.append(row)
    write_report(args.out, args, rows)
    return rows


if __name__ == "__main__":
    main()
