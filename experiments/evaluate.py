"""Evaluate a run's trained policies (its last checkpoint) in robosuite itself, and add that column to table.md.

    python -m experiments.evaluate RUN_DIR --backend robosuite [--episodes 10] [--workers N]
    python -m experiments.evaluate RUN_DIR/policies/dspear_seed0.policy [--episodes 10]   # one exported policy

Each algorithm's every seed plays ``--episodes`` deterministic episodes; returns go to RUN_DIR/robosuite_eval.csv
(same layout as eval_episodes.csv) and the report is rewritten with a "(robosuite)" column beside ours. The
(algorithm, seed) pairs are spread over ``--workers`` processes (default: every core), each with its own
robosuite and JAX on the CPU, so a GPU machine's CPU cores evaluate a table while its GPU stays free.
``--backend mjx`` replays the same evaluation in MJX (a check of the checkpoint) and prints it.
The run may have been trained on either backend: its checkpoint is read with the program that wrote it.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import csv
import dataclasses
import functools
import json
import multiprocessing
import os
import sys

import jax
import numpy as np

from dspear_jax import checkpoint, learners, policy
from experiments import cli, report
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


def robosuite_returns(env, act, learner, episodes: int, seed: int) -> list[float]:
    """Deterministic episode returns of one seed's policy on a host-stepped (robosuite) environment."""
    policy = jax.jit(lambda obs: act(learner, obs, jax.random.PRNGKey(0), True))
    returns = []
    for e in range(episodes):
        state = env.reset(jax.random.PRNGKey(10_000 * seed + e))
        total = 0.0
        for _ in range(env.horizon):
            state = env.step(state, np.asarray(policy(np.asarray(state.obs, np.float32))))
            total += float(state.reward)
            if float(state.done):
                break
        returns.append(total)
    return returns


def _cpu_worker() -> None:
    """A worker's JAX runs on the CPU: the policies are small, and the GPU belongs to the parent (or nobody)."""
    jax.config.update("jax_platforms", "cpu")


def _host_job(job) -> list[float]:
    """One (algorithm, seed): its policy's returns over ``episodes`` episodes of ``make_env()`` (in a worker)."""
    make_env, config, learner, episodes, seed = job
    return robosuite_returns(make_env(), learners.make_policy(config), learner, episodes, seed)


def host_returns(program, runs, pairs, make_env, episodes: int, workers: int) -> list[list[float]]:
    """Each (label, algo, run, seed) of ``pairs``: its policy's returns on host envs made by ``make_env`` (picklable:
    the workers are fresh processes), over ``workers`` processes (1: in this one)."""
    jobs = [(make_env, program.trainers[algo].learner_config,
             jax.device_get(jax.tree.map(lambda x, r=run: x[r], runs[algo].learner)), episodes, seed)
            for _, algo, run, seed in pairs]
    workers = min(workers, len(jobs))
    if workers <= 1:
        return [_host_job(job) for job in jobs]
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                                initializer=_cpu_worker) as pool:
        return list(pool.map(_host_job, jobs))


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
    returns = []
    for e in range(episodes):
        state, total = env.reset(jax.random.PRNGKey(10_000 * seed + e)), 0.0
        step = jax.jit(env.step) if backend == "mjx" else env.step
        for _ in range(env.horizon):
            state = step(state, pi.act(np.asarray(state.obs, np.float32)))
            total += float(state.reward)
            if float(state.done):
                break
        returns.append(total)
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
