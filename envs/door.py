"""MJX Door: robosuite 1.5.1's Door (latched, Panda, OSC_POSITION) on the dieted scene of ``envs.scene``."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.mjx_env import MjxEnv, mjx_config
from envs.task import EnvConfig, Sampler, Task


class DoorTask(Task):
    """Door's layout (its root, door and handle, hinge and latch joints) and functions (``envs.task``)."""

    name = "Door"
    observation_size = 57

    def __init__(self, config: EnvConfig):
        super().__init__(config)
        rs = self.robosuite_env
        sampler = rs.placement_initializer
        if sampler.rotation_axis != "z" or sampler.ensure_object_boundary_in_range or not rs.use_latch:
            raise ValueError("robosuite's Door sampler changed (expected a z rotation range, latch on)")
        self.sampler = Sampler.of(sampler, rotation=(min(sampler.rotation), max(sampler.rotation)))
        self.door_z = self.sampler.z - rs.door.bottom_offset[2]
        m = self.mj_model
        self.root_body = m.body(rs.door.root_body).id
        self.door_body = m.body(rs.door.door_body).id
        self.handle_site = m.site(rs.door.important_sites["handle"]).id
        self.hinge_qpos = m.joint(rs.door.joints[0]).qposadr[0]
        self.latch_qpos = m.joint(rs.door.joints[1]).qposadr[0]

    def place(self, key, qpos):
        x, y, angle = self.sampler.sample(key)
        placement = {"door_pos": jnp.array([x, y, self.door_z]),
                     "door_quat": jnp.array([jnp.cos(angle / 2), 0.0, 0.0, jnp.sin(angle / 2)])}
        return qpos, placement

    def model_overrides(self, placement):
        # robosuite moves the door by editing the model, so each episode steps its own copy of two fields.
        return {"body_pos": (self.root_body, placement["door_pos"]),
                "body_quat": (self.root_body, placement["door_quat"])}

    def object_obs(self, data) -> jax.Array:
        door_pos, handle_pos = data.xpos[self.door_body], data.site_xpos[self.handle_site]
        eef = data.site_xpos[self.eef_site]
        return jnp.concatenate([door_pos, handle_pos, data.qpos[self.hinge_qpos, None], door_pos - eef,
                                handle_pos - eef, data.qpos[self.latch_qpos, None]])

    def reward(self, data, contact):
        dist = jnp.linalg.norm(data.site_xpos[self.handle_site] - data.site_xpos[self.eef_site])
        reach = 1.0 - jnp.tanh(10.0 * dist)
        handle = jnp.minimum(jnp.abs(data.qpos[self.latch_qpos]) / (0.5 * jnp.pi), 1.0)
        opened = (data.qpos[self.hinge_qpos] > 0.3).astype(jnp.float32)
        reward = jnp.where(opened > 0, 1.0, 0.25 * reach + 0.25 * handle)
        return reward, {"reach": reach, "handle": handle, "open": opened, "success": opened}


class Door(MjxEnv):
    """Open the latched door: pure JAX, jit/vmap over any batch, auto-reset inside ``step``.

    Construct with keyword settings, ``Door(horizon=500, init_noise=0.02, physics=PhysicsConfig(...),
    osc=OscConfig(...))`` (fields of ``envs.task.EnvConfig``; defaults are the paper's protocol, the physics
    MJX's: ``PhysicsConfig.for_engine("mjx")``).

    Contract (shared with the robosuite backend):
      reset(key) -> State; step(state, action[4] in [-1, 1]) -> State;
      reset_to(qpos[11], qvel[11], key, placement=None) -> State from a robosuite physics state. robosuite
        places the door in the *model* (``model.body_pos/body_quat`` of ``Door_main``), not in qpos: pass
        ``placement={"door_pos": body_pos, "door_quat": body_quat (w, x, y, z)}`` to match it, or leave
        it ``None`` to sample one from ``key``.
      observation_size 57 (object-state: door_pos 3, handle_pos 3, hinge_qpos 1, door_to_eef_pos 3,
        handle_to_eef_pos 3, handle_qpos 1; then robot0_proprio-state 43), action_size 4.
      mj_model: the compiled dieted ``mujoco.MjModel``; its ``Door_main`` pose is one robosuite sample,
        set ``body_pos/body_quat`` from ``state.info["placement"]`` to reproduce an episode in C MuJoCo.
      State.pipeline_state: ``mjx.Data``. State.info: ``steps``, ``rng``, ``placement`` (door_pos,
        door_quat), ``initial_joint``, ``grip``, ``final_obs`` (as in ``envs.lift.Lift``).
      State.metrics: ``reach`` = 1 - tanh(10 |eef - handle|), ``handle`` = min(|latch angle| / (pi/2), 1),
        ``open`` in {0, 1} (hinge > 0.3 rad), ``success`` (= open),
        ``diverged`` in {0, 1} (the step's simulation diverged: see ``MjxEnv.step``).
      Reward: 1 if open, else 0.25 reach + 0.25 handle (robosuite's shaped reward, reward_scale 1).
    """

    def __init__(self, **config):
        super().__init__(DoorTask(mjx_config(**config)))
