"""A task: its layout in the model and its pure functions, whichever engine steps it.

``Task`` (subclassed by ``envs.lift.LiftTask`` and ``envs.door.DoorTask``) holds the compiled dieted model and
where the robot's and the object's joints, sites, geoms and actuators sit in it, and supplies the pure JAX functions
of a step: the initial state and placement (``sample_initial``, ``place``, ``model_overrides``), the observation,
reward and outcome, the divergence rule, and the controller (grip, OSC goal and torques, ``ctrl``). Two engines step
it: ``envs.mjx_env.MjxEnv`` (the MJX substep loop, jit/vmap) and ``envs.native.NativeEnv`` (C MuJoCo on the CPU).

The functions read any ``data`` with mjx.Data's public field names (qpos, qvel, xpos, xquat, site_xpos,
site_xmat [nsite, 3, 3], qfrc_bias); a contact test reads ``contact`` (geom1, geom2, dist, includemargin per
contact slot), which each engine passes in: MJX its ``data._impl.contact``, the native engine C MuJoCo's list.
"""
from __future__ import annotations

import abc
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs import osc, scene


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Episode and simulation settings (defaults: the paper's robosuite protocol).

    Fields:
      horizon: control steps per episode; reaching it truncates (``truncated=1``), it is not a terminal.
      init_noise: std of the gaussian noise on the 7 initial arm joints (robosuite's "default" noise).
      physics: timestep, substeps and solver settings (``envs.scene.PhysicsConfig``; C MuJoCo's defaults here, MJX's
        where ``envs.lift.Lift`` or ``envs.door.Door`` is built without it).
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


@dataclasses.dataclass(frozen=True)
class Sampler:
    """robosuite's ``UniformRandomSampler`` of a task's object, in world coordinates (Lift's and Door's alike).

    Fields:
      x_range, y_range: where the object's reference point lands (the sampler's ranges plus its reference_pos).
      rotation: (low, high) of the angle about z.
      z: the height the object's bottom rests at (the reference, the table top, plus z_offset).
    """

    x_range: np.ndarray
    y_range: np.ndarray
    rotation: tuple[float, float]
    z: float

    @classmethod
    def of(cls, sampler, rotation: tuple[float, float]) -> "Sampler":
        """From robosuite's sampler; ``rotation`` is the task's angle range (robosuite's Lift samples a free yaw)."""
        return cls(x_range=np.asarray(sampler.x_range) + sampler.reference_pos[0],
                   y_range=np.asarray(sampler.y_range) + sampler.reference_pos[1], rotation=rotation,
                   z=sampler.reference_pos[2] + sampler.z_offset)

    def sample(self, key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(x, y, angle about z), each uniform in its range."""
        kx, ky, kr = jax.random.split(key, 3)
        x = jax.random.uniform(kx, (), minval=self.x_range[0], maxval=self.x_range[1])
        y = jax.random.uniform(ky, (), minval=self.y_range[0], maxval=self.y_range[1])
        angle = jax.random.uniform(kr, (), minval=self.rotation[0], maxval=self.rotation[1])
        return x, y, angle


class Task(abc.ABC):
    """Base of ``envs.lift.LiftTask`` and ``envs.door.DoorTask``: the Panda's layout and the shared functions.

    Layout (numpy index arrays into the model): ``arm_qpos``, ``arm_dof``, ``grip_qpos``, ``grip_dof``,
    ``arm_act``, ``grip_act``; the end-effector site ``eef_site`` (and its body ``eef_site_body``), the hand body
    ``eef_body``, the base site ``base_site``, the finger pads ``pad_geoms``; the actuator ranges ``arm_range``,
    ``grip_range``; robosuite's initial joints ``init_arm``, ``init_grip``. A subclass adds its object's.
    """

    name: str  # robosuite environment name, set by the subclass
    observation_size: int
    action_size = 4

    def __init__(self, config: EnvConfig):
        self.config = config
        self.robosuite_env = scene.robosuite_task(self.name)
        self.mj_model = m = scene.build_model(self.name, config.physics)
        robot = self.robosuite_env.robots[0]
        hand = robot.gripper["right"]
        arm_joints = robot.robot_model.joints
        self.arm_qpos = np.array([m.joint(j).qposadr[0] for j in arm_joints])
        self.arm_dof = np.array([m.joint(j).dofadr[0] for j in arm_joints])
        self.grip_qpos = np.array([m.joint(j).qposadr[0] for j in hand.joints])
        self.grip_dof = np.array([m.joint(j).dofadr[0] for j in hand.joints])
        self.arm_act = np.array([m.actuator(a).id for a in robot.robot_model.actuators])
        self.grip_act = np.array([m.actuator(a).id for a in hand.actuators])
        self.eef_site = m.site(hand.important_sites["grip_site"]).id
        self.eef_site_body = int(m.site_bodyid[self.eef_site])
        self.eef_body = m.body(robot.robot_model.eef_name["right"]).id
        self.base_site = m.site(f"{robot.robot_model.naming_prefix}right_center").id
        if m.body_weldid[m.site_bodyid[self.base_site]] != 0:
            raise ValueError("the robot base moves; OSC here assumes a fixed base (robosuite FixedBaseRobot)")
        pads = hand.important_geoms
        self.pad_geoms = np.array([m.geom(pads["left_fingerpad"][0]).id, m.geom(pads["right_fingerpad"][0]).id])
        self.arm_range = m.actuator_ctrlrange[self.arm_act]
        self.grip_range = m.actuator_ctrlrange[self.grip_act]
        self.init_arm = np.asarray(robot.init_qpos, dtype=np.float32)
        self.init_grip = np.asarray(hand.init_qpos, dtype=np.float32)

    # ----- placement --------------------------------------------------------------------------------
    @abc.abstractmethod
    def place(self, key: jax.Array, qpos: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
        """Sample the object placement: returns qpos with it applied and the per-episode model-side placement."""

    def model_overrides(self, placement: dict[str, jax.Array]) -> dict[str, tuple[int, jax.Array]]:
        """The model rows an episode's placement sets, ``{field: (row, value)}`` (none by default; Door: its
        root body's pose). Both engines apply them: MJX to its model, ``envs.native`` to C MuJoCo's."""
        return {}

    def sample_initial(self, key: jax.Array) -> tuple[jax.Array, dict[str, jax.Array], jax.Array]:
        """What a reset samples: (qpos, model-side placement, key for later episodes); no physics. Noisy initial
        arm joints, open gripper, object placed by robosuite's sampler."""
        k_noise, k_place, k_next = jax.random.split(key, 3)
        qpos = jnp.asarray(self.mj_model.qpos0, dtype=jnp.float32)
        arm = self.init_arm + self.config.init_noise * jax.random.normal(k_noise, self.init_arm.shape)
        qpos = qpos.at[self.arm_qpos].set(arm).at[self.grip_qpos].set(self.init_grip)
        qpos, placement = self.place(k_place, qpos)
        return qpos, placement, k_next

    def placement_for(self, qpos: jax.Array, key: jax.Array, placement: dict[str, jax.Array] | None = None
                      ) -> tuple[dict[str, jax.Array], jax.Array]:
        """``reset_to``'s placement (as given, or sampled from ``key``) and the key of the episodes that follow."""
        k_place, k_next = jax.random.split(key)
        if placement is None:
            _, placement = self.place(k_place, jnp.asarray(qpos, jnp.float32))
        return {k: jnp.asarray(v, jnp.float32) for k, v in placement.items()}, k_next

    # ----- observation, reward, outcome --------------------------------------------------------------
    @abc.abstractmethod
    def object_obs(self, data) -> jax.Array:
        """robosuite's ``object-state`` observation."""

    @abc.abstractmethod
    def reward(self, data, contact) -> tuple[jax.Array, dict[str, jax.Array]]:
        """robosuite's shaped reward (reward_scale 1) and its terms as metrics."""

    def observe(self, data) -> jax.Array:
        """object-state then robot0_proprio-state, in robosuite's observable order."""
        joint_pos = data.qpos[self.arm_qpos]
        proprio = [
            joint_pos, jnp.cos(joint_pos), jnp.sin(joint_pos), data.qvel[self.arm_dof],
            data.site_xpos[self.eef_site],
            wxyz_to_xyzw(data.xquat[self.eef_body]),        # robot0_eef_quat (hand body)
            mat2quat(data.site_xmat[self.eef_site]),        # robot0_eef_quat_site
            data.qpos[self.grip_qpos], data.qvel[self.grip_dof],
        ]
        obs = jnp.concatenate([self.object_obs(data), *proprio]).astype(jnp.float32)
        assert obs.shape == (self.observation_size,), f"observation is {obs.shape}, expected {self.observation_size}"
        return obs

    def start(self, data, contact) -> tuple[jax.Array, dict[str, jax.Array]]:
        """An episode start's (observation, metrics): the reward's terms and diverged 0."""
        _, metrics = self.reward(data, contact)
        return self.observe(data), {**metrics, "diverged": jnp.zeros(())}

    def outcome(self, data, contact, previous_obs: jax.Array, diverged: jax.Array
                ) -> tuple[jax.Array, jax.Array, dict[str, jax.Array]]:
        """A finished step's (observation, reward, metrics) from its ``data``.

        A diverged step ends the episode as a truncation: it reports the last sound observation (the step's
        own is meaningless), ``previous_obs``, zero reward and zero terms, and diverged = 1; then the env restarts.
        """
        obs = self.observe(data)
        reward, metrics = self.reward(data, contact)
        obs = jnp.where(diverged, previous_obs, obs)
        reward = jnp.where(diverged, 0.0, reward)
        metrics = {**{k: jnp.where(diverged, 0.0, v) for k, v in metrics.items()},
                   "diverged": diverged.astype(jnp.float32)}
        return obs, reward, metrics

    def diverged(self, data) -> jax.Array:
        """Whether a simulation state has diverged: a non-finite qpos or qvel, or a speed above ``max_speed``."""
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        return ~(finite & (jnp.max(jnp.abs(data.qvel)) <= self.config.physics.max_speed))

    def in_contact(self, contact, geom_a: int, geom_b: int) -> jax.Array:
        """Whether geoms a and b touch (a penetrating contact, as MuJoCo lists in ``data.contact``)."""
        pair = ((contact.geom1 == geom_a) & (contact.geom2 == geom_b)) | (
            (contact.geom1 == geom_b) & (contact.geom2 == geom_a))
        return jnp.any(pair & (contact.dist < contact.includemargin))

    def grasping(self, contact, object_geoms: np.ndarray) -> jax.Array:
        """robosuite's ``_check_grasp``: each finger pad touches one of the object's geoms."""
        touch = lambda pad: jnp.any(jnp.array([self.in_contact(contact, pad, g) for g in object_geoms]))
        return touch(self.pad_geoms[0]) & touch(self.pad_geoms[1])

    # ----- controller ------------------------------------------------------------------------------
    def grip(self, previous: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The control step's Panda grip command (from the last one) and the finger ctrl it implies."""
        grip = osc.grip_command(previous, action[3], self.config.osc)
        low, high = self.grip_range[:, 0], self.grip_range[:, 1]
        return grip, jnp.clip(osc.grip_ctrl(grip, self.grip_range), low, high)

    def goal(self, data, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The control step's OSC goal (position, orientation) from a position stage's site poses."""
        return osc.set_goal(action[:3], data.site_xpos[self.eef_site], data.site_xmat[self.eef_site],
                            data.site_xmat[self.base_site], self.config.osc)

    def osc_torques(self, mass: jax.Array, jac_pos: jax.Array, jac_ori: jax.Array, data, goal_pos: jax.Array,
                    goal_mat: jax.Array, initial_joint: jax.Array) -> jax.Array:
        """OSC torques (clipped to the actuator range) from an engine's dense mass matrix [nv, nv], the
        end-effector site's Jacobians [3, nv] and ``data``'s qpos, qvel, qfrc_bias, site_xpos and site_xmat."""
        arm = self.arm_dof
        torques = osc.arm_torques(
            mass=mass[arm][:, arm], jac_pos=jac_pos[:, arm], jac_ori=jac_ori[:, arm],
            bias=data.qfrc_bias[arm], joint_pos=data.qpos[self.arm_qpos], joint_vel=data.qvel[arm],
            eef_pos=data.site_xpos[self.eef_site], eef_mat=data.site_xmat[self.eef_site],
            goal_pos=goal_pos, goal_mat=goal_mat, initial_joint=initial_joint, cfg=self.config.osc)
        return jnp.clip(torques, self.arm_range[:, 0], self.arm_range[:, 1])

    def ctrl(self, ctrl: jax.Array, arm_torques: jax.Array, grip_ctrl: jax.Array) -> jax.Array:
        """``ctrl`` [nu] with the arm's torques and the fingers' ctrl written in."""
        return ctrl.at[self.arm_act].set(arm_torques).at[self.grip_act].set(grip_ctrl)
