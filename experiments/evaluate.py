"""Evaluate a run's trained policies (its last checkpoint) in robosuite itself, and add that column to table.md.

    python -m experiments.evaluate RUN_DIR --backend robosuite [--episodes 10]

Each algorithm's every seed plays ``--episodes`` deterministic episodes; returns go to RUN_DIR/robosuite_eval.csv
(same layout as eval_episodes.csv) and the report is rewritten with a "(robosuite)" column beside ours.
``--backend mjx`` replays the same evaluation in MJX (a check of the checkpoint) and prints it.
"""
from __future__ import annotations

import argparse
import dataclasses
import csv
import json
import os
import sys

import jax
import numpy as np

from dspear_jax import checkpoint
from experiments import cli, report
from experiments.logs import EPISODE_FIELDS


def load_policies(run_dir: str):
    """(args, program, runs at the last checkpoint, steps trained) of a run directory."""
    with open(os.path.join(run_dir, "config.json")) as f:
        args = cli.RunArgs(**json.load(f)["args"])
    ckpt_dir = os.path.join(run_dir, cli.CHECKPOINT_DIR)
    program = cli.Program.restoring(dataclasses.replace(args, backend="mjx", devices=0), ckpt_dir)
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir")
    parser.add_argument("--backend", choices=("robosuite", "mjx"), default="robosuite")
    parser.add_argument("--episodes", type=int, default=10)
    a = parser.parse_args(argv)
    if not checkpoint.exists(os.path.join(a.run_dir, cli.CHECKPOINT_DIR)):
        print(f"error: {a.run_dir} has no checkpoint to evaluate", file=sys.stderr)
        return 2
    args, program, runs, step = load_policies(a.run_dir)
    rows = []
    if a.backend == "robosuite":
        import envs

        env = envs.make(args.env, backend="robosuite")
    for label, (algo, first) in program.groups.items():
        trainer = program.trainers[algo]
        for i in range(args.seeds):
            learner = jax.tree.map(lambda x: x[first + i], runs[algo].learner)
            if a.backend == "robosuite":
                returns = robosuite_returns(env, trainer.act, learner, a.episodes, args.seed + i)
            else:
                returns = np.asarray(jax.jit(trainer.evaluate)(learner, jax.random.PRNGKey(args.seed + i))[0])
            rows += [{"step": step, "algo": label, "seed": args.seed + i, "episode": e, "return": float(r)}
                     for e, r in enumerate(returns)]
            print(f"{a.backend} {label} seed {args.seed + i}: mean return {np.mean(returns):.2f}")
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
