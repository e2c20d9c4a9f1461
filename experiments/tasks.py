"""The environments the CLI trains on, by task and backend.

A module of its own, and a light one: the host-stepped path's worker processes import it (a pickled
``functools.partial(make_env, task, backend)`` travels to them, ``dspear_jax.host_workers``) to build their envs.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # for the annotations only: the envs' modules are imported where an env is built
    from envs.scene import PhysicsConfig


def make_env(name: str, backend: str, physics: PhysicsConfig | None = None):
    """Task ``name`` on ``backend``; ``physics``: the MJX scene's simulation settings (mjx only; None: the defaults)."""
    import envs

    if backend == "mjx" and physics is not None:
        return envs.make(name, backend=backend, physics=physics)
    return envs.make(name, backend=backend)


def native_factory(name: str, physics: PhysicsConfig | None = None):
    """The picklable maker of task ``name``'s native MuJoCo envs (``envs.native.Factory``: a single env when called,
    ``make_batch(n)`` a batch) simulated with ``physics`` (None: the defaults), for the host-stepped path and its
    workers."""
    from envs.native import Factory
    from envs.task import EnvConfig

    return Factory(name, EnvConfig() if physics is None else EnvConfig(physics=physics))
