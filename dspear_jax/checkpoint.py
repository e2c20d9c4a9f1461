"""Save and restore a whole training state (any pytree) between chunks, with orbax.

The pytree is stored as its flat list of leaves; restoring needs a template of the same structure (the state a
fresh ``init`` builds), which also restores what orbax cannot store: zero-size arrays (MJX data has several) and
typed PRNG keys (stored as their raw key data). Host-side logs go beside it as JSON, and what else the host keeps
(``host_state``: host envs' states, a chunk in progress; any picklable object) as a pickle, ``host_state.pkl``:
read it only from checkpoints you trust, as any pickle.

A run killed at any instant keeps its last complete checkpoint. A checkpoint is complete once its ``host.json``
exists: ``save`` writes the state into ``DIR.saving``, then ``host.json`` atomically (last), then swaps
``DIR.saving`` in (``DIR`` -> ``DIR.old``, ``DIR.saving`` -> ``DIR``), and every folder it deletes loses its
``host.json`` first. So at every step of a save one of ``DIR.saving`` (newest), ``DIR``, ``DIR.old`` (oldest) is
complete, and ``exists``/``restore``/``read_host`` read the newest complete one.

Several processes (``dspear_jax.multihost``) save and restore together into one shared directory: each writes
its own shards through orbax, process 0 alone prepares, completes and swaps the directory, between barriers.
Restored arrays take the template's shardings, so they come back split over the devices they were saved from.
"""
from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from dspear_jax import multihost

STATE_DIR = "state"
HOST_FILE = "host.json"
HOST_STATE_FILE = "host_state.pkl"


def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _storable(leaves):
    return {str(i): (jax.random.key_data(x) if _is_key(x) else x) for i, x in enumerate(leaves) if np.size(x) > 0}


class LayoutError(ValueError):
    """The checkpoint holds a state of another structure than the template (another version or settings)."""


def _layout(state: Any) -> str:
    """A fingerprint of the pytree's structure, shapes and dtypes, saved with the state and checked on restore."""
    leaves, treedef = jax.tree.flatten(state)
    text = repr(treedef) + repr([(tuple(np.shape(x)), str(x.dtype)) for x in leaves])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


SAVING, OLD = ".saving", ".old"


def _remove(path: str) -> None:
    """Delete a checkpoint folder, its ``host.json`` first: a half-deleted folder never looks complete."""
    if os.path.exists(os.path.join(path, HOST_FILE)):
        os.remove(os.path.join(path, HOST_FILE))
    shutil.rmtree(path, ignore_errors=True)


def save(directory: str, state: Any, host: dict, host_state: Any = None) -> None:
    """Write ``state`` (pytree of arrays), ``host`` (JSON-able dict) and ``host_state`` (picklable; None: none) to
    ``directory``, replacing what was there."""
    host = {**host, "layout": _layout(state)}
    directory = os.path.abspath(directory)
    tmp, old = directory + SAVING, directory + OLD
    if multihost.is_writer():
        _remove(tmp)
        os.makedirs(tmp)
    multihost.barrier("checkpoint-prepared")
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save(os.path.join(tmp, STATE_DIR), _storable(jax.tree.leaves(state)))
    checkpointer.wait_until_finished()
    multihost.barrier("checkpoint-written")
    if multihost.is_writer():
        if host_state is not None:
            with open(os.path.join(tmp, HOST_STATE_FILE), "wb") as f:
                pickle.dump(host_state, f, protocol=pickle.HIGHEST_PROTOCOL)
        with open(os.path.join(tmp, HOST_FILE + ".part"), "w") as f:
            json.dump(host, f)
        os.replace(os.path.join(tmp, HOST_FILE + ".part"), os.path.join(tmp, HOST_FILE))  # now complete
        _remove(old)
        if os.path.exists(directory):
            os.rename(directory, old)
        os.rename(tmp, directory)
        _remove(old)
    multihost.barrier("checkpoint-swapped")


def latest(directory: str) -> str | None:
    """The newest complete checkpoint of ``directory`` (itself, or a save's leftovers), or None."""
    directory = os.path.abspath(directory)
    for path in (directory + SAVING, directory, directory + OLD):
        if os.path.exists(os.path.join(path, HOST_FILE)):
            return path
    return None


def exists(directory: str) -> bool:
    return latest(directory) is not None


def _latest_or_raise(directory: str) -> str:
    found = latest(directory)
    if found is None:
        raise FileNotFoundError(f"no checkpoint in {directory!r} (expected {HOST_FILE} and {STATE_DIR}/)")
    return found


def _read_host_file(path: str) -> dict:
    with open(os.path.join(path, HOST_FILE)) as f:
        return json.load(f)


def restore(directory: str, template: Any) -> tuple[Any, dict]:
    """(state, host) from ``directory``; ``template`` is a state of the same structure, shapes and dtypes."""
    directory = _latest_or_raise(directory)
    host = _read_host_file(directory)
    if host.get("layout") != _layout(template):
        raise LayoutError(f"the checkpoint in {directory!r} holds a training state of another layout than this "
                          "run builds (written by another version of dspear-jax, or with other settings); "
                          "resume it with the version that wrote it, or start a new run in another directory")
    leaves, treedef = jax.tree.flatten(template)
    target = {k: jax.ShapeDtypeStruct(np.shape(v), v.dtype, sharding=getattr(v, "sharding", None))
              for k, v in _storable(leaves).items()}
    stored = ocp.StandardCheckpointer().restore(os.path.join(os.path.abspath(directory), STATE_DIR), target)
    restored = []
    for i, x in enumerate(leaves):
        if np.size(x) == 0:
            restored.append(x)
        elif _is_key(x):
            restored.append(jax.random.wrap_key_data(stored[str(i)], impl=jax.random.key_impl(x)))
        else:
            restored.append(stored[str(i)])
    return jax.tree.unflatten(treedef, restored), host


def read_host_state(directory: str) -> Any:
    """The ``host_state`` saved with the newest complete checkpoint of ``directory`` (None if it has none)."""
    path = os.path.join(_latest_or_raise(directory), HOST_STATE_FILE)
    if not os.path.exists(path):
        return None
    with open(path, "rb") as f:
        return pickle.load(f)


def read_host(directory: str) -> dict:
    """The host-side dict saved with the newest complete checkpoint of ``directory``, also beside a run saving into
    it: a save swaps its folders in, so a checkpoint found a moment ago may have moved by the time it is opened, and
    is then looked for again."""
    for attempt in range(3):
        try:
            return _read_host_file(_latest_or_raise(directory))
        except FileNotFoundError:
            if attempt == 2 or not exists(directory):
                raise
