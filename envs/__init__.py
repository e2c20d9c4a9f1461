"""Environments: ``make(name, backend, **config)`` builds Lift or Door on MJX or on robosuite itself.

Imports are lazy: ``backend="robosuite"`` never imports MJX, and ``backend="mjx"`` never imports the
check path (``envs.robosuite_env``); the MJX scene still reads its MJCF from the robosuite package.
"""
from __future__ import annotations

NAMES = ("Lift", "Door")
BACKENDS = ("mjx", "robosuite")


def make(name: str, backend: str = "mjx", **config):
    """The environment ``name`` ("Lift" | "Door") on ``backend`` ("mjx" | "robosuite").

    ``config`` holds the backend's config fields: ``envs.robosuite_env.RobosuiteConfig`` for
    robosuite, the task's MJX config for mjx.
    """
    if name not in NAMES:
        raise ValueError(f"unknown env {name!r}; valid names: {', '.join(NAMES)}")
    if backend == "robosuite":
        from envs.robosuite_env import RobosuiteConfig, RobosuiteEnv

        return RobosuiteEnv(name, RobosuiteConfig(**config))
    if backend == "mjx":
        if name == "Lift":
            from envs.lift import Lift as task
        else:
            from envs.door import Door as task
        return task(**config)
    raise ValueError(f"unknown backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
