"""Exported policies: one small self-contained file per (algorithm, seed) that acts without the training code.

    from dspear_jax import policy
    pi = policy.load("runs/lift/policies/dspear_seed0.policy")
    action = pi.act(obs)            # obs [obs_size] or [batch, obs_size] -> numpy [action_size] / [batch, action_size]

A policy file holds the actor's parameters and what is needed to rebuild the actor (its kind, hidden widths,
observation and action sizes) plus a free-form ``meta`` dict (algorithm label, seed, task, steps trained, the
library version); no critics, no optimiser state, no replay. ``act`` is the deterministic (evaluation) action,
exactly ``learners.make_policy(config)(train_state, obs, key, deterministic=True)``: tanh(mean) for the
tanh-Gaussian actor, μ(s) for the deterministic one.

File format, version 1 (docs/policies.md)::

    line 1   MAGIC, b"DSPEAR-JAX POLICY\\n"
    line 2   a JSON header on one line (utf-8), ending in b"\\n":
               {"format": "dspear-jax-policy", "format_version": 1,
                "actor": {"kind", "hidden", "obs_size", "action_size"},
                "parameters": <count>,
                "payload": {"encoding": "flax-msgpack", "bytes": <n>, "sha256": <hex>},
                "meta": {...}}
    rest     the payload: the actor's Flax parameter tree (float32 arrays) as ``flax.serialization.msgpack_serialize``

Loading checks the magic line, the format version, the payload's length and checksum and that every parameter has
the shape the header's actor needs; any failure is a one-line ValueError naming the file.

Only jax, flax and ``dspear_jax.networks``/``learners`` are needed here: nothing of ``experiments`` or ``envs``.
"""
from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import os
from typing import Any, Mapping

import flax
import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, traverse_util

from dspear_jax import learners

MAGIC = b"DSPEAR-JAX POLICY\n"
FORMAT = "dspear-jax-policy"
FORMAT_VERSION = 1
ENCODING = "flax-msgpack"
SUFFIX = ".policy"
_MAX_HEADER_BYTES = 1 << 20  # the header line is a few hundred bytes; anything longer is not ours


def library_version() -> str:
    """The installed dspear-jax version ("unknown" when run from a tree that is not installed)."""
    try:
        return importlib.metadata.version("dspear-jax")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


@functools.lru_cache(maxsize=None)
def _deterministic_action(kind: str, hidden: tuple[int, ...], action_size: int):
    """The jitted ``(params, obs) -> action`` of ``learners.deterministic_action``, one per actor shape, so that
    policies of one shape (every run's, every evaluation's) share one compilation."""
    module = learners.actor_module(kind, hidden, action_size)

    def deterministic_action(params, obs):
        return learners.deterministic_action(kind, module, params, obs)

    return jax.jit(deterministic_action)


def _param_shapes(kind: str, hidden: tuple[int, ...], obs_size: int, action_size: int) -> dict[str, tuple]:
    """{"params/MLP_0/Dense_0/kernel": (shape, dtype), ...} of the actor a header describes (no arrays made)."""
    module = learners.actor_module(kind, hidden, action_size)
    template = jax.eval_shape(module.init, jax.random.PRNGKey(0), jnp.zeros((obs_size,), jnp.float32))
    return {"/".join(k): (tuple(v.shape), np.dtype(v.dtype))
            for k, v in traverse_util.flatten_dict(flax.core.unfreeze(template)).items()}


def _flat(tree) -> dict[str, np.ndarray]:
    return {"/".join(k): v for k, v in traverse_util.flatten_dict(flax.core.unfreeze(tree)).items()}


def _mismatch(expected: dict[str, tuple], params) -> str | None:
    """Why ``params`` is not the tree ``expected`` describes, or None."""
    if not isinstance(params, Mapping):
        return f"the parameters are not a tree of arrays (got {type(params).__name__})"
    try:
        got = {k: (tuple(np.shape(v)), np.asarray(v).dtype if not hasattr(v, "dtype") else np.dtype(v.dtype))
               for k, v in _flat(params).items()}
    except (TypeError, ValueError, AttributeError, AssertionError) as err:
        return f"the parameters are not a tree of arrays ({type(err).__name__})"
    if set(got) != set(expected):
        missing, extra = sorted(set(expected) - set(got)), sorted(set(got) - set(expected))
        return f"parameter names differ (missing {missing[:3]}, unexpected {extra[:3]})"
    for name, (shape, dtype) in expected.items():
        if got[name] != (shape, dtype):
            return f"{name} is {got[name][1]}{list(got[name][0])}, the actor needs {dtype}{list(shape)}"
    return None


class Policy:
    """A deterministic policy: ``act(obs) -> action`` (numpy), with the sizes and ``meta`` it was exported with.

    Build one with ``load(path)`` or ``from_train_state(...)``; ``save(path)`` writes it.

    Attributes:
      actor: "tanh_gaussian" or "deterministic" (``LearnerConfig.actor``).
      hidden: hidden layer widths.
      obs_size, action_size: the sizes ``act`` takes and returns.
      meta: a dict of JSON values (algorithm, seed, task, steps, dspear_jax_version, ...).
      params: the actor's Flax parameters (jax arrays).
      source: the file it was loaded from, or "<memory>".
      apply: ``(params, obs) -> action``, the pure jitted function ``act`` calls (one per actor shape), for callers
        that trace the policy inside their own computation.
    """

    def __init__(self, actor: str, hidden: tuple[int, ...], obs_size: int, action_size: int, params,
                 meta: Mapping[str, Any] | None = None, source: str = "<memory>"):
        if actor not in learners.ACTORS:
            raise ValueError(f"actor must be one of {learners.ACTORS}, got {actor!r}")
        self.actor = actor
        self.hidden = tuple(int(w) for w in hidden)
        self.obs_size = int(obs_size)
        self.action_size = int(action_size)
        self.meta = dict(meta or {})
        self.source = source
        problem = _mismatch(_param_shapes(actor, self.hidden, self.obs_size, self.action_size), params)
        if problem:
            raise ValueError(f"{source}: {problem}")
        self.params = jax.tree.map(jnp.asarray, params)
        self.apply = _deterministic_action(actor, self.hidden, self.action_size)

    @property
    def n_parameters(self) -> int:
        return int(sum(np.size(x) for x in jax.tree.leaves(self.params)))

    def act(self, obs) -> np.ndarray:
        """Deterministic action(s) in [-1, 1]: [obs_size] -> [action_size]; [batch, obs_size] -> [batch, ...]."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.obs_size:
            raise ValueError(f"obs must have shape [{self.obs_size}] or [batch, {self.obs_size}], got "
                             f"{list(obs.shape)}")
        return np.asarray(self.apply(self.params, obs))

    __call__ = act

    def __reduce__(self):
        # Pickled as its file's bytes (checked again when unpickled): how host env workers receive policies.
        return loads, (self.to_bytes(), self.source)

    def header(self) -> dict:
        """The JSON header (without the payload fields)."""
        return {"format": FORMAT, "format_version": FORMAT_VERSION,
                "actor": {"kind": self.actor, "hidden": list(self.hidden), "obs_size": self.obs_size,
                          "action_size": self.action_size},
                "parameters": self.n_parameters, "meta": self.meta}

    def to_bytes(self) -> bytes:
        payload = serialization.msgpack_serialize(
            flax.core.unfreeze(jax.tree.map(lambda x: np.asarray(x, np.float32), self.params)))
        header = self.header()
        meta = header.pop("meta")  # last, after the payload's description
        header.update(payload={"encoding": ENCODING, "bytes": len(payload),
                               "sha256": hashlib.sha256(payload).hexdigest()}, meta=meta)
        line = json.dumps(header, separators=(",", ":"), ensure_ascii=True, allow_nan=False).encode()
        return MAGIC + line + b"\n" + payload

    def save(self, path: str, overwrite: bool = False) -> str:
        """Write the policy file; refuses to replace an existing file unless ``overwrite``. Returns ``path``."""
        data = self.to_bytes()
        if os.path.exists(path) and not overwrite:
            raise FileExistsError(f"{path} exists; pass overwrite=True (--overwrite) to replace it")
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        tmp = f"{path}.tmp{os.getpid()}"
        with open(tmp, "wb") as f:
            f.write(data)
        try:
            if overwrite:
                os.replace(tmp, path)
            else:
                try:
                    os.link(tmp, path)  # atomic, and fails if the file appeared meanwhile
                except FileExistsError:
                    raise
                except OSError:  # a filesystem without hard links: an exclusive create
                    with open(path, "xb") as f:
                        f.write(data)
        except FileExistsError:
            raise FileExistsError(f"{path} exists; pass overwrite=True (--overwrite) to replace it") from None
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)
        return path

    def __repr__(self) -> str:
        what = ", ".join(f"{k}={self.meta[k]!r}" for k in ("algorithm", "seed", "task", "steps") if k in self.meta)
        return (f"Policy({self.actor}, hidden={list(self.hidden)}, obs_size={self.obs_size}, "
                f"action_size={self.action_size}{', ' + what if what else ''})")


def from_train_state(learner_config: learners.LearnerConfig, train_state: learners.TrainState, *, obs_size: int,
                     meta: Mapping[str, Any] | None = None) -> Policy:
    """The policy of ONE run's ``TrainState`` (index a vmapped state's run axis first: ``x[i]`` for every leaf).

    ``meta`` must hold JSON values only; ``dspear_jax_version`` is added (unless given), and
    ``learner_config`` (the config's repr, for provenance).
    """
    meta = dict(meta or {})
    meta.setdefault("dspear_jax_version", library_version())
    meta.setdefault("learner_config", repr(learner_config))
    try:
        json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"meta must hold JSON values only (str, int, float, bool, None, lists, dicts): {err}") \
            from None
    action_size = int(train_state.action_size)
    params = jax.device_get(train_state.actor_params)
    expected = _param_shapes(learner_config.actor, learner_config.hidden, obs_size, action_size)
    problem = _mismatch(expected, params)
    if problem:
        leading = {np.shape(x)[0] for x in jax.tree.leaves(params) if np.ndim(x)}
        if len(leading) == 1 and _mismatch({k: ((*leading, *s), d) for k, (s, d) in expected.items()},
                                           params) is None:
            raise ValueError(f"train_state holds a batch of {leading.pop()} runs: pass one run's, "
                             "jax.tree.map(lambda x: x[i], train_state)")
        raise ValueError(f"train_state does not match the config's actor and obs_size={obs_size}: {problem}")
    return Policy(learner_config.actor, learner_config.hidden, obs_size, action_size, params, meta)


def export(path: str, learner_config: learners.LearnerConfig, train_state: learners.TrainState, *, obs_size: int,
           meta: Mapping[str, Any] | None = None, overwrite: bool = False) -> Policy:
    """Write ONE run's policy to ``path`` (``from_train_state`` then ``save``); returns the Policy written."""
    pi = from_train_state(learner_config, train_state, obs_size=obs_size, meta=meta)
    pi.save(path, overwrite=overwrite)
    return pi


def loads(data: bytes, source: str = "<bytes>") -> Policy:
    """A Policy from a policy file's bytes; one-line ValueError naming ``source`` if they are not one."""
    def bad(why: str) -> ValueError:
        return ValueError(f"{source} is not a readable dspear-jax policy file: {why}")

    if not data.startswith(MAGIC):
        raise bad(f"it does not start with {MAGIC!r} (a foreign or corrupt file)")
    end = data.find(b"\n", len(MAGIC), len(MAGIC) + _MAX_HEADER_BYTES)
    if end < 0:
        raise bad("its header line is missing or cut off")
    try:
        header = json.loads(data[len(MAGIC):end].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise bad(f"its header is not JSON ({err})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise bad("its header does not name the dspear-jax-policy format")
    version = header.get("format_version")
    if not isinstance(version, int) or version < 1:
        raise bad(f"format_version {version!r} is not a version number")
    if version > FORMAT_VERSION:
        raise bad(f"it has format_version {version}, this dspear-jax ({library_version()}) reads up to "
                  f"{FORMAT_VERSION}: upgrade dspear-jax")
    try:
        actor, payload_info = header["actor"], header["payload"]
        kind, hidden = actor["kind"], tuple(int(w) for w in actor["hidden"])
        obs_size, action_size = int(actor["obs_size"]), int(actor["action_size"])
        n_bytes, digest, encoding = int(payload_info["bytes"]), str(payload_info["sha256"]), payload_info["encoding"]
        meta = header.get("meta", {})
    except (KeyError, TypeError, ValueError) as err:
        raise bad(f"its header lacks or mangles a field ({type(err).__name__}: {err})") from None
    if kind not in learners.ACTORS or not hidden or min(hidden) < 1 or obs_size < 1 or action_size < 1:
        raise bad(f"its actor {actor!r} is not one this library builds")
    if encoding != ENCODING:
        raise bad(f"its payload encoding {encoding!r} is not {ENCODING!r}")
    payload = data[end + 1:]
    if len(payload) != n_bytes:
        raise bad(f"its payload has {len(payload)} bytes, the header says {n_bytes} (truncated or corrupt)")
    if hashlib.sha256(payload).hexdigest() != digest:
        raise bad("its payload's sha256 does not match the header's (corrupt)")
    try:
        params = serialization.msgpack_restore(payload)
    except Exception as err:  # msgpack raises several unrelated types on garbage
        raise bad(f"its payload does not decode ({type(err).__name__})") from None
    if not isinstance(meta, dict):
        raise bad("its meta is not a JSON object")
    try:
        return Policy(kind, hidden, obs_size, action_size, params, meta, source=source)
    except ValueError as err:
        raise bad(str(err).removeprefix(f"{source}: ")) from None


def load(path: str) -> Policy:
    """Read a policy file written by ``export``/``Policy.save``; a one-line ValueError naming ``path`` if not one."""
    with open(path, "rb") as f:
        data = f.read()
    return loads(data, source=str(path))


def read_header(path: str) -> dict:
    """A policy file's JSON header (actor, parameters, payload, meta) without building the policy."""
    return json.loads(_header_line(path))


def _header_line(path: str) -> str:
    with open(path, "rb") as f:
        data = f.read(len(MAGIC) + _MAX_HEADER_BYTES)
    if not data.startswith(MAGIC) or b"\n" not in data[len(MAGIC):]:
        raise ValueError(f"{path} is not a readable dspear-jax policy file: no {MAGIC!r} header")
    return data[len(MAGIC):data.index(b"\n", len(MAGIC))].decode("utf-8", errors="replace")
