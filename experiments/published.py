"""robosuite-benchmark's published SAC returns (Panda, OSC_POSE), read from the progress.csv files committed in
github.com/ARISE-Initiative/robosuite-benchmark (nothing read off a plot):

    python -m experiments.published CHECKOUT OUT.json    # CHECKOUT: a clone (or bare git dir) of that repository

It reads the commit at CHECKOUT's HEAD through git, so the JSON names exactly what it read. Each of that
repository's runs ``runs/<Task>-Panda-OSC-POSE-SEED<n>/<name>/`` holds rlkit's log ``progress.csv`` (one row per
epoch) and its configuration ``variant.json`` (checked here: SAC, Panda, OSC_POSE, the task). The columns:

- RETURN ``evaluation/Returns Mean``: the mean return of the epoch's evaluation episodes (the deterministic policy,
  ``evaluation/Num Paths`` = 5 episodes of 500 steps); what the repository's notebooks/create_plots.ipynb plots.
- STEP ``exploration/num steps total``: environment steps collected for training by the end of the epoch. rlkit
  evaluates at the start of an epoch, so a row's evaluated policy was trained on the previous row's steps.

For each task and seed, OUT.json holds the file's path, the return of the last row at most 250,000 steps and of
the last row, each with its step and epoch; ``summary`` gives mean ± std over seeds for ``experiments.report``.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import os
import re
import subprocess
import sys

import numpy as np

REPOSITORY = "github.com/ARISE-Initiative/robosuite-benchmark"
ROBOT, CONTROLLER, ALGORITHM = "Panda", "OSC_POSE", "SAC"
TASKS = ("Lift", "Door")
STEP, RETURN, EPISODES, EPOCH = ("exploration/num steps total", "evaluation/Returns Mean", "evaluation/Num Paths",
                                 "Epoch")
AT_MOST_STEPS = 250_000
DEFAULT_JSON = os.path.join(os.path.dirname(__file__), "results", "robosuite_benchmark_sac.json")


def progress_paths(names: list[str], task: str) -> dict[int, str]:
    """seed -> path of ``task``'s Panda OSC_POSE progress.csv among the repository's file ``names``."""
    pattern = re.compile(rf"runs/{task}-{ROBOT}-{CONTROLLER.replace('_', '-')}-SEED(\d+)/[^/]+/progress\.csv")
    matches = [(int(m.group(1)), n) for n in names if (m := pattern.fullmatch(n))]
    return dict(sorted(matches))


def check_variant(variant: dict, task: str, path: str) -> None:
    """ValueError unless the run's variant.json is SAC on ``task`` with Panda and OSC_POSE."""
    env = variant.get("eval_environment_kwargs", {})
    found = (variant.get("algorithm"), env.get("env_name"), env.get("robots"), env.get("controller"))
    if found != (ALGORITHM, task, [ROBOT], CONTROLLER):
        raise ValueError(f"{path}: expected {(ALGORITHM, task, [ROBOT], CONTROLLER)}, its variant.json has {found}")


def evaluation(row: dict) -> dict:
    return {"step": int(row[STEP]), "epoch": int(row[EPOCH]), "return": float(row[RETURN]),
            "episodes": int(row[EPISODES])}


def seed_record(progress_csv: str, path: str, at_most: int = AT_MOST_STEPS) -> dict:
    """The file's path, its evaluation in the last row at most ``at_most`` steps and in its last row."""
    rows = list(csv.DictReader(io.StringIO(progress_csv)))
    missing = [c for c in (STEP, RETURN, EPISODES, EPOCH) if rows and c not in rows[0]]
    if not rows or missing:
        raise ValueError(f"{path}: no rows or no columns {missing} in its progress.csv")
    early = [r for r in rows if int(r[STEP]) <= at_most]
    if not early:
        raise ValueError(f"{path}: no row at most {at_most:,} steps (its first is at {int(rows[0][STEP]):,})")
    return {"path": path, "at_most_steps": evaluation(early[-1]), "end": evaluation(rows[-1])}


def git(checkout: str, *args: str) -> str:
    done = subprocess.run(["git", "-C", checkout, *args], capture_output=True, text=True)
    if done.returncode:
        raise ValueError(f"{checkout}: git {' '.join(args)} failed: {' '.join(done.stderr.split())}")
    return done.stdout


def build(checkout: str, tasks=TASKS) -> dict:
    """The JSON's content, read from the commit at HEAD of ``checkout``."""
    commit = git(checkout, "rev-parse", "HEAD").strip()
    names = git(checkout, "ls-tree", "-r", "--name-only", "HEAD").splitlines()
    per_task = {}
    for task in tasks:
        paths = progress_paths(names, task)
        if not paths:
            raise ValueError(f"{checkout}: no runs/{task}-{ROBOT}-OSC-POSE-SEED*/*/progress.csv at {commit}")
        per_task[task] = {}
        for seed, path in paths.items():
            check_variant(json.loads(git(checkout, "show", f"HEAD:{os.path.dirname(path)}/variant.json")), task, path)
            per_task[task][str(seed)] = seed_record(git(checkout, "show", f"HEAD:{path}"), path)
    return {"repository": REPOSITORY, "commit": commit, "algorithm": ALGORITHM, "robot": ROBOT,
            "controller": CONTROLLER, "columns": {"step": STEP, "return": RETURN, "episodes": EPISODES,
                                                  "epoch": EPOCH},
            "at_most_steps": AT_MOST_STEPS, "tasks": per_task}


def load(path: str = DEFAULT_JSON) -> dict:
    with open(path) as f:
        return json.load(f)


def summary(data: dict, task: str) -> dict:
    """For ``key`` in ("at_most_steps", "end"): (mean, std) of the seeds' returns and their (lowest, highest) step;
    plus the seed count and the episodes of each evaluation."""
    seeds = data["tasks"][task].values()
    out = {"seeds": len(seeds), "episodes": sorted({s[k]["episodes"] for s in seeds for k in ("at_most_steps", "end")})}
    for key in ("at_most_steps", "end"):
        returns = np.array([s[key]["return"] for s in seeds])
        steps = [s[key]["step"] for s in seeds]
        out[key] = {"mean": float(returns.mean()), "std": float(returns.std()), "steps": (min(steps), max(steps))}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                     prog="python -m experiments.published")
    parser.add_argument("checkout", help="a clone (or bare git dir) of robosuite-benchmark")
    parser.add_argument("out", help="the JSON to write, e.g. experiments/results/robosuite_benchmark_sac.json")
    args = parser.parse_args(argv)
    try:
        data = build(args.checkout)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    with open(args.out, "w") as f:
        json.dump(data, f, indent=1)
        f.write("\n")
    for task in data["tasks"]:
        s = summary(data, task)
        print(f"{task}: {s['seeds']} seeds, at <= {AT_MOST_STEPS:,} steps {s['at_most_steps']['mean']:.2f} ± "
              f"{s['at_most_steps']['std']:.2f}, at the end {s['end']['mean']:.2f} ± {s['end']['std']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
