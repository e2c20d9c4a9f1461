"""Resuming a run and claiming its folder: the flags a resumed run keeps and those a launch may change, the saved
flags of a run folder, the physics a resumed run simulates with, and whether a fresh run may take an --out.
"""
from __future__ import annotations

import dataclasses
import os
import sys

from envs.scene import PhysicsConfig
from experiments import rundir
from experiments.run_args import RunArgs, UsageError


# Flags a resumed run takes from this launch: they change how it runs now, not what it computes.
LAUNCH_FLAGS = ("resume", "overwrite", "progress", "time_budget", "drain_on_stop", "checkpoint_every",
                "checkpoint_minutes", "devices", "distributed", "dry_run", "lower", "workers")


def saved_args(folder: str) -> RunArgs:
    """The flags saved in ``folder``/config.json; a one-line UsageError if there is no run or it is unreadable."""
    path = rundir.path(folder, rundir.CONFIG)
    if not os.path.exists(path) and not rundir.checkpointed(folder):
        raise UsageError(f"--resume {folder}: no run there (no config.json, no checkpoint)")
    try:
        return RunArgs.from_flags(rundir.read_config(folder)["args"])
    except FileNotFoundError:
        raise UsageError(f"--resume {folder}: {path} is missing; a run folder holds the config.json it was "
                         "started with") from None
    except (ValueError, KeyError, TypeError) as err:  # bad JSON, no "args", unknown or missing fields
        raise UsageError(f"--resume {folder}: {path} is not a readable run config ({type(err).__name__}: "
                         f"{str(err).splitlines()[0][:120]}); restore it, or start afresh with --out "
                         f"{folder} --overwrite") from None


def resumed(saved: RunArgs, given: RunArgs) -> RunArgs:
    """The run to continue: ``saved`` with this launch's flags, a longer ``--steps`` (the replay keeps its
    slots), or a one-line UsageError naming the first other flag that differs from the saved run."""
    now, then = given.flags(), saved.flags()
    changed = [name for name in now if name not in LAUNCH_FLAGS + ("steps",) and now[name] != then[name]]
    if changed:
        name = changed[0]
        raise UsageError(f"--resume {given.resume}: --{name.replace('_', '-')} {now[name]!r} differs from the saved "
                         f"run's {then[name]!r}; a resumed run keeps its settings (drop the flag, or start a new run "
                         "with another --out)")
    if given.steps < saved.steps:
        raise UsageError(f"--resume {given.resume}: --steps {given.steps:,} is fewer than the saved run's "
                         f"{saved.steps:,}; a run can be extended, not shortened")
    # More steps: the replay's slots are part of the checkpoint's shapes, so they stay as saved.
    capacity = saved.capacity or saved.steps
    return dataclasses.replace(given, capacity=capacity if given.steps != saved.steps else saved.capacity)


# Physics fields added after runs began recording theirs, with the value such a run simulated under: before
# ``contact_points`` existed, MJX kept its own contact points (an MJX field: C MuJoCo's runs are filled with nothing).
SIMULATED_BEFORE_RECORDED = {"contact_points": "mjx"}


def physics_recorded(config: dict) -> PhysicsConfig | None:
    """The simulation a run's config.json (``config``) recorded, fields it predates at what simulated before them;
    None where it recorded none (robosuite's runs, runs older than the record). ValueError for a field this version
    lacks or a value it refuses."""
    if not config.get("physics"):
        return None
    # C MuJoCo makes its own contact points whatever contact_points says: a native run simulated as today's default
    before = {} if config.get("backend") == "mujoco" else SIMULATED_BEFORE_RECORDED
    try:
        return PhysicsConfig(**{**before, **config["physics"]})
    except TypeError as err:  # a field this version lacks
        raise ValueError(str(err)) from None


def recorded_physics(args: RunArgs) -> PhysicsConfig:
    """The simulation settings of the resumed run ``args``: those its config.json recorded, so that a changed default
    never changes a run halfway (noted on stderr where they differ from what its ``--physics`` gives under this
    version's defaults); its ``physics_config`` where none were recorded."""
    config = rundir.read_config(args.resume)
    try:
        physics = physics_recorded(config)
    except ValueError as err:  # a field this version lacks, or a value it refuses
        raise UsageError(f"--resume {args.resume}: its config.json records physics this version cannot simulate "
                         f"({err}); resume it with the version that wrote it") from None
    if physics is None:  # the robosuite backend, or a run from before config.json recorded it
        return args.physics_config
    if physics != args.physics_config:
        defaults = dataclasses.asdict(PhysicsConfig.for_engine(config.get("backend") or args.resolved_backend()))
        overrides = ",".join(f"{k}={v}" for k, v in dataclasses.asdict(physics).items() if v != defaults.get(k))
        print(f"note: --resume {args.resume} simulates as the run did (--physics {overrides!r}); this version's "
              f"defaults differ", file=sys.stderr)
    return physics


def claim_out_dir(args: RunArgs) -> None:
    """Refuse a fresh run into a folder that holds a run, unless --overwrite (which deletes that run's outputs); a
    folder where a launch stopped before it trained a step (``rundir.untrained``) is taken over, with a note."""
    out = args.out_dir()
    present = rundir.present(out)
    if not present:
        return
    if not args.overwrite and rundir.untrained(out):
        print(f"note: {out} holds a launch that never trained a step ({', '.join(present)}); starting afresh there",
              file=sys.stderr)
        rundir.remove_run(out)
        return
    if not args.overwrite:
        raise UsageError(f"{out} already holds a run ({', '.join(present[:3])}{', ...' if len(present) > 3 else ''}); "
                         f"continue it with --resume {out}, start afresh with --overwrite, or choose another --out")
    rundir.remove_run(out)
