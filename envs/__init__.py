"""Environments: ``make(name, backend, **config)`` builds Lift or Door on MJX, on C MuJoCo or on robosuite itself.

Imports are lazy: ``backend="robosuite"`` never imports MJX, and ``backend="mjx"`` never imports the
check path (``envs.robosuite_env``); the MJX scene still reads its MJCF from the robosuite package.
A task (``envs.task``: its layout and pure functions) is stepped by an engine: ``backend="mjx"`` by
``envs.mjx_env.MjxEnv``, ``backend="mujoco"`` by ``envs.native.NativeEnv`` (C MuJoCo, a batch of ``n``).

Importing ``envs`` also registers ``dspear/Lift-v0`` and ``dspear/Door-v0`` with gymnasium (``envs.gym``,
docs/gymnasium.md); that imports gymnasium only, ``envs.gym`` loads at the first ``gymnasium.make``. It also drops
robosuite's and MJX's start-up chatter in this process (``envs.quiet``).
"""
from __future__ import annotations

from envs import quiet

quiet.install()  # before anything imports robosuite or MJX

NAMES = ("Lift", "Door")
BACKENDS = ("mjx", "mujoco", "robosuite")
GYM_IDS = {name: f"dspear/{name}-v0" for name in NAMES}
# gymnasium's max_episode_steps: the paper's 500-step horizon (EnvConfig.horizon, RobosuiteConfig.horizon)
GYM_MAX_EPISODE_STEPS = 500


def make(name: str, backend: str = "mjx", **config):
    """The environment ``name`` ("Lift" | "Door") on ``backend`` ("mjx" | "mujoco" | "robosuite").

    ``config`` holds the backend's config fields: ``envs.robosuite_env.RobosuiteConfig`` for
    robosuite, the task's config (``envs.task.EnvConfig``) for mjx and mujoco. mujoco also takes
    ``n``, the envs of its batch (default 1): an ``envs.native.NativeEnv`` (``.single()``: one env's State API).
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
    if backend == "mujoco":
        from envs.native import NativeEnv, shared_task
        from envs.task import EnvConfig

        n = config.pop("n", 1)
        return NativeEnv(shared_task(name, EnvConfig(**config)), n)
    raise ValueError(f"unknown backend {backend!r}; valid backends: {', '.join(BACKENDS)}")


def _register_gymnasium() -> None:
    """Register the gymnasium ids once (importing or reloading ``envs`` again neither warns nor fails)."""
    try:
        import gymnasium
    except ImportError:  # a dependency; without it ``make`` still works
        return
    for name, env_id in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="envs.gym:GymEnv", vector_entry_point="envs.gym:MJXVectorEnv",
                               max_episode_steps=GYM_MAX_EPISODE_STEPS, kwargs={"task": name})


_register_gymnasium()
