"""The check path: robosuite 1.5.1 itself (Panda, OSC_POSITION) behind the MJX env's methods.

``RobosuiteEnv`` runs unmodified robosuite on the host and returns ``envs.base.State`` so that the
same code (parity harness, evaluation, scripted policies) drives either backend. robosuite is
stateful: ``step`` accepts only the State returned by the previous ``reset``/``step``.

Differences from robosuite's GymWrapper, on purpose:
  - the horizon ends an episode as *truncated* (GymWrapper reports it as terminated);
  - ``step`` auto-resets like the MJX env (the finished step's obs in ``info["final_obs"]``);
  - ``reset(key)`` seeds robosuite from a JAX key, leaving numpy's global RNG as it was.

``get_state(state)``/``set_state(saved)`` carry an episode in progress across processes (a checkpoint): the
episode's reset key and the actions taken since. Replaying them rebuilds everything robosuite keeps (its sim,
the model's cube size and placement, the controllers' goals, the robots' buffers and observables, the clock)
bit for bit, because robosuite is deterministic given its seed and actions; a whole state restore would have to
know every such field of robosuite's. It costs the episode's steps once, on resume.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import robosuite
from robosuite.controllers import load_composite_controller_config
from robosuite.controllers.parts.controller_factory import load_part_controller_config

from envs.base import State

# GymWrapper's default keys for one robot without cameras, in its order.
OBS_KEYS = ("object-state", "robot0_proprio-state")
TASKS = ("Lift", "Door")


@dataclasses.dataclass(frozen=True)
class RobosuiteConfig:
    """robosuite settings of the check path (defaults: the paper's protocol, docs/design.md).

    Fields:
      horizon: control steps per episode; reaching it truncates (not a terminal).
      control_freq: control steps per second (20 Hz: 25 physics substeps of 2 ms).
      reward_shaping: robosuite's shaped reward (the paper's setting).
      reward_scale: robosuite's reward scale (1: at most 1 per step).
      hard_reset: robosuite's default True rebuilds the model every reset, which re-samples Lift's
        cube size within robosuite's [0.020, 0.022] m; False keeps the model built at construction.
      use_latch: Door only; the handle must be turned before the door opens (robosuite's default).
    """

    horizon: int = 500
    control_freq: int = 20
    reward_shaping: bool = True
    reward_scale: float = 1.0
    hard_reset: bool = True
    use_latch: bool = True

    def __post_init__(self):
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if 500 % self.control_freq:
            raise ValueError(f"control_freq must divide the 500 Hz physics rate, got {self.control_freq}")


def osc_position_config() -> dict:
    """Panda's composite controller with OSC_POSITION on the arm and robosuite's GRIP gripper.

    In robosuite 1.5.1, changing only ``type`` of the BASIC config keeps OSC_POSE's 6-value output limits and
    crashes on the first step, so the whole arm part is replaced by robosuite's OSC_POSITION default.
    Only the ``right`` part is kept: a Panda has no others (robosuite warns at every reset otherwise).
    """
    config = load_composite_controller_config(controller="BASIC", robot="Panda")
    arm = load_part_controller_config(default_controller="OSC_POSITION")
    arm["gripper"] = config["body_parts"]["right"]["gripper"]
    config["body_parts"] = {"right": arm}
    return config


def _seed_from_key(key: jax.Array) -> int:
    """A numpy seed that is a deterministic function of a JAX key (raw or typed)."""
    return int(jax.random.bits(key, (), jnp.uint32))


class RobosuiteEnv:
    """robosuite's Lift or Door with the same ``reset``/``step``/``reset_to`` as the MJX env.

    Observation (float32, GymWrapper order): ``object-state`` then ``robot0_proprio-state``;
    ``envs.scripted`` documents the slices. ``raw`` is the robosuite env, for the parity harness.
    """

    def __init__(self, task: str, config: RobosuiteConfig = RobosuiteConfig()):
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
        self.task = task
        self.config = config
        kwargs = dict(use_latch=config.use_latch) if task == "Door" else {}
        self.raw = robosuite.make(
            task,
            robots="Panda",
            controller_configs=osc_position_config(),
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            use_object_obs=True,
            reward_shaping=config.reward_shaping,
            reward_scale=config.reward_scale,
            control_freq=config.control_freq,
            horizon=config.horizon,
            hard_reset=config.hard_reset,
            **kwargs,
        )
        self.action_size = int(self.raw.action_dim)
        self.observation_size = int(self._flatten(self.raw._get_observations(force_update=True)).size)
        self._last: State | None = None  # robosuite cannot rewind: step only continues this state
        self._diverged = 0.0  # whether C MuJoCo reset a diverged state during the last step (metrics["diverged"])
        # The episode in progress as its reset key and actions since (get_state); key None: started by reset_to.
        self._episode_key: np.ndarray | None = None
        self._actions: list[np.ndarray] = []

    @property
    def horizon(self) -> int:
        """Control steps per episode (the training computation's evaluation length)."""
        return self.config.horizon

    @staticmethod
    def _flatten(obs_dict) -> np.ndarray:
        return np.concatenate([np.asarray(obs_dict[k], np.float32).ravel() for k in OBS_KEYS])

    def metrics(self) -> dict[str, np.ndarray]:
        """Reward terms of the current sim state from robosuite's own staged quantities (MJX's keys).

        Lift: reach = 1 - tanh(10 |eef - cube|), grasp = robosuite's ``_check_grasp`` (0/1), lift =
        robosuite's ``_check_success`` (cube > table + 0.04), success = lift. Door: reach = 1 - tanh(10
        |eef - handle|), handle = min(|latch angle| / (pi/2), 1), open = ``_check_success`` (hinge >
        0.3), success = open. The shaped reward is (reach + 0.25 grasp) / 2.25 or 1 (Lift) and
        0.25 reach + 0.25 handle or 1 (Door). diverged = 1 after a step in which C MuJoCo found the state
        diverged and reset it (its BADQPOS/BADQVEL/BADQACC warnings), else 0.
        """
        env = self.raw
        gripper = env.robots[0].gripper
        success = float(env._check_success())
        if self.task == "Lift":
            dist = env._gripper_to_target(gripper, env.cube.root_body, target_type="body", return_distance=True)
            grasp = float(env._check_grasp(gripper=gripper, object_geoms=env.cube))
            terms = dict(reach=1.0 - np.tanh(10.0 * dist), grasp=grasp, lift=success)
        else:
            dist = np.linalg.norm(env._gripper_to_handle)
            latch = env.sim.data.qpos[env.handle_qpos_addr] if self.config.use_latch else 0.0
            terms = dict(reach=1.0 - np.tanh(10.0 * dist), handle=min(abs(latch) / (0.5 * np.pi), 1.0), open=success)
        terms["success"] = success
        terms["diverged"] = self._diverged
        return {k: np.float32(v) for k, v in terms.items()}

    def _bad_states(self) -> int:
        """How often C MuJoCo has found this sim's qpos, qvel or qacc non-finite or beyond 1e10 (it then resets
        the state to the model's reference pose and warns)."""
        warning = self.raw.sim.data._data.warning
        return sum(int(warning[int(w)].number) for w in (mujoco.mjtWarning.mjWARN_BADQPOS,
                                                         mujoco.mjtWarning.mjWARN_BADQVEL,
                                                         mujoco.mjtWarning.mjWARN_BADQACC))

    def _state(self, obs_dict, reward, done, truncated, key, steps) -> State:
        obs = self._flatten(obs_dict)
        state = State(
            pipeline_state=None,
            obs=obs,
            reward=np.float32(reward),
            done=np.float32(done),
            truncated=np.float32(truncated),
            info=dict(rng=key, steps=np.int32(steps), placement=self.placement(), final_obs=obs),
            metrics=self.metrics(),
        )
        self._last = state
        return state

    def reset(self, key: jax.Array) -> State:
        """A new episode; robosuite's placement, joint noise (and cube size) seeded from ``key``."""
        self._episode_key, self._actions = np.asarray(key), []
        key, sub = jax.random.split(key)
        saved = np.random.get_state()  # robosuite draws from numpy's global RNG
        np.random.seed(_seed_from_key(sub))
        self._diverged = 0.0
        try:
            obs_dict = self.raw.reset()
        finally:
            np.random.set_state(saved)
        return self._state(obs_dict, 0.0, 0.0, 0.0, key, 0)

    def placement(self) -> dict[str, np.ndarray]:
        """The object placement robosuite keeps in the model (Door: its root body's pose; Lift: none)."""
        if self.task == "Lift":
            return {}
        body = self.raw.sim.model.body_name2id(self.raw.door.root_body)
        model = self.raw.sim.model
        return dict(door_pos=np.array(model.body_pos[body]), door_quat=np.array(model.body_quat[body]))

    def reset_to(self, qpos, qvel, key: jax.Array, placement: dict | None = None) -> State:
        """Start an episode from a joint state and, for Door, optionally a door placement.

        Rebuilds what robosuite's reset derives from the joint state: the controller (its goal and
        its nullspace target, the initial joints), the robot's buffers, the episode clock.
        ``placement`` (``placement()``'s keys) moves the door; ``None`` keeps the current one.
        """
        env, sim = self.raw, self.raw.sim
        if placement:
            if self.task == "Lift":
                raise ValueError("Lift's placement is part of qpos (the cube's free joint): pass placement=None")
            body = sim.model.body_name2id(env.door.root_body)
            sim.model.body_pos[body] = np.asarray(placement["door_pos"])
            sim.model.body_quat[body] = np.asarray(placement["door_quat"])
        qpos, qvel = np.asarray(qpos, np.float64), np.asarray(qvel, np.float64)
        if qpos.shape != (sim.model.nq,) or qvel.shape != (sim.model.nv,):
            raise ValueError(f"qpos/qvel must have shapes ({sim.model.nq},)/({sim.model.nv},), "
                             f"got {qpos.shape}/{qvel.shape}")
        sim.data.qpos[:] = qpos
        sim.data.qvel[:] = qvel
        sim.forward()
        for robot in env.robots:
            # robot.reset(deterministic=True) writes init_qpos to the arm and rebuilds the controller
            # from the sim: point init_qpos at the requested arm joints for that call.
            default = robot.init_qpos
            robot.init_qpos = qpos[robot._ref_joint_pos_indexes]
            try:
                robot.reset(deterministic=True)
            finally:
                robot.init_qpos = default
        sim.data.qvel[:] = qvel
        sim.forward()
        env.timestep, env.cur_time, env.done = 0, 0, False
        self._diverged = 0.0
        self._episode_key, self._actions = None, []
        env._obs_cache = {}
        for observable in env._observables.values():
            observable.reset()
        return self._state(env._get_observations(force_update=True), 0.0, 0.0, 0.0, key, 0)

    def step(self, state: State, action) -> State:
        """One control step; at the horizon the episode is truncated and a new one starts."""
        if state is not self._last:
            raise ValueError("robosuite cannot rewind: pass the State returned by the last reset/step")
        action = np.asarray(action, np.float64)
        if action.shape != (self.action_size,):
            raise ValueError(f"RobosuiteEnv.step: action has shape {action.shape}, expected ({self.action_size},) "
                             "(one env's action: robosuite steps one env at a time)")
        bad_before = self._bad_states()
        self._actions.append(action)
        obs_dict, reward, done, _ = self.raw.step(action)
        self._diverged = float(self._bad_states() > bad_before)
        steps = int(state.info["steps"]) + 1
        if not done:
            return self._state(obs_dict, reward, 0.0, 0.0, state.info["rng"], steps)
        # robosuite's only episode end is the horizon: a truncation, never a terminal. Auto-reset
        # as the MJX env does: the finished step's reward, metrics and obs (in info), the new obs.
        final = self._state(obs_dict, reward, 1.0, float(steps >= self.config.horizon), state.info["rng"], steps)
        fresh = self.reset(state.info["rng"])
        self._last = final.replace(obs=fresh.obs, info=dict(fresh.info, final_obs=final.obs))
        return self._last

    def get_state(self, state: State) -> dict:
        """The episode of ``state`` (the State returned last) as what ``set_state`` replays: its reset key and the
        actions taken since (picklable numpy arrays)."""
        if state is not self._last:
            raise ValueError("RobosuiteEnv.get_state: pass the State returned by the last reset/step")
        if self._episode_key is None:
            raise ValueError("RobosuiteEnv.get_state: an episode started by reset_to cannot be replayed; only "
                             "episodes started by reset(key) (training's) can be saved")
        return dict(key=self._episode_key.copy(), actions=np.array(self._actions).reshape(-1, self.action_size))

    def set_state(self, saved: dict) -> State:
        """Continue the episode ``get_state`` saved (in this or another env of the same task and config): reset
        from its key and replay its actions; returns the State it had."""
        state = self.reset(saved["key"])
        for action in saved["actions"]:
            state = self.step(state, action)
        return state
