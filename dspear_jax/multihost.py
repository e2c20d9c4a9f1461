"""The few places where several processes (hosts) must agree: start-up, gathering logs, barriers, who writes.

Every process runs the same computation on a mesh over all processes' devices (``jax.devices()`` is global after
``initialize``). With one process these are the same calls, returning at once: there is no separate code path.
"""
from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils

ENV_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")


class JoinError(RuntimeError):
    """This process could not join the multi-process run (what to set is in the message)."""


def initialize() -> None:
    """``jax.distributed.initialize`` from JAX_COORDINATOR_ADDRESS (host:port of process 0), JAX_NUM_PROCESSES and
    JAX_PROCESS_ID, or, where those are unset, from a cluster JAX detects itself (SLURM, Open MPI, ...)."""
    if jax.distributed.is_initialized():  # several tasks of one sweep join once
        return
    count, index = os.environ.get("JAX_NUM_PROCESSES"), os.environ.get("JAX_PROCESS_ID")
    try:
        jax.distributed.initialize(num_processes=int(count) if count else None,
                                   process_id=int(index) if index else None)
    except (ValueError, RuntimeError) as err:
        raise JoinError(f"could not join the multi-process run ({err}); set {', '.join(ENV_VARS)} in every "
                           "process (the same address and count, ids 0..count-1) or run under a cluster JAX "
                           "detects") from err


def is_writer() -> bool:
    """Whether this process writes the shared outputs (logs, reports, checkpoint metadata): process 0."""
    return jax.process_index() == 0


def gather(tree: Any) -> Any:
    """Every leaf as a whole numpy array on every process (runs split over processes' devices included)."""
    return multihost_utils.process_allgather(tree, tiled=True)


def barrier(name: str) -> None:
    """Wait until every process reaches the barrier of the same ``name``."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def agree(flag: bool) -> bool:
    """Process 0's ``flag`` on every process (a decision all must take together, e.g. to stop)."""
    if jax.process_count() == 1:
        return flag
    return bool(multihost_utils.broadcast_one_to_all(np.asarray(flag)))
