"""The environments the CLI trains on, by task and backend.

A module of its own, and a light one: the host-stepped path's worker processes import it (a pickled
``functools.partial(make_env, task, backend)`` travels to them, ``dspear_jax.host_workers``) to build their envs.
"""
from __future__ import annotations


def make_env(name: str, backend: str, physics: str = ""):
    """Task ``name`` on ``backend``; ``physics``: MJX overrides, "field=value,..." of ``envs.scene.PhysicsConfig``."""
    import envs

    if backend == "mjx":
        from envs.scene import PhysicsConfig

        return envs.make(name, backend=backend, physics=PhysicsConfig.parse(physics))
    return envs.make(name, backend=backend)


def native_factory(name: str, physics: str = ""):
    """The picklable maker of task ``name``'s native MuJoCo envs (``envs.native.Factory``: a single env when called,
    ``make_batch(n)`` a batch) with the MJX overrides ``physics``, for the host-stepped path and its workers."""
    from envs.native import Factory
    from envs.scene import PhysicsConfig
    from envs.task import EnvConfig

    return Factory(name, EnvConfig(physics=PhysicsConfig.parse(physics)))
