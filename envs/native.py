"""Lift and Door on C MuJoCo: the task's own model and JAX functions (``envs.task``), stepped by MuJoCo's C engine.

``NativeEnv`` (``envs.make(name, backend="mujoco", n=N, **EnvConfig fields)``) holds N ``mujoco.MjData`` of ONE
``mujoco.MjModel``, the task's ``mj_model`` (the dieted scene and its solver settings). A control step runs the
task's substeps in robosuite's ``lite_physics`` order, as ``envs.mjx_env.MjxEnv.step`` does: per substep ``mj_step1`` of
every env (position and velocity stages), then one jitted, vmapped call computes the batch's OSC torques from each
env's ``mj_fullM``, ``mj_jacSite`` and ``qfrc_bias`` (the goal and grip are set once per control step, after the
first substep's position stage), then ``mj_step2`` of every env (actuation, constraint solve, Euler). After the last
substep one jitted, vmapped call of the task's ``outcome`` and ``diverged`` reads a ``Snapshot`` of the C state
and its padded ``Contacts``. So the placement (``sample_initial``), observation, reward (with the grasp contact
test), OSC and divergence rule are the task's functions called on C MuJoCo's state, the same ones MJX calls.

Door's placement lives in the model (``Task.model_overrides``: the door root's body_pos/body_quat). The envs
share one model, so each env writes its rows into it before each of its position stages (``mj_step1``,
``mj_fwdPosition``), the only stages that read them: two 3- and 4-float writes per env and substep.

A step ends an episode at the horizon or where it diverged (``Task.outcome``: non-finite or |qvel| above
``physics.max_speed``, and also where C MuJoCo reset a bad state itself, as ``RobosuiteEnv`` reports); the env then
restarts from ``sample_initial`` of its episode key, as MJX's auto-reset does.

``get_state()``/``set_state(states)`` carry each env's whole state (MuJoCo's ``mjSTATE_INTEGRATION``, what
``mj_step`` reads of the past, and the episode bookkeeping beside it), so a checkpointed run continues the same
episodes: stepping on from ``set_state(get_state())`` gives the same numbers as never stopping.

Per env it costs its MjData: ~0.5 MB resident (benchmarks/NOTES.md §17). Each MjData reserves the model's arena
(robosuite's ``nconmax``/``njmax``: ~1.3 GB of *virtual* memory) but touches only the pages it uses.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from envs.base import State
from envs.task import EnvConfig, Task

# C MuJoCo's own resets of a bad state (non-finite or beyond 1e10 qpos, qvel or qacc) within mj_step1/mj_step2.
C_RESETS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)
CONTROL_FIELDS = ("qpos", "qvel", "qfrc_bias", "site_xpos", "site_xmat")  # what the OSC reads
OUTCOME_FIELDS = ("qpos", "qvel", "xpos", "xquat", "site_xpos", "site_xmat")  # what observation and reward read
# Eigen on one thread: the batch's many small matmuls cost 3.6x less CPU time than spread over threads that
# mostly wait (OSC of 1,000 envs: 5.8 vs 21 ms per substep, benchmarks/NOTES.md §17).
XLA_OPTIONS = {"xla_cpu_multi_thread_eigen": False}
MIN_CONTACTS = 16  # padded contact slots per env at first; doubled whenever an env has more contacts
PHYSICS_STATE = mujoco.mjtState.mjSTATE_INTEGRATION  # everything mj_step reads of the past (warm start included)


@struct.dataclass
class Contacts:
    """C MuJoCo's contact list as the task's contact test reads it, padded with non-touching slots (geoms -1,
    dist 1 > includemargin 0)."""

    geom1: jax.Array
    geom2: jax.Array
    dist: jax.Array
    includemargin: jax.Array


@struct.dataclass
class Snapshot:
    """The ``mjx.Data`` fields the task's functions read, filled from MjData (site_xmat reshaped to [nsite, 3, 3]
    as in MJX). Fields a call does not read are None."""

    qpos: jax.Array
    qvel: jax.Array
    site_xpos: jax.Array
    site_xmat: jax.Array
    qfrc_bias: jax.Array | None = None
    xpos: jax.Array | None = None
    xquat: jax.Array | None = None


def _raw_keys(keys) -> np.ndarray:
    """PRNG keys as raw uint32 data (a typed key array is unwrapped)."""
    if jax.dtypes.issubdtype(getattr(keys, "dtype", None), jax.dtypes.prng_key):
        keys = jax.random.key_data(keys)
    return np.asarray(keys, np.uint32)


class NativeEnv:
    """``n`` envs of one task on C MuJoCo, stepped as a batch (module doc).

    Batch contract (the host envs' ``dspear_jax.host_workers.HostEnvs``): ``reset(keys[n]) -> obs[n, obs]``;
    ``step(actions[n, 4]) -> State`` (``envs.base.State`` of the batch: obs after auto-reset, reward, done,
    truncated, ``info["final_obs"]``, ``metrics``: {name: float32[n]}, the task's terms and ``diverged``; no
    ``pipeline_state``), the metrics also kept in ``metrics``; ``reset_to(index, qpos, qvel, key, placement=None)``
    starts env ``index`` from a physics state as ``MjxEnv.reset_to`` does;
    ``get_state()`` is each env's whole state (a picklable dict per env) and ``set_state`` puts such a list back.
    ``single()`` is the State-contract view of a batch of one (``envs.base``: parity harness, evaluation).
    Episode bookkeeping per env: ``steps``, ``rng`` (raw key of the next episode), ``grip``, ``initial_joint``,
    ``placement`` ({name: [n, ...]}). ``start`` and ``position_stage`` are the steps' own stages, which
    benchmarks/ wrap to read the C state where a step restarts an env or between substeps.
    """

    def __init__(self, task: Task, n: int):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"NativeEnv: n is the number of envs in the batch, an int >= 1; got {n!r}")
        self.task, self.n, self.config = task, int(n), task.config
        self.model = m = task.mj_model
        self.observation_size, self.action_size = task.observation_size, task.action_size
        self.datas = [mujoco.MjData(m) for _ in range(self.n)]
        # numpy views into each MjData, made once: a field's view costs as much as reading it
        self._views = {f: [getattr(d, f) for d in self.datas] for f in {*CONTROL_FIELDS, *OUTCOME_FIELDS, "qM", "ctrl"}}
        self._mass = np.zeros((self.n, m.nv, m.nv))
        self._jac_pos, self._jac_ori = np.zeros((self.n, 3, m.nv)), np.zeros((self.n, 3, m.nv))
        self._contact_slots = MIN_CONTACTS
        self._overrides: list[list] = [[] for _ in range(self.n)]  # per env: (model array, row, value) to write
        self.steps = np.zeros(self.n, np.int32)
        self.rng = np.zeros((self.n, 2), np.uint32)
        self.grip = np.zeros((self.n, 2), np.float32)
        self.initial_joint = np.zeros((self.n, len(task.arm_qpos)), np.float32)
        self.placement: dict[str, np.ndarray] = {}
        self.obs: np.ndarray | None = None
        self.metrics: dict[str, np.ndarray] = {}
        self._functions = _batched_functions(task)

    @property
    def horizon(self) -> int:
        return self.config.horizon

    def single(self) -> "NativeSingle":
        """This batch of one as one env with the ``envs.base`` State contract."""
        return NativeSingle(self)

    # ----- batch API ------------------------------------------------------------------------------
    def reset(self, keys) -> np.ndarray:
        """A new episode in every env, env i's from ``sample_initial(keys[i])``: obs float32[n, observation_size]."""
        keys = _raw_keys(keys)
        if keys.shape != (self.n, 2):
            raise ValueError(f"NativeEnv.reset: keys has shape {keys.shape}, expected ({self.n}, 2) (one raw PRNG "
                             "key per env, e.g. jax.random.split(key, n))")
        qpos, placement, rng = self._functions.sample(keys)
        self.placement = {k: np.array(v) for k, v in placement.items()}
        qpos, rng = np.asarray(qpos), np.asarray(rng)
        for e in range(self.n):
            self.start(e, qpos[e], np.zeros(self.model.nv), rng[e])
        self.obs, self.metrics = self._observe_starts()
        return self.obs.copy()

    def reset_to(self, index: int, qpos, qvel, key, placement: dict | None = None) -> np.ndarray:
        """Start env ``index`` from a physics state in robosuite's layout (``MjxEnv.reset_to``'s rules: the arm
        joints become the nullspace target, ``placement`` is sampled from ``key`` if None): that env's obs."""
        if self.obs is None:
            raise ValueError("NativeEnv.reset_to: reset(keys) the batch first (the other envs need episodes too)")
        qpos, qvel = np.asarray(qpos, np.float32), np.asarray(qvel, np.float32)
        if qpos.shape != (self.model.nq,) or qvel.shape != (self.model.nv,):
            raise ValueError(f"NativeEnv.reset_to: qpos/qvel must have shapes ({self.model.nq},)/({self.model.nv},), "
                             f"got {qpos.shape}/{qvel.shape}")
        placement, rng = self.task.placement_for(qpos, _raw_keys(key), placement)
        for name, value in placement.items():
            self.placement[name][index] = np.asarray(value)
        self.start(index, qpos, qvel, np.asarray(rng))
        obs, metrics = self._observe_starts()
        self.obs[index] = obs[index]
        for name, value in metrics.items():
            self.metrics[name][index] = value[index]
        return self.obs[index].copy()

    def step(self, actions) -> State:
        """One control step of every env (``MjxEnv.step``'s semantics, auto-reset included)."""
        if self.obs is None:
            raise ValueError("NativeEnv.step: reset(keys) first")
        actions = np.asarray(actions, np.float32)
        if actions.shape != (self.n, self.action_size):
            raise ValueError(f"NativeEnv.step: actions has shape {actions.shape}, expected ({self.n}, "
                             f"{self.action_size}) (one action per env of the batch)")
        p = self._functions
        c_resets = self._c_resets()
        for substep in range(self.config.physics.substeps):
            self.position_stage()
            snapshot = self._snapshot(CONTROL_FIELDS)
            if substep == 0:  # robosuite sets the goal once per control step, after the first position stage
                goal_pos, goal_mat, grip, grip_ctrl = p.control(snapshot, actions, self.grip)
            ctrl = np.asarray(p.torques(snapshot, self._mass, self._jac_pos, self._jac_ori, goal_pos, goal_mat,
                                        self.initial_joint, grip_ctrl), np.float64)
            for data, view, row in zip(self.datas, self._views["ctrl"], ctrl):
                view[:] = row
                mujoco.mj_step2(self.model, data)
        c_reset = self._c_resets() > c_resets
        obs, reward, metrics, diverged = jax.device_get(p.outcome(self._snapshot(OUTCOME_FIELDS), self._contacts(),
                                                                  self.obs, c_reset))
        self.grip = np.array(grip)
        self.steps += 1
        truncated = (self.steps >= self.horizon) | diverged
        final_obs, obs = obs, obs.copy()
        if truncated.any():
            ended = np.nonzero(truncated)[0]
            qpos, placement, rng = jax.device_get(p.sample(self.rng))
            for e in ended:
                for name, value in placement.items():
                    self.placement[name][e] = value[e]
                self.start(e, qpos[e], np.zeros(self.model.nv), rng[e])
            obs[ended] = self._observe_starts()[0][ended]
        self.obs, self.metrics = obs, {k: np.array(v) for k, v in metrics.items()}
        flag = truncated.astype(np.float32)
        return State(pipeline_state=None, obs=obs.copy(), reward=np.asarray(reward, np.float32), done=flag,
                     truncated=flag, info={"final_obs": final_obs},
                     metrics={k: v.copy() for k, v in self.metrics.items()})

    def get_state(self) -> list[dict]:
        """Each env's whole state, one picklable dict of numpy arrays per env: MuJoCo's integration state and the
        episode bookkeeping (step count, next episode key, grip, nullspace target, placement, last observation and
        metrics); ``set_state`` continues from it exactly."""
        if self.obs is None:
            raise ValueError("NativeEnv.get_state: reset(keys) first (the envs have no episodes yet)")
        size = mujoco.mj_stateSize(self.model, PHYSICS_STATE)
        states = []
        for e, data in enumerate(self.datas):
            physics = np.empty(size)
            mujoco.mj_getState(self.model, data, physics, PHYSICS_STATE)
            states.append(dict(physics=physics, steps=self.steps[e].copy(), rng=self.rng[e].copy(),
                               grip=self.grip[e].copy(), initial_joint=self.initial_joint[e].copy(),
                               placement={k: v[e].copy() for k, v in self.placement.items()}, obs=self.obs[e].copy(),
                               metrics={k: v[e].copy() for k, v in self.metrics.items()},
                               contact_slots=self._contact_slots))
        return states

    def set_state(self, states: list[dict]) -> None:
        """Every env continued from ``get_state()``'s list (of a batch of this task and size, or slices of such
        batches joined in env order)."""
        if len(states) != self.n:
            raise ValueError(f"NativeEnv.set_state: {len(states)} env states for a batch of {self.n}; pass "
                             "get_state() of a batch of the same size")
        stacked = lambda field: np.stack([s[field] for s in states])  # noqa: E731
        self.steps, self.rng, self.grip = stacked("steps"), stacked("rng"), stacked("grip")
        self.initial_joint, self.obs = stacked("initial_joint"), stacked("obs")
        self.placement = {k: np.stack([s["placement"][k] for s in states]) for k in states[0]["placement"]}
        self.metrics = {k: np.stack([s["metrics"][k] for s in states]) for k in states[0]["metrics"]}
        self._contact_slots = max(s["contact_slots"] for s in states)  # the outcome function's padded shape as it was
        for e, (data, state) in enumerate(zip(self.datas, states)):
            mujoco.mj_resetData(self.model, data)
            mujoco.mj_setState(self.model, data, state["physics"], PHYSICS_STATE)
            self._overrides[e] = self._model_rows(e)

    # ----- internals ------------------------------------------------------------------------------
    def start(self, e: int, qpos: np.ndarray, qvel: np.ndarray, rng: np.ndarray) -> None:
        """Env ``e`` at a new episode's state (its placement already in ``self.placement``): fresh data (the solver
        warm-starts from zero, as after robosuite's reset), then the position and velocity stages."""
        data, m = self.datas[e], self.model
        mujoco.mj_resetData(m, data)
        data.qpos[:], data.qvel[:] = qpos, qvel
        self._overrides[e] = self._model_rows(e)
        for array, row, value in self._overrides[e]:
            array[row] = value
        mujoco.mj_fwdPosition(m, data)
        mujoco.mj_fwdVelocity(m, data)
        self.steps[e], self.rng[e], self.grip[e] = 0, rng, 0.0
        self.initial_joint[e] = np.asarray(qpos, np.float32)[self.task.arm_qpos]

    def _model_rows(self, e: int) -> list:
        """Env ``e``'s placement as the model rows its position stages write: (model array, row, value)."""
        placement = {name: value[e] for name, value in self.placement.items()}
        return [(getattr(self.model, field), row, np.asarray(value, np.float64))
                for field, (row, value) in self.task.model_overrides(placement).items()]

    def _observe_starts(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Every env's observation and metrics (diverged 0) of its current state, as an episode start reports."""
        obs, metrics = jax.device_get(self._functions.start(self._snapshot(OUTCOME_FIELDS), self._contacts()))
        return np.array(obs), {k: np.array(v) for k, v in metrics.items()}

    def position_stage(self) -> None:
        """Every env's mj_step1 (its model rows written first), then the mass matrix and Jacobians the OSC reads."""
        m, site = self.model, self.task.eef_site
        for e, (data, qm) in enumerate(zip(self.datas, self._views["qM"])):
            for array, row, value in self._overrides[e]:
                array[row] = value
            mujoco.mj_step1(m, data)
            mujoco.mj_fullM(m, self._mass[e], qm)
            mujoco.mj_jacSite(m, data, self._jac_pos[e], self._jac_ori[e], site)

    def _snapshot(self, fields: tuple[str, ...]) -> Snapshot:
        arrays = {f: np.stack(self._views[f]) for f in fields}
        arrays["site_xmat"] = arrays["site_xmat"].reshape(self.n, -1, 3, 3)
        return Snapshot(**arrays)

    def _contacts(self) -> Contacts:
        most = max(data.ncon for data in self.datas)
        while self._contact_slots < most:  # a new padded size compiles the outcome once more
            self._contact_slots *= 2
        shape = (self.n, self._contact_slots)
        geom1, geom2 = np.full(shape, -1, np.int32), np.full(shape, -1, np.int32)
        dist, margin = np.ones(shape), np.zeros(shape)
        for e, data in enumerate(self.datas):
            if k := data.ncon:
                c = data.contact
                geom1[e, :k], geom2[e, :k], dist[e, :k], margin[e, :k] = c.geom1, c.geom2, c.dist, c.includemargin
        return Contacts(geom1, geom2, dist, margin)

    def _c_resets(self) -> np.ndarray:
        return np.array([sum(data.warning[w].number for w in C_RESETS) for data in self.datas])


@dataclasses.dataclass(frozen=True)
class _BatchedFunctions:
    """The task's functions, jitted and vmapped over a batch (traced at ``physics.matmul_precision``)."""

    sample: callable  # keys [n, 2] -> (qpos, placement, next keys)
    start: callable  # (Snapshot, Contacts) -> (obs, metrics)
    control: callable  # (Snapshot, actions, grip) -> (goal_pos, goal_mat, grip, grip_ctrl)
    torques: callable  # (Snapshot, mass, jac_pos, jac_ori, goal_pos, goal_mat, initial_joint, grip_ctrl) -> ctrl
    outcome: callable  # (Snapshot, Contacts, previous obs, C reset) -> (obs, reward, metrics, diverged)


_BATCHED_FUNCTIONS: dict = {}


def clear_batched_functions() -> None:
    """Forget the traced functions: the next batch traces its task's functions afresh (benchmarks/ that change a
    module constant the functions read, such as ``osc.CONDITIONING``)."""
    _BATCHED_FUNCTIONS.clear()


def _batched_functions(task: Task) -> _BatchedFunctions:
    """One set per task class and config up to the horizon (which no function reads), so batches, their
    evaluation envs and tasks of other horizons share the traced and compiled functions."""
    key = (type(task), dataclasses.replace(task.config, horizon=1))
    if key not in _BATCHED_FUNCTIONS:
        _BATCHED_FUNCTIONS[key] = _build_batched_functions(task)
    return _BATCHED_FUNCTIONS[key]


def _build_batched_functions(task: Task) -> _BatchedFunctions:
    precision = task.config.physics.matmul_precision
    nu = task.mj_model.nu

    def batched(f):
        def at_precision(*args):
            with jax.default_matmul_precision(precision):
                return f(*args)
        return jax.jit(jax.vmap(at_precision), compiler_options=XLA_OPTIONS)

    def control(snapshot, action, grip):
        goal_pos, goal_mat = task.goal(snapshot, action)
        return goal_pos, goal_mat, *task.grip(grip, action)

    def torques(snapshot, mass, jac_pos, jac_ori, goal_pos, goal_mat, initial_joint, grip_ctrl):
        arm = task.osc_torques(mass, jac_pos, jac_ori, snapshot, goal_pos, goal_mat, initial_joint)
        return task.ctrl(jnp.zeros(nu), arm, grip_ctrl)

    def outcome(snapshot, contacts, previous_obs, c_reset):
        diverged = task.diverged(snapshot) | c_reset
        return *task.outcome(snapshot, contacts, previous_obs, diverged), diverged

    return _BatchedFunctions(sample=batched(task.sample_initial), start=batched(task.start), control=batched(control),
                             torques=batched(torques), outcome=batched(outcome))


class NativeSingle:
    """A ``NativeEnv`` of one env behind the ``envs.base`` State contract: ``reset(key)``, ``step(state, action[4])``,
    ``reset_to(qpos, qvel, key, placement=None)``, ``horizon``, ``observation_size``, ``action_size``.

    Like ``envs.robosuite_env.RobosuiteEnv`` it is stateful: ``step`` continues only the State returned last.
    ``State.pipeline_state`` is the env's live ``mujoco.MjData``; ``info`` holds ``steps``, ``rng``, ``placement``,
    ``initial_joint``, ``grip`` and ``final_obs`` as MJX's does; ``metrics`` MJX's names (float32 scalars).
    """

    def __init__(self, batch: NativeEnv):
        if batch.n != 1:
            raise ValueError(f"NativeSingle views a batch of one env, got n={batch.n}; make one with "
                             "envs.make(name, backend='mujoco', n=1)")
        self.batch, self.task, self.config = batch, batch.task, batch.config
        self.mj_model = batch.model
        self.observation_size, self.action_size = batch.observation_size, batch.action_size
        self._last: State | None = None

    @property
    def horizon(self) -> int:
        return self.batch.horizon

    def reset(self, key) -> State:
        self.batch.reset(_raw_keys(key)[None])
        return self._state(0.0, 0.0, self.batch.obs[0])

    def reset_to(self, qpos, qvel, key, placement: dict | None = None) -> State:
        if self.batch.obs is None:
            self.batch.reset(_raw_keys(key)[None])
        self.batch.reset_to(0, qpos, qvel, key, placement)
        return self._state(0.0, 0.0, self.batch.obs[0])

    def step(self, state: State, action) -> State:
        if self._last is None or state is not self._last:
            raise ValueError("NativeSingle.step: C MuJoCo cannot rewind; pass the State returned by the last "
                             "reset/step")
        action = np.asarray(action, np.float32)
        if action.shape != (self.action_size,):
            raise ValueError(f"NativeSingle.step: action has shape {action.shape}, expected ({self.action_size},) "
                             "(one env's action; step a batch with NativeEnv.step)")
        out = self.batch.step(action[None])
        return self._state(out.reward[0], out.done[0], out.info["final_obs"][0])

    def _state(self, reward, done, final_obs) -> State:
        b = self.batch
        info = dict(steps=np.int32(b.steps[0]), rng=b.rng[0].copy(),
                    placement={k: v[0].copy() for k, v in b.placement.items()},
                    initial_joint=b.initial_joint[0].copy(), grip=b.grip[0].copy(), final_obs=np.array(final_obs))
        self._last = State(pipeline_state=b.datas[0], obs=b.obs[0].copy(), reward=np.float32(reward),
                           done=np.float32(done), truncated=np.float32(done), info=info,
                           metrics={k: np.float32(v[0]) for k, v in b.metrics.items()})
        return self._last


@dataclasses.dataclass(frozen=True)
class Factory:
    """Picklable maker of native envs for ``dspear_jax.host_workers.open_envs`` and ``runner.HostSteppedRunner``:
    ``Factory("Lift")()`` is a single env (what the trainer reads sizes from and evaluation plays),
    ``make_batch(n)`` a batch of n. All of one task and config share one task (model, traced functions) per
    process.

    Fields:
      name: "Lift" or "Door".
      config: the task's ``envs.task.EnvConfig``.
    """

    name: str
    config: EnvConfig = EnvConfig()

    def __call__(self) -> NativeSingle:
        return NativeEnv(shared_task(self.name, self.config), 1).single()

    def make_batch(self, n: int) -> NativeEnv:
        return NativeEnv(shared_task(self.name, self.config), n)


@functools.lru_cache(maxsize=None)
def shared_task(name: str, config: EnvConfig = EnvConfig()) -> Task:
    """The task ``name`` ("Lift" | "Door") with ``config``, built once per process (its scene takes seconds) and
    shared by every native env of that task and config: mutate its ``mj_model`` for all of them or for none."""
    if name == "Lift":
        from envs.lift import LiftTask as task
    elif name == "Door":
        from envs.door import DoorTask as task
    else:
        raise ValueError(f"unknown task {name!r}; valid: Lift, Door")
    return task(config)
