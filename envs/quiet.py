"""Third-party start-up chatter dropped, in every process that builds an env (the CLI's and each host env worker).

robosuite logs five warnings when imported (no private macro file; robosuite_models and the mink IK absent: robots
and a controller this project does not use) and an info line for every env it builds (the controller file it
loads); ``mujoco.mjx`` prints "Failed to import warp" and "Failed to import mujoco_warp" where warp, an optional GPU
backend this project does not use, is not installed; tracing MJX's box-box collision warns "overflow encountered in
cast" (it writes ``jp.finfo(float).max``, float64's largest, into a float32 array: inf, as MJX means). Every worker
process repeated them, burying the progress bar. Only these known lines are dropped: anything else robosuite logs
or MJX prints still shows, and so does a warp that is installed but fails to load. ``install()`` runs at ``import
envs``, which every import of robosuite or MJX through this project passes first (the workers import ``envs`` to
build their envs).
"""
from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import io
import logging
import sys
import warnings

ROBOSUITE_LOGGER = "robosuite_logs"  # robosuite.utils.log_utils.ROBOSUITE_DEFAULT_LOGGER's name
ROBOSUITE_CHATTER = ("No private macro file found", "It is recommended to use a private macro file",
                     "To setup, run: python", "Could not import robosuite_models", "Could not load the mink-based",
                     "Loading controller configuration from")
WARP_MODULE = "mujoco.mjx.warp"
# As JAX's frames raise it when they convert a constant (a cast in numpy code of our own still warns).
CAST_OVERFLOW = dict(message="overflow encountered in cast", category=RuntimeWarning, module=r"jax\._src\.")
WARP_ABSENT = ("Failed to import warp: No module named 'warp'", "Failed to import mujoco_warp: No module named 'warp'")


def robosuite_says_something(record: logging.LogRecord) -> bool:
    """The robosuite logger's filter: False for the known start-up lines."""
    return not str(record.msg).startswith(ROBOSUITE_CHATTER)


class _WithoutWarpNotice(importlib.abc.Loader):
    """``mujoco.mjx.warp``'s own loader, its module run with the lines saying warp is absent taken from stdout."""

    def __init__(self, loader):
        self.loader = loader

    def create_module(self, spec):
        return self.loader.create_module(spec)

    def exec_module(self, module):
        printed = io.StringIO()
        try:
            with contextlib.redirect_stdout(printed):
                self.loader.exec_module(module)
        finally:
            sys.stdout.write("".join(line for line in printed.getvalue().splitlines(keepends=True)
                                     if line.rstrip("\n") not in WARP_ABSENT))

    def __getattr__(self, name):  # resource readers and the like: the original loader's
        return getattr(self.loader, name)


class _WarpFinder(importlib.abc.MetaPathFinder):
    """Finds ``mujoco.mjx.warp`` where Python would, and hands it the quieter loader."""

    def find_spec(self, name, path, target=None):
        if name != WARP_MODULE:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        if spec is not None and spec.loader is not None:
            spec.loader = _WithoutWarpNotice(spec.loader)
        return spec


def install() -> None:
    """Drop the chatter from now on in this process (again: a no-op). Before robosuite or MJX is imported, or their
    import-time lines have already shown."""
    logger = logging.getLogger(ROBOSUITE_LOGGER)
    if robosuite_says_something not in logger.filters:
        logger.addFilter(robosuite_says_something)  # robosuite's own set-up adds handlers, keeps filters
    if not any(isinstance(f, _WarpFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _WarpFinder())
    warnings.filterwarnings("ignore", **CAST_OVERFLOW)  # a filter already in the list is not added twice
