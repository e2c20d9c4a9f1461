"""Gymnasium front end of Lift and Door: ``gymnasium.make("dspear/Lift-v0", backend=...)`` and ``make_vec``.

``import envs`` registers ``dspear/Lift-v0`` and ``dspear/Door-v0`` (entry point ``GymEnv``, vector entry point
``MJXVectorEnv``, ``max_episode_steps=500``, the paper's horizon); docs/gymnasium.md shows the usage.

Episode length. The tasks never terminate: ``terminated`` is always False. The 500-step horizon is a
truncation, owned by gymnasium's ``max_episode_steps``: ``gymnasium.make`` wraps ``GymEnv`` in ``TimeLimit``,
which reports ``truncated=True`` at step 500, and ``gymnasium.make_vec`` passes ``max_episode_steps`` to
``MJXVectorEnv``, which truncates there itself. ``GymEnv`` builds its backend env with an unreachable horizon,
so the backend's own auto-reset never fires: a gymnasium env never resets itself, ``reset()`` does.

Seeding. ``reset(seed=s)`` starts the episode that the backend env starts from
``jax.random.fold_in(seed_key(s), 0)``; each later ``reset()`` without a seed uses the next episode index
(1, 2, ...), so a seeded sequence of resets is reproducible. ``seed_key(s)`` equals ``jax.random.PRNGKey(s)``.
"""
from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

import envs

BACKENDS = ("mjx", "robosuite")  # envs.make's one-env backends ("mujoco" makes a batch: envs.native)
NO_LIMIT = 2**31 - 1  # the backend's horizon when gymnasium owns the episode length: never reached
METADATA = {"render_modes": [], "render_fps": 20}  # 20 Hz control


def seed_key(seed: int) -> jax.Array:
    """``jax.random.PRNGKey(seed)`` for any seed in [0, 2**64), also with x64 off (where PRNGKey wraps 2**32 to 0)."""
    if not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**64:
        raise ValueError(f"seed must be an int in [0, 2**64), got {seed!r}")
    seed = int(seed)
    return jnp.asarray([seed >> 32, seed & 0xFFFFFFFF], dtype=jnp.uint32)


def _spaces(env) -> tuple[spaces.Box, spaces.Box]:
    obs = spaces.Box(-np.inf, np.inf, (env.observation_size,), np.float32)
    return obs, spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)


def _check_config(config: dict, render_mode) -> None:
    if render_mode is not None:
        raise ValueError(f"render_mode must be None, got {render_mode!r}: these envs do not render "
                         "(record videos from the backend's physics state instead)")
    if "horizon" in config:
        raise ValueError("pass max_episode_steps=N to gymnasium.make/make_vec instead of horizon=N: "
                         "gymnasium owns the episode length")


def _check_actions(action, shape: tuple[int, ...], what: str) -> np.ndarray:
    array = np.asarray(action, dtype=np.float32)
    if array.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {array.shape}")
    return array


class GymEnv(gymnasium.Env):
    """One Lift or Door episode at a time behind gymnasium's ``Env`` API, on MJX or robosuite.

    ``GymEnv(task="Lift" | "Door", backend="mjx" | "robosuite", render_mode=None, **config)``; ``config``
    holds the backend's settings except ``horizon`` (``envs.make``: ``RobosuiteConfig`` fields such as
    ``hard_reset``, or the MJX ``EnvConfig`` fields such as ``physics``). Made through
    ``gymnasium.make("dspear/Lift-v0", backend=...)``, it is wrapped in ``TimeLimit(500)``.

    Spaces: observation ``Box(-inf, inf, (53,) | (57,), float32)`` (robosuite GymWrapper order, see
    ``envs.scripted``), action ``Box(-1, 1, (4,), float32)`` (3 OSC position deltas, then the grip).
    ``step`` returns ``(obs, reward: float, terminated=False, truncated=False, info)`` with the backend's
    metrics in ``info`` as floats (Lift: reach, grasp, lift, success; Door: reach, handle, open,
    success); ``reset`` returns ``(obs, {})``. The unwrapped env never truncates: the ``TimeLimit`` does.

    The MJX backend jits ``reset`` and ``step`` of one env once per instance (on a CPU each compile takes
    minutes: use the robosuite backend there). ``render_mode`` may only be None: nothing here renders
    (``render()`` returns None); videos are recorded elsewhere, from the physics state.
    """

    metadata = METADATA

    def __init__(self, task: str = "Lift", backend: str = "mjx", render_mode: str | None = None, **config: Any):
        _check_config(config, render_mode)
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}: pass backend='mjx' or backend='robosuite'")
        self.task, self.backend = task, backend
        self.task_env = envs.make(task, backend, horizon=NO_LIMIT, **config)
        self.observation_space, self.action_space = _spaces(self.task_env)
        env = self.task_env
        reset = lambda key, episode: env.reset(jax.random.fold_in(key, episode))
        if backend == "mjx":
            self._reset_fn, self._step_fn = jax.jit(reset), jax.jit(env.step)
        else:
            self._reset_fn, self._step_fn = reset, env.step
        self.state = None  # the backend's envs.base.State of the running episode
        self._key, self._episode = None, 0
        self._closed = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        if seed is not None or self._key is None:
            self._key = seed_key(seed if seed is not None else int(self.np_random.integers(2**63)))
            self._episode = 0
        self.state = self._reset_fn(self._key, self._episode)
        self._episode += 1
        return np.array(self.state.obs, dtype=np.float32), {}

    def step(self, action):
        if self.state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        action = _check_actions(action, self.action_space.shape, "action")
        self.state = self._step_fn(self.state, jnp.asarray(action) if self.backend == "mjx" else action)
        obs, reward, metrics = jax.device_get((self.state.obs, self.state.reward, self.state.metrics))
        info = {k: float(v) for k, v in metrics.items()}
        return np.array(obs, dtype=np.float32), float(reward), False, False, info

    def render(self):
        """Nothing to render (``render_mode`` is None): returns None."""
        return None

    def close(self):
        if not self._closed and self.backend == "robosuite":
            self.task_env.raw.close()
        self._closed = True


class MJXVectorEnv(VectorEnv):
    """``num_envs`` MJX envs stepped as one ``jit(vmap(step))`` call, with SAME_STEP autoreset.

    ``gymnasium.make_vec("dspear/Lift-v0", num_envs=N)`` (its default ``vector_entry_point`` mode) builds
    ``MJXVectorEnv(N, task="Lift", max_episode_steps=500, **config)``; ``config`` as for ``GymEnv``, MJX only.
    ``max_episode_steps`` None or -1 means no limit.

    Spaces: ``observation_space`` Box (N, 53 | 57) float32, ``action_space`` Box (N, 4) in [-1, 1] float32.
    ``reset(seed=s)`` seeds env i with ``s + i`` (as SyncVectorEnv; a list of N seeds also works): row i is
    ``GymEnv``'s ``reset(seed=s + i)`` observation. ``step`` returns numpy arrays: obs (N, obs_size)
    float32, rewards (N,) float64, terminated (N,) all False, truncated (N,) bool, info.

    Autoreset (``metadata["autoreset_mode"] = AutoresetMode.SAME_STEP``): the step that truncates env i
    returns, in row i, the *next* episode's first observation, this step's reward and ``truncated=True``;
    the finished episode's last observation is ``info["final_obs"][i]`` and its metrics are
    ``info["final_info"][key][i]``. As in gymnasium's SyncVectorEnv, ``final_obs``/``final_info`` appear
    only on steps where some env finished, every info entry has a ``_key`` mask of the envs it holds
    (``_final_obs``: the finished envs; ``_success``: the others) and masked-out entries are 0.
    The next step's action already acts in the new episode. Unlike SyncVectorEnv, ``final_obs`` is one
    float32 array (N, obs_size), not an object array.
    """

    metadata = {**METADATA, "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, task: str = "Lift", max_episode_steps: int | None = envs.GYM_MAX_EPISODE_STEPS,
                 backend: str = "mjx", render_mode: str | None = None, **config: Any):
        _check_config(config, render_mode)
        if backend != "mjx":
            raise ValueError(f"MJXVectorEnv runs the MJX backend only, got backend={backend!r}: for robosuite use "
                             "gymnasium.make_vec(id, num_envs=N, vectorization_mode='sync', backend='robosuite')")
        if max_episode_steps is None or max_episode_steps == -1:
            horizon = NO_LIMIT
        elif isinstance(max_episode_steps, int) and max_episode_steps >= 1:
            horizon = max_episode_steps
        else:
            raise ValueError(f"max_episode_steps must be an int >= 1 (or None/-1: no limit), got {max_episode_steps!r}")
        self._setup(envs.make(task, "mjx", horizon=horizon, **config), num_envs)

    @classmethod
    def from_env(cls, env, num_envs: int) -> "MJXVectorEnv":
        """Vectorise a pure-JAX env of the ``envs.base.Env`` contract (its ``step`` auto-resets at its horizon,
        keeping the finished step's obs in ``info["final_obs"]``) that is already built."""
        self = cls.__new__(cls)
        self._setup(env, num_envs)
        return self

    def _setup(self, env, num_envs: int) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.num_envs = int(num_envs)
        self.task_env = env
        self.single_observation_space, self.single_action_space = _spaces(env)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        reset = lambda key, episode: env.reset(jax.random.fold_in(key, episode))
        self._reset_fn = jax.jit(jax.vmap(reset, in_axes=(0, None)))
        self._step_fn = jax.jit(jax.vmap(env.step))
        self.state = None  # the batched envs.base.State
        self._keys, self._episode = None, 0

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        if options:
            raise ValueError(f"reset takes no options (every env resets), got {sorted(options)}")
        if seed is None or isinstance(seed, (int, np.integer)):
            super().reset(seed=None if seed is None else int(seed))
        if seed is not None or self._keys is None:
            if seed is None:
                seeds = [int(s) for s in self.np_random.integers(2**63, size=self.num_envs)]
            elif isinstance(seed, (int, np.integer)):
                seeds = [int(seed) + i for i in range(self.num_envs)]
            else:
                seeds = list(seed)
                if len(seeds) != self.num_envs or any(s is None for s in seeds):
                    raise ValueError(f"seed must be an int or a list of {self.num_envs} ints, got {seed!r}")
            self._keys, self._episode = jnp.stack([seed_key(s) for s in seeds]), 0
        self.state = self._reset_fn(self._keys, self._episode)
        self._episode += 1
        return np.array(self.state.obs, dtype=np.float32), {}

    def step(self, actions):
        if self.state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        actions = _check_actions(actions, self.action_space.shape, "actions (one row per env)")
        self.state = state = self._step_fn(self.state, jnp.asarray(actions))
        obs, reward, truncated, final_obs, metrics = jax.device_get(
            (state.obs, state.reward, state.truncated, state.info["final_obs"], state.metrics))
        done = np.asarray(truncated) > 0
        info: dict[str, Any] = {}
        for key, value in metrics.items():  # this step's metrics belong to the finished episode where done
            info[key], info[f"_{key}"] = np.where(done, 0, value).astype(np.float32), ~done
        if done.any():
            info["final_obs"] = np.where(done[:, None], final_obs, 0).astype(np.float32)
            info["_final_obs"] = done.copy()
            final_info = {}
            for key, value in metrics.items():
                final_info[key], final_info[f"_{key}"] = np.where(done, value, 0).astype(np.float32), done.copy()
            info["final_info"], info["_final_info"] = final_info, done.copy()
        return (np.array(obs, dtype=np.float32), np.asarray(reward, dtype=np.float64),
                np.zeros(self.num_envs, dtype=bool), done, info)

    def render(self):
        """Nothing to render (``render_mode`` is None): returns None."""
        return None
