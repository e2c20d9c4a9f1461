"""Shared MJX machinery of Lift and Door: reset, the 25-substep control step with OSC, auto-reset.

A task subclass supplies the object placement, the model it implies, its observation and its reward;
everything here follows how robosuite 1.5.1 steps the simulation with ``lite_physics`` on
(``environments/base.py``): per substep, position/velocity stages, then the controller reads that
state and writes ``ctrl``, then actuation, constraint solve and Euler integration (``mj_step1``,
controller, ``mj_step2``). As in robosuite, observations and rewards after a step read ``qpos``/``qvel``
after the last integration and kinematics/contacts from the last substep's position stage.
"""
from __future__ import annotations

import abc
import dataclasses
import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from dspear_jax import checks
from envs import osc, scene, solver
from envs.base import State


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Episode and simulation settings (defaults: the paper's robosuite protocol).

    Fields:
      horizon: control steps per episode; reaching it truncates (``truncated=1``), it is not a terminal.
      init_noise: std of the gaussian noise on the 7 initial arm joints (robosuite's "default" noise).
      physics: timestep, substeps and solver settings (``envs.scene.PhysicsConfig``).
      osc: controller gains and scaling (``envs.osc.OscConfig``).
    """

    horizon: int = 500
    init_noise: float = 0.02
    physics: scene.PhysicsConfig = scene.PhysicsConfig()
    osc: osc.OscConfig = osc.OscConfig()


def mat2quat(mat: jax.Array) -> jax.Array:
    """Rotation matrix -> quaternion (x, y, z, w) with w >= 0, robosuite's ``transform_utils.mat2quat``."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = mat
    candidates = jnp.array([
        [1 + r00 + r11 + r22, r21 - r12, r02 - r20, r10 - r01],
        [r21 - r12, 1 + r00 - r11 - r22, r01 + r10, r02 + r20],
        [r02 - r20, r01 + r10, 1 - r00 + r11 - r22, r12 + r21],
        [r10 - r01, r02 + r20, r12 + r21, 1 - r00 - r11 + r22],
    ])  # rows are (w, x, y, z) up to scale; the one with the largest diagonal term is best conditioned
    q = candidates[jnp.argmax(jnp.array([r00 + r11 + r22, r00, r11, r22]))]
    q = q / jnp.linalg.norm(q)
    q = jnp.where(q[0] < 0, -q, q)
    return jnp.concatenate([q[1:], q[:1]])


def wxyz_to_xyzw(quat: jax.Array) -> jax.Array:
    return jnp.concatenate([quat[1:], quat[:1]])


class MjxEnv(abc.ABC):
    """Base of ``envs.lift.Lift`` and ``envs.door.Door`` (see their docstrings for the public contract)."""

    task: str  # robosuite environment name, set by the subclass
    observation_size: int
    action_size = 4

    def __init__(self, config: EnvConfig):
        self.config = config
        self.robosuite_env = scene.robosuite_task(self.task)
        self.mj_model = scene.build_model(self.task, config.physics)
        self._model = mjx.put_model(self.mj_model)

        m, robot = self.mj_model, self.robosuite_env.robots[0]
        jnt = lambda name: m.joint(name)
        arm_joints = robot.robot_model.joints
        gripper_joints = robot.gripper["right"].joints
        self._arm_qpos = np.array([jnt(j).qposadr[0] for j in arm_joints])
        self._arm_dof = np.array([jnt(j).dofadr[0] for j in arm_joints])
        self._grip_qpos = np.array([jnt(j).qposadr[0] for j in gripper_joints])
        self._grip_dof = np.array([jnt(j).dofadr[0] for j in gripper_joints])
        self._arm_act = np.array([m.actuator(a).id for a in robot.robot_model.actuators])
        self._grip_act = np.array([m.actuator(a).id for a in robot.gripper["right"].actuators])
        self._eef_site = m.site(robot.gripper["right"].important_sites["grip_site"]).id
        self._eef_site_body = int(m.site_bodyid[self._eef_site])
        self._eef_body = m.body(robot.robot_model.eef_name["right"]).id
        base_site = m.site(f"{robot.robot_model.naming_prefix}right_center").id
        if m.body_weldid[m.site_bodyid[base_site]] != 0:
            raise ValueError("the robot base moves; OSC here assumes a fixed base (robosuite FixedBaseRobot)")
        self._base_site = base_site
        pads = robot.gripper["right"].important_geoms
        self._pad_geoms = np.array([m.geom(pads["left_fingerpad"][0]).id, m.geom(pads["right_fingerpad"][0]).id])
        self._arm_range = m.actuator_ctrlrange[self._arm_act]
        self._grip_range = m.actuator_ctrlrange[self._grip_act]
        self._init_arm = np.asarray(robot.init_qpos, dtype=np.float32)
        self._init_grip = np.asarray(robot.gripper["right"].init_qpos, dtype=np.float32)

    @property
    def horizon(self) -> int:
        """Control steps per episode (the training program's evaluation length)."""
        return self.config.horizon

    # ----- task hooks -----------------------------------------------------------------------------
    @abc.abstractmethod
    def _place(self, key: jax.Array, qpos: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
        """Sample the object placement: returns qpos with it applied and the per-episode model overrides."""

    def model_overrides(self, placement: dict[str, jax.Array]) -> dict[str, tuple[int, jax.Array]]:
        """The model rows an episode's placement sets, ``{field: (row, value)}`` (none by default; Door: its
        root body's pose). Both engines apply them: MJX to its model, ``envs.native`` to C MuJoCo's."""
        return {}

    def _episode_model(self, placement: dict[str, jax.Array]) -> mjx.Model:
        """The MJX model of an episode: ``model_overrides`` applied to the task's model."""
        overrides = self.model_overrides(placement)
        if not overrides:
            return self._model
        return self._model.replace(**{field: getattr(self._model, field).at[row].set(value)
                                      for field, (row, value) in overrides.items()})

    @abc.abstractmethod
    def _object_obs(self, data: mjx.Data) -> jax.Array:
        """robosuite's ``object-state`` observation."""

    @abc.abstractmethod
    def _reward(self, data: mjx.Data) -> tuple[jax.Array, dict[str, jax.Array]]:
        """robosuite's shaped reward (reward_scale 1) and its terms as metrics."""

    # ----- public API -----------------------------------------------------------------------------
    def reset(self, key: jax.Array) -> State:
        """A new episode: noisy initial arm joints, open gripper, object placed by robosuite's sampler."""
        with jax.default_matmul_precision(self.config.physics.matmul_precision):
            return self._sample_start(key, complete=True)

    def _sample_start(self, key: jax.Array, complete: bool) -> State:
        qpos, placement, k_next = self.sample_initial(key)
        return self._start(qpos, jnp.zeros(self.mj_model.nv), placement, k_next, complete)

    def sample_initial(self, key: jax.Array) -> tuple[jax.Array, dict[str, jax.Array], jax.Array]:
        """What ``reset`` samples: (qpos, model-side placement, key for later episodes); no physics."""
        k_noise, k_place, k_next = jax.random.split(key, 3)
        qpos = jnp.asarray(self.mj_model.qpos0, dtype=jnp.float32)
        arm = self._init_arm + self.config.init_noise * jax.random.normal(k_noise, self._init_arm.shape)
        qpos = qpos.at[self._arm_qpos].set(arm).at[self._grip_qpos].set(self._init_grip)
        qpos, placement = self._place(k_place, qpos)
        return qpos, placement, k_next

    def reset_to(self, qpos: jax.Array, qvel: jax.Array, key: jax.Array,
                 placement: dict[str, jax.Array] | None = None) -> State:
        """Start an episode from a physics state in robosuite's qpos/qvel layout.

        The given arm joints become the nullspace target and the grip command starts at 0, as after a
        robosuite reset. ``placement`` holds the model-side object placement (Door: ``door_pos``,
        ``door_quat``, robosuite's ``model.body_pos/body_quat`` of the door's root body); if ``None`` it
        is sampled from ``key``. ``key`` also seeds the episodes that follow.
        """
        placement, k_next = self.placement_for(qpos, key, placement)
        with jax.default_matmul_precision(self.config.physics.matmul_precision):
            return self._start(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32), placement, k_next)

    def placement_for(self, qpos: jax.Array, key: jax.Array, placement: dict[str, jax.Array] | None = None
                      ) -> tuple[dict[str, jax.Array], jax.Array]:
        """``reset_to``'s placement (as given, or sampled from ``key``) and the key of the episodes that follow."""
        k_place, k_next = jax.random.split(key)
        if placement is None:
            _, placement = self._place(k_place, jnp.asarray(qpos, jnp.float32))
        return {k: jnp.asarray(v, jnp.float32) for k, v in placement.items()}, k_next

    def step(self, state: State, action: jax.Array) -> State:
        """One 20 Hz control step (``substeps`` physics steps), auto-resetting when the episode ends.

        The episode ends at the horizon or where the step's simulation diverged (``diverged``): then the step is
        a truncation with zero reward and terms, ``metrics["diverged"] = 1`` and the observation it started from
        as ``info["final_obs"]``, and the env restarts. Traced at ``physics.matmul_precision``.

        ``action`` is one env's float[action_size]; vmap ``step`` for a batch. Any other shape raises a one-line
        ValueError at trace time (``dspear_jax.checks``: nothing at run time).
        """
        checks.expect_shape(f"{type(self).__name__}.step", "action", action, (self.action_size,),
                            " (one env's action; vmap step over a batch of envs)")
        with jax.default_matmul_precision(self.config.physics.matmul_precision):
            return self._step(state, action)

    def _step(self, state: State, action: jax.Array) -> State:
        info = state.info
        model = self._episode_model(info["placement"])
        grip, grip_ctrl = self.grip(info["grip"], action)

        def substep(carry, i):
            data, goal_pos, goal_mat = carry
            data = mjx.fwd_velocity(model, mjx.fwd_position(model, data))
            # robosuite sets the goal once per control step, after the first substep's position stage.
            new_pos, new_mat = self.goal(data, action)
            first = i == 0
            goal_pos, goal_mat = jnp.where(first, new_pos, goal_pos), jnp.where(first, new_mat, goal_mat)
            torques = self.arm_torques(model, data, goal_pos, goal_mat, info["initial_joint"])
            ctrl = data.ctrl.at[self._arm_act].set(torques).at[self._grip_act].set(grip_ctrl)
            data = mjx.fwd_acceleration(model, mjx.fwd_actuation(model, data.replace(ctrl=ctrl)))
            if data._impl.efc_J.size:
                data = (solver.solve if self.config.physics.unrolled else mjx.solve)(model, data)
            else:
                data = data.replace(qacc=data.qacc_smooth)
            return (mjx.euler(model, data), goal_pos, goal_mat), None

        data = state.pipeline_state
        carry = (data, jnp.zeros(3), jnp.eye(3))
        (data, _, _), _ = jax.lax.scan(substep, carry, jnp.arange(self.config.physics.substeps))

        steps = info["steps"] + 1
        diverged = self.diverged(data)
        obs, reward, metrics = self.outcome(data, state.obs, diverged)
        truncated = ((steps >= self.config.horizon) | diverged).astype(jnp.float32)
        finished = State(pipeline_state=data, obs=obs, reward=reward, done=truncated, truncated=truncated,
                         info={**info, "steps": steps, "grip": grip, "final_obs": obs}, metrics=metrics)

        def restart(_):
            fresh = self._sample_start(info["rng"], complete=False)
            return finished.replace(pipeline_state=fresh.pipeline_state, obs=fresh.obs,
                                    info={**fresh.info, "final_obs": obs})

        return jax.lax.cond(truncated > 0, restart, lambda _: finished, None)

    def outcome(self, data, previous_obs: jax.Array, diverged: jax.Array
                ) -> tuple[jax.Array, jax.Array, dict[str, jax.Array]]:
        """A finished step's (observation, reward, metrics) from its ``data``.

        A diverged step ends the episode as a truncation: it reports the last sound observation (the step's
        own is meaningless), ``previous_obs``, zero reward and zero terms, and diverged = 1; then the env restarts.
        """
        obs = self._observe(data)
        reward, metrics = self._reward(data)
        obs = jnp.where(diverged, previous_obs, obs)
        reward = jnp.where(diverged, 0.0, reward)
        metrics = {**{k: jnp.where(diverged, 0.0, v) for k, v in metrics.items()},
                   "diverged": diverged.astype(jnp.float32)}
        return obs, reward, metrics

    def diverged(self, data: mjx.Data) -> jax.Array:
        """Whether a simulation state has diverged: a non-finite qpos or qvel, or a speed above ``max_speed``."""
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        return ~(finite & (jnp.max(jnp.abs(data.qvel)) <= self.config.physics.max_speed))

    def grip(self, previous: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The control step's Panda grip command (from the last one) and the finger ctrl it implies."""
        grip = osc.grip_command(previous, action[3], self.config.osc)
        low, high = self._grip_range[:, 0], self._grip_range[:, 1]
        return grip, jnp.clip(osc.grip_ctrl(grip, self._grip_range), low, high)

    def goal(self, data, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The control step's OSC goal (position, orientation) from a position stage's site poses."""
        return osc.set_goal(action[:3], data.site_xpos[self._eef_site], data.site_xmat[self._eef_site],
                            data.site_xmat[self._base_site], self.config.osc)

    def arm_torques(self, model: mjx.Model, data: mjx.Data, goal_pos: jax.Array, goal_mat: jax.Array,
                    initial_joint: jax.Array) -> jax.Array:
        """OSC torques (clipped to the actuator range) from ``data``'s position and velocity stages."""
        jac_pos, jac_ori = mjx.jac(model, data, data.site_xpos[self._eef_site], self._eef_site_body)
        return self.osc_torques(mjx.full_m(model, data), jac_pos.T, jac_ori.T, data, goal_pos, goal_mat,
                                initial_joint)

    def osc_torques(self, mass: jax.Array, jac_pos: jax.Array, jac_ori: jax.Array, data, goal_pos: jax.Array,
                    goal_mat: jax.Array, initial_joint: jax.Array) -> jax.Array:
        """``arm_torques`` from any physics engine's dense mass matrix [nv, nv], the end-effector site's
        Jacobians [3, nv] and ``data``'s qpos, qvel, qfrc_bias, site_xpos and site_xmat (``envs.native`` passes
        C MuJoCo's)."""
        arm = self._arm_dof
        torques = osc.arm_torques(
            mass=mass[arm][:, arm], jac_pos=jac_pos[:, arm], jac_ori=jac_ori[:, arm],
            bias=data.qfrc_bias[arm], joint_pos=data.qpos[self._arm_qpos], joint_vel=data.qvel[arm],
            eef_pos=data.site_xpos[self._eef_site], eef_mat=data.site_xmat[self._eef_site],
            goal_pos=goal_pos, goal_mat=goal_mat, initial_joint=initial_joint, cfg=self.config.osc)
        return jnp.clip(torques, self._arm_range[:, 0], self._arm_range[:, 1])

    # ----- internals ------------------------------------------------------------------------------
    def _start(self, qpos: jax.Array, qvel: jax.Array, placement: dict[str, jax.Array], key: jax.Array,
               complete: bool = True) -> State:
        """Episode start. ``complete`` runs the position and velocity stages (contacts, mass matrix, bias
        forces: what ``reset``/``reset_to`` promise, e.g. for the grasp metric); the auto-reset inside
        ``step`` runs kinematics only, which is all its observation needs, since the first substep
        recomputes every stage. The solver warm-starts from zero, as after robosuite's reset."""
        model = self._episode_model(placement)
        data = mjx.make_data(self.mj_model).replace(qpos=qpos, qvel=qvel)
        data = mjx.fwd_velocity(model, mjx.fwd_position(model, data)) if complete else mjx.kinematics(model, data)
        obs = self._observe(data)
        _, metrics = self._reward(data)
        metrics = {**metrics, "diverged": jnp.zeros(())}
        info = {"steps": jnp.zeros((), jnp.int32), "rng": key, "placement": placement,
                "initial_joint": qpos[self._arm_qpos], "grip": jnp.zeros(2), "final_obs": obs}
        zero = jnp.zeros(())
        return State(pipeline_state=data, obs=obs, reward=zero, done=zero, truncated=zero, info=info,
                     metrics=metrics)

    def _observe(self, data: mjx.Data) -> jax.Array:
        """object-state then robot0_proprio-state, in robosuite's observable order."""
        joint_pos = data.qpos[self._arm_qpos]
        proprio = [
            joint_pos, jnp.cos(joint_pos), jnp.sin(joint_pos), data.qvel[self._arm_dof],
            data.site_xpos[self._eef_site],
            wxyz_to_xyzw(data.xquat[self._eef_body]),        # robot0_eef_quat (hand body)
            mat2quat(data.site_xmat[self._eef_site]),        # robot0_eef_quat_site
            data.qpos[self._grip_qpos], data.qvel[self._grip_dof],
        ]
        obs = jnp.concatenate([self._object_obs(data), *proprio]).astype(jnp.float32)
        assert obs.shape == (self.observation_size,), f"observation is {obs.shape}, expected {self.observation_size}"
        return obs

    def _in_contact(self, data: mjx.Data, geom_a: int, geom_b: int) -> jax.Array:
        """Whether geoms a and b touch (a penetrating contact, as MuJoCo lists in ``data.contact``)."""
        contact = data._impl.contact
        pair = ((contact.geom1 == geom_a) & (contact.geom2 == geom_b)) | (
            (contact.geom1 == geom_b) & (contact.geom2 == geom_a))
        return jnp.any(pair & (contact.dist < contact.includemargin))

    def _grasping(self, data: mjx.Data, object_geoms: np.ndarray) -> jax.Array:
        """robosuite's ``_check_grasp``: each finger pad touches one of the object's geoms."""
        touch = lambda pad: jnp.any(jnp.array([self._in_contact(data, pad, g) for g in object_geoms]))
        return touch(self._pad_geoms[0]) & touch(self._pad_geoms[1])
