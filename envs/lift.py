"""MJX Lift: robosuite 1.5.1's Lift (Panda, OSC_POSITION) on the dieted scene of ``envs.scene``."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.mjx_env import EnvConfig, MjxEnv, wxyz_to_xyzw


class Lift(MjxEnv):
    """Lift the cube: pure JAX, jit/vmap over any batch, auto-reset inside ``step``.

    Construct with keyword settings, ``Lift(horizon=500, init_noise=0.02, physics=PhysicsConfig(...),
    osc=OscConfig(...))`` (fields of ``envs.mjx_env.EnvConfig``; defaults are the paper's protocol).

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

    task = "Lift"
    observation_size = 53

    def __init__(self, **config):
        super().__init__(EnvConfig(**config))
        rs = self.robosuite_env
        sampler = rs.placement_initializer
        if sampler.rotation is not None or sampler.ensure_object_boundary_in_range:
            raise ValueError("robosuite's Lift sampler changed (expected a random yaw, unclipped ranges)")
        self._x_range = np.asarray(sampler.x_range) + sampler.reference_pos[0]
        self._y_range = np.asarray(sampler.y_range) + sampler.reference_pos[1]
        # the cube's bottom rests z_offset above the reference (the table top), as UniformRandomSampler
        self._cube_z = sampler.reference_pos[2] + sampler.z_offset + self.config.physics.cube_half_size
        self._table_z = float(rs.model.mujoco_arena.table_offset[2])
        m = self.mj_model
        self._cube_body = m.body(rs.cube.root_body).id
        self._cube_qpos = m.joint(rs.cube.joints[0]).qposadr[0]
        self._cube_geoms = np.array([m.geom(g).id for g in rs.cube.contact_geoms])

    def _place(self, key, qpos):
        kx, ky, kr = jax.random.split(key, 3)
        x = jax.random.uniform(kx, (), minval=self._x_range[0], maxval=self._x_range[1])
        y = jax.random.uniform(ky, (), minval=self._y_range[0], maxval=self._y_range[1])
        yaw = jax.random.uniform(kr, (), maxval=2 * jnp.pi)
        pose = jnp.array([x, y, self._cube_z, jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])
        return qpos.at[self._cube_qpos:self._cube_qpos + 7].set(pose), {}

    def _object_obs(self, data: mjx.Data) -> jax.Array:
        cube_pos = data.xpos[self._cube_body]
        return jnp.concatenate([cube_pos, wxyz_to_xyzw(data.xquat[self._cube_body]),
                                cube_pos - data.site_xpos[self._eef_site]])

    def _reward(self, data: mjx.Data):
        dist = jnp.linalg.norm(data.site_xpos[self._eef_site] - data.xpos[self._cube_body])
        reach = 1.0 - jnp.tanh(10.0 * dist)
        grasp = self._grasping(data, self._cube_geoms).astype(jnp.float32)
        lift = (data.xpos[self._cube_body, 2] > self._table_z + 0.04).astype(jnp.float32)
        reward = jnp.where(lift > 0, 2.25, reach + 0.25 * grasp) / 2.25
        return reward, {"reach": reach, "grasp": grasp, "lift": lift, "success": lift}
