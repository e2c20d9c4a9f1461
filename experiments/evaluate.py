"""Evaluate a run's trained policies (its last checkpoint) in robosuite itself, and add that column to table.md.

    python -m experiments.evaluate RUN_DIR --backend robosuite [--episodes 10] [--workers N]
    python -m experiments.evaluate RUN_DIR/policies/dspear_seed0.policy [--episodes 10]   # one exported policy

Each algorithm's every seed plays ``--episodes`` deterministic episodes; returns go to RUN_DIR/robosuite_eval.csv
(same layout as eval_episodes.csv) and the report is rewritten with a "(robosuite)" column beside ours. The
episodes are spread over ``--workers`` processes (default: every core; ``dspear_jax.host_workers``, the training
loop's mechanism), each with its own robosuite and JAX on the CPU, so a GPU machine's CPU cores evaluate a table
while its GPU stays free.
``--backend mjx`` replays the same evaluation in MJX (a check of the checkpoint) and prints it.
The run may have been trained on either backend: its checkpoint is read with the program that wrote it.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import json
import os
import sys

import jax
import numpy as np

from dspear_jax import checkpoint, host_workers, policy
from experiments import cli, render, report
from experiments.logs import EPISODE_FIELDS


def load_policies(run_dir: str):
    """(args, program, runs at the last checkpoint, steps trained) of a run directory."""
    with open(os.path.join(run_dir, "config.json")) as f:
        args = cli.RunArgs(**json.load(f)["args"])
    ckpt_dir = os.path.join(run_dir, cli.CHECKPOINT_DIR)
    # The backend that trained the run (config.json's, "auto" resolved then): the checkpoint's layout is its.
    with open(os.path.join(run_dir, "config.json")) as f:
        backend = json.load(f).get("backend", "mjx")
    program = cli.restoring_runner(dataclasses.replace(args, backend=backend, devices=0), ckpt_dir)
    runs, host = checkpoint.restore(ckpt_dir, program.template())
    return args, program, runs, host["chunks_done"] * args.eval_every


def host_returns(program, runs, pairs, make_env, episodes: int, workers: int) -> list[list[float]]:
    """Each (label, algo, run, seed) of ``pairs``: its policy's deterministic returns over ``episodes`` episodes on
    host envs made by ``make_env``, played over ``workers`` processes (1: in this one; ``make_env`` picklable:
    the workers are spawned, ``dspear_jax.host_workers``), every episode on whichever worker is free."""
    policies = [policy.from_train_state(program.trainers[algo].learner_config,
                                        jax.tree.map(lambda x, r=run: x[r], runs[algo].learner),
                                        obs_size=program.env.observation_size) for _, algo, run, _ in pairs]
    keys = [(i, np.asarray(render.episode_key(seed, e))) for i, (*_, seed) in enumerate(pairs) for e in range(episodes)]
    with host_workers.open_envs(make_env, [0], min(workers, len(keys))) as envs:
        played = envs.groups[0].evaluate(policies, keys)
    return played.returns.reshape(len(pairs), episodes).tolist()


def evaluate_policy_file(path: str, backend: str, episodes: int) -> int:
    """Play an exported policy's deterministic episodes (seeded as a run's evaluation of its seed) and print them."""
    import envs

    try:
        pi = policy.load(path)
    except (ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    env = envs.make(pi.meta["task"], backend=backend)
    seed = int(pi.meta.get("seed", 0))
    step = jax.jit(env.step) if backend == "mjx" else env.step
    returns = [float(host_workers.play_episode(env, pi.act, render.episode_key(seed, e), step)[0]) for e in range(episodes)]
    print(f"{backend} {pi.meta.get('algorithm')} seed {seed} ({path}): mean return {np.mean(returns):.2f} over "
          f"{episodes} episodes: {', '.join(f'{r:.2f}' for r in returns)}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir")
    parser.add_argument("--backend", choices=("robosuite", "mjx"), default="robosuite")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--workers", type=int, default=0,
                        help="processes for the robosuite episodes (0 = one per core, 1 = in this process)")
    a = parser.parse_args(argv)
    if a.episodes < 1 or a.workers < 0:
        print(f"error: --episodes must be >= 1 and --workers >= 0, got {a.episodes} and {a.workers}",
              file=sys.stderr)
        return 2
    if os.path.isfile(a.run_dir):  # an exported policy (dspear_jax.policy): its returns, printed
        return evaluate_policy_file(a.run_dir, a.backend, a.episodes)
    if not checkpoint.exists(os.path.join(a.run_dir, cli.CHECKPOINT_DIR)):
        print(f"error: {a.run_dir} has no checkpoint to evaluate", file=sys.stderr)
        return 2
    args, program, runs, step = load_policies(a.run_dir)
    pairs = [(label, algo, first + i, args.seed + i) for label, (algo, first) in program.groups.items()
             for i in range(args.seeds)]
    if a.backend == "robosuite":
        import envs

        results = host_returns(program, runs, pairs, functools.partial(envs.make, args.env, backend="robosuite"),
                               a.episodes, a.workers or os.cpu_count() or 1)
    else:
        results = [np.asarray(jax.jit(program.trainers[algo].evaluate)(
            jax.tree.map(lambda x, r=run: x[r], runs[algo].learner), jax.random.PRNGKey(seed))[0])
            for _, algo, run, seed in pairs]
    rows = []
    for (label, _, _, seed), returns in zip(pairs, results):
        rows += [{"step": step, "algo": label, "seed": seed, "episode": e, "return": float(r)}
                 for e, r in enumerate(returns)]
        print(f"{a.backend} {label} seed {seed}: mean return {np.mean(returns):.2f}")
    if a.backend == "robosuite":
        with open(os.path.join(a.run_dir, report.ROBOSUITE_CSV), "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EPISODE_FIELDS)
            w.writeheader()
            w.writerows(rows)
        report.write_report(a.run_dir)
        print(open(os.path.join(a.run_dir, "table.md")).read())
    return 0


if __name__ == "__main__":
    sys.exit(main())
