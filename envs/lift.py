"""MJX Lift: robosuite 1.5.1's Lift (Panda, OSC_POSITION) on the dieted scene of ``envs.scene``."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.mjx_env import MjxEnv, mjx_config
from envs.task import EnvConfig, Sampler, Task, wxyz_to_xyzw


class LiftTask(Task):
    """Lift's layout (the cube's body, free joint and geoms, the table's height) and functions (``envs.task``)."""

    name = "Lift"
    observation_size = 53

    def __init__(self, config: EnvConfig):
        super().__init__(config)
        m, rs = self.mj_model, self.robosuite_env
        self.cube_body = m.body(rs.cube.root_body).id
        self.cube_qpos = m.joint(rs.cube.joints[0]).qposadr[0]
        self.cube_geoms = np.array([m.geom(g).id for g in rs.cube.contact_geoms])
        self.table_z = float(rs.model.mujoco_arena.table_offset[2])
        sampler = rs.placement_initializer
        if sampler.rotation is not None or sampler.ensure_object_boundary_in_range:
            raise ValueError("robosuite's Lift sampler changed (expected a random yaw, unclipped ranges)")
        self.sampler = Sampler.of(sampler, rotation=(0.0, 2 * jnp.pi))
        # the cube's bottom rests z_offset above the reference (the table top), as UniformRandomSampler
        self.cube_z = self.sampler.z + config.physics.cube_half_size

    def place(self, key, qpos):
        x, y, yaw = self.sampler.sample(key)
        pose = jnp.array([x, y, self.cube_z, jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])
        return qpos.at[self.cube_qpos:self.cube_qpos + 7].set(pose), {}

    def object_obs(self, data) -> jax.Array:
        cube_pos = data.xpos[self.cube_body]
        return jnp.concatenate([cube_pos, wxyz_to_xyzw(data.xquat[self.cube_body]),
                                cube_pos - data.site_xpos[self.eef_site]])

    def reward(self, data, contact):
        dist = jnp.linalg.norm(data.site_xpos[self.eef_site] - data.xpos[self.cube_body])
        reach = 1.0 - jnp.tanh(10.0 * dist)
        grasp = self.grasping(contact, self.cube_geoms).astype(jnp.float32)
        lift = (data.xpos[self.cube_body, 2] > self.table_z + 0.04).astype(jnp.float32)
        reward = jnp.where(lift > 0, 2.25, reach + 0.25 * grasp) / 2.25
        return reward, {"reach": reach, "grasp": grasp, "lift": lift, "success": lift}


class Lift(MjxEnv):
    """Lift the cube: pure JAX, jit/vmap over any batch, auto-reset inside ``step``.

    Construct with keyword settings, ``Lift(horizon=500, init_noise=0.02, physics=PhysicsConfig(...),
    osc=OscConfig(...))`` (fields of ``envs.task.EnvConfig``; defaults are the paper's protocol, the physics
    MJX's: ``PhysicsConfig.for_engine("mjx")``).

    Contract (shared with the robosuite backend):
      reset(key) -> State; step(state, action[4] in [-1, 1]) -> State;
      reset_to(qpos[16], qvel[15], key) -> State from a robosuite physics state (same layout; the cube's
        pose is part of qpos, so no ``placement`` is needed).
      observation_size 53 (object-state: cube_pos 3, cube_quat xyzw 4, gripper_to_cube_pos 3; then
        robot0_proprio-state 43), action_size 4 (3 OSC position deltas, 1 grip).
      mj_model: the compiled dieted ``mujoco.MjModel`` (C MuJoCo runs it with the same qpos/qvel).
      State.pipeline_state: ``mjx.Data``. State.info: ``steps`` (control steps this episode), ``rng``,
        ``placement`` ({} for Lift), ``initial_joint`` (nullspace target), ``grip`` (Panda grip command),
        ``final_obs`` (the observation the finished step reached; equals ``obs`` unless the step ended
        the episode, when ``obs`` is already the next episode's first observation).
      State.metrics: ``reach`` = 1 - tanh(10 |eef - cube|), ``grasp`` in {0, 1} (both finger pads touch
        the cube), ``lift`` in {0, 1} (cube more than 4 cm above the table), ``success`` (= lift),
        ``diverged`` in {0, 1} (the step's simulation diverged: see ``MjxEnv.step``).
      Reward: 1 if lifted, else (reach + 0.25 grasp) / 2.25 (robosuite's shaped reward, reward_scale 1).
    """

    def __init__(self, **config):
        super().__init__(LiftTask(mjx_config(**config)))
