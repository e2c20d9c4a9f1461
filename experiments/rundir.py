"""A run directory: its layout, its config.json, its policy files, and where a run that stopped resumes.

    RUN_DIR/config.json                      the flags and what the run used (written when it starts)
    RUN_DIR/metrics.csv, eval_episodes.csv   the logs (``experiments.logs``), timing.csv, tb/ (TensorBoard)
    RUN_DIR/checkpoint/                      the newest complete checkpoint (``dspear_jax.checkpoint``)
    RUN_DIR/policies/<label>_seed<s>.policy  each run's actor as of that checkpoint (``dspear_jax.policy``)
    RUN_DIR/robosuite_eval.csv               the policies' returns in robosuite itself (``experiments.evaluate``)
    RUN_DIR/table.md, curves.png, stability.png   the report (``experiments.report``)

Every other module names these files through this one. Policies are written at every checkpoint, so a run stopped
by its time budget or killed has its latest; evaluation and rendering read those files alone (never the replay or
the training computation).
"""
from __future__ import annotations

import contextlib
import glob
import json
import os
import re
import shutil
from typing import Any, Mapping

import jax

from dspear_jax import checkpoint, loop, policy as policy_lib

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; a run directory is then not guarded against a second launch
    fcntl = None

CONFIG = "config.json"
METRICS_CSV = "metrics.csv"
EPISODES_CSV = "eval_episodes.csv"
TIMING_CSV = "timing.csv"
ROBOSUITE_CSV = "robosuite_eval.csv"
TB_DIR = "tb"
CHECKPOINT_DIR = "checkpoint"
POLICY_DIR = "policies"
TABLE_MD, CURVES_PNG, STABILITY_PNG = "table.md", "curves.png", "stability.png"
# What a run writes into its folder (a fresh run into a folder holding any of them is refused unless overwriting).
RUN_FILES = (CONFIG, METRICS_CSV, EPISODES_CSV, TIMING_CSV, ROBOSUITE_CSV, TABLE_MD, CURVES_PNG, STABILITY_PNG,
             TB_DIR, CHECKPOINT_DIR, POLICY_DIR)


def path(run_dir: str, name: str) -> str:
    return os.path.join(run_dir, name)


def checkpoint_dir(run_dir: str) -> str:
    return path(run_dir, CHECKPOINT_DIR)


def read_config(run_dir: str) -> dict:
    """config.json of ``run_dir`` (FileNotFoundError if absent, ValueError if it is not JSON)."""
    with open(path(run_dir, CONFIG)) as f:
        return json.load(f)


def write_config(run_dir: str, config: Mapping[str, Any]) -> None:
    """Write config.json whole or not at all (a kill mid-write leaves the previous one)."""
    target = path(run_dir, CONFIG)
    with open(target + ".tmp", "w") as f:
        json.dump(config, f, indent=2)
    os.replace(target + ".tmp", target)


def checkpointed(run_dir: str) -> bool:
    """Whether ``run_dir`` has a complete checkpoint (a run killed before its first has only config.json)."""
    return checkpoint.exists(checkpoint_dir(run_dir))


def resume_state(run_dir: str) -> loop.ResumeState | None:
    """What the newest complete checkpoint of ``run_dir`` continues from (None: it has none), ``finished`` as its
    config.json counts the run's steps now (a run being extended has more chunks than its checkpoint's)."""
    if not checkpointed(run_dir):
        return None
    args = read_config(run_dir)["args"]
    return loop.resume_state(checkpoint_dir(run_dir), -(-args["steps"] // args["eval_every"]))


def present(run_dir: str) -> list[str]:
    """The run files ``run_dir`` holds (``RUN_FILES`` order)."""
    return [name for name in RUN_FILES if os.path.exists(path(run_dir, name))]


def _tb_records(file: str) -> int:
    """Records of a TensorBoard event file (TFRecord framing: length, its CRC, data, the data's CRC)."""
    count = 0
    with open(file, "rb") as f:
        while len(header := f.read(12)) == 12:
            f.seek(int.from_bytes(header[:8], "little") + 4, os.SEEK_CUR)
            count += 1
    return count


class Busy(RuntimeError):
    """Another launch is writing to the run directory."""


@contextlib.contextmanager
def exclusive(run_dir: str):
    """Hold ``run_dir`` for this launch (created if absent) until the block ends: a lock on the directory, which
    the OS drops when the process ends however it ends, so a stopped launch never keeps it. Raises ``Busy`` while
    another launch (any process, this one included) holds it."""
    os.makedirs(run_dir, exist_ok=True)
    if fcntl is None:
        yield
        return
    fd = os.open(run_dir, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise Busy(f"another launch is writing to {run_dir} right now; wait for it to end (or stop it), or "
                       "choose another --out") from None
        yield
    finally:
        os.close(fd)  # drops the lock


def untrained(run_dir: str) -> bool:
    """Whether ``run_dir`` holds only what a launch writes before its first chunk ends (one stopped while it built
    or compiled): a readable config.json and at most a tb/ of event files holding nothing but their header record.
    Any log, checkpoint, policy, report or other file there makes it a run (False). Ask it while holding the
    directory (``exclusive``), so that the launch that wrote it is known to have stopped."""
    files = present(run_dir)
    if CONFIG not in files or set(files) - {CONFIG, TB_DIR}:
        return False
    try:
        config = read_config(run_dir)
    except ValueError:
        return False
    if not isinstance(config, dict) or "args" not in config:
        return False
    tb = path(run_dir, TB_DIR)
    if TB_DIR not in files:
        return True
    return os.path.isdir(tb) and all(
        name.startswith("events.out.tfevents.") and os.path.isfile(path(tb, name)) and _tb_records(path(tb, name)) <= 1
        for name in os.listdir(tb))


def remove_run(run_dir: str) -> None:
    """Delete the run's files from ``run_dir``; other files there are kept."""
    for name in present(run_dir):
        target = path(run_dir, name)
        shutil.rmtree(target) if os.path.isdir(target) else os.remove(target)


# ----- policies ---------------------------------------------------------------------------------------------------

def policy_filename(label: str, seed: int) -> str:
    """``<label>_seed<seed>.policy`` with the label's characters outside [A-Za-z0-9._-] as "_" (sweep labels)."""
    return f"{re.sub(r'[^A-Za-z0-9._-]+', '_', label).strip('_')}_seed{seed}{policy_lib.SUFFIX}"


def policies_of(runner, learners: Mapping[str, Any], steps: int, task: str) -> list[policy_lib.Policy]:
    """Every (label, seed) policy of a runner's ``learners`` ({algo: TrainState batched over runs, whole on this
    process}) after ``steps`` steps, in the run's order (labels, then seeds); ``meta["index"]`` is that order."""
    out = []
    for label, (algo, first) in runner.labels.items():
        trainer = runner.trainers[algo]
        learner = jax.device_get(learners[algo])
        for i, seed in enumerate(runner.seeds):
            ts = jax.tree.map(lambda x, r=first + i: x[r], learner)
            meta = {"algorithm": label, "learner": algo, "seed": int(seed), "task": task, "steps": int(steps),
                    "index": len(out)}
            out.append(policy_lib.from_train_state(trainer.learner_config, ts,
                                                   obs_size=int(trainer.env.observation_size), meta=meta))
    return out


def write_policies(run_dir: str, policies: list[policy_lib.Policy]) -> list[str]:
    """Each policy to ``RUN_DIR/policies/<label>_seed<s>.policy``, replacing the previous checkpoint's (each file
    is written whole or not at all); returns the paths."""
    paths = [path(path(run_dir, POLICY_DIR), policy_filename(p.meta["algorithm"], p.meta["seed"])) for p in policies]
    for pi, target in zip(policies, paths):
        pi.save(target, overwrite=True)
    return paths


def read_policies(run_dir: str) -> list[policy_lib.Policy]:
    """Every policy a run wrote, in the run's order (labels, then seeds); a one-line FileNotFoundError if none."""
    files = sorted(glob.glob(path(path(run_dir, POLICY_DIR), "*" + policy_lib.SUFFIX)))
    if not files:
        what = "a run that has not reached its first checkpoint" if os.path.isfile(path(run_dir, CONFIG)) else \
            "not a run directory"
        raise FileNotFoundError(f"{run_dir} has no policies ({path(run_dir, POLICY_DIR)}/*{policy_lib.SUFFIX}): "
                                f"{what}; a run writes them at every checkpoint")
    policies = [policy_lib.load(f) for f in files]
    return sorted(policies, key=lambda p: p.meta.get("index", len(files)))  # stable: unindexed ones by file name
