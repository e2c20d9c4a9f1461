"""The MJX engine of a task (``envs.task``): reset, the 25-substep control step with OSC, auto-reset.

The task supplies the placement, the model it implies, the observation, reward, outcome and controller; the
stepping here follows how robosuite 1.5.1 steps the simulation with ``lite_physics`` on
(``environments/base.py``): per substep, position/velocity stages, then the controller reads that
state and writes ``ctrl``, then actuation, constraint solve and Euler integration (``mj_step1``,
controller, ``mj_step2``). As in robosuite, observations and rewards after a step read ``qpos``/``qvel``
after the last integration and kinematics/contacts from the last substep's position stage.
"""
from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
from mujoco import mjx

from envs import contact_points, scene, solver
from envs.base import State
from envs.task import EnvConfig, Task

__all__ = ["EnvConfig", "MjxEnv", "mjx_config"]  # EnvConfig lives in envs.task; callers also import it from here


def mjx_config(**config) -> EnvConfig:
    """The ``EnvConfig`` of ``config``'s fields, simulated at MJX's physics defaults where ``physics`` is not given
    (``scene.PhysicsConfig.for_engine``; EnvConfig's own default is C MuJoCo's)."""
    return EnvConfig(**{"physics": scene.PhysicsConfig.for_engine("mjx"), **config})


class MjxEnv:
    """A task (``envs.task.Task``) stepped by MJX; ``envs.lift.Lift`` and ``envs.door.Door`` are this engine over
    their tasks (see their docstrings for the public contract).

    Fields: ``task``; its ``config``, ``mj_model``, ``robosuite_env``, ``observation_size`` and ``action_size``;
    ``model``, the ``mjx.Model`` it steps.
    """

    def __init__(self, task: Task):
        if task.config.physics.collision != "diet":
            raise ValueError(f"MJX steps the collision diet only (physics collision={task.config.physics.collision!r}"
                             " is C MuJoCo's): use the mujoco backend for robosuite's whole collision set")
        self.task, self.config = task, task.config
        self.mj_model, self.robosuite_env = task.mj_model, task.robosuite_env
        self.observation_size, self.action_size = task.observation_size, task.action_size
        self.model = mjx.put_model(self.mj_model)

    @property
    def horizon(self) -> int:
        """Control steps per episode (the training computation's evaluation length)."""
        return self.config.horizon

    def episode_model(self, placement: dict[str, jax.Array]) -> mjx.Model:
        """The MJX model of an episode: the task's ``model_overrides`` applied to its model."""
        overrides = self.task.model_overrides(placement)
        if not overrides:
            return self.model
        return self.model.replace(**{field: getattr(self.model, field).at[row].set(value)
                                     for field, (row, value) in overrides.items()})

    def reward(self, data: mjx.Data) -> tuple[jax.Array, dict[str, jax.Array]]:
        """The task's reward and terms of ``data`` (its contacts read where MJX keeps them)."""
        return self.task.reward(data, data._impl.contact)

    # ----- public API -----------------------------------------------------------------------------
    def reset(self, key: jax.Array) -> State:
        """A new episode from the task's ``sample_initial(key)``."""
        with self.physics_context():
            return self._sample_start(key, complete=True)

    def _sample_start(self, key: jax.Array, complete: bool) -> State:
        qpos, placement, k_next = self.task.sample_initial(key)
        return self._start(qpos, jnp.zeros(self.mj_model.nv), placement, k_next, complete)

    def reset_to(self, qpos: jax.Array, qvel: jax.Array, key: jax.Array,
                 placement: dict[str, jax.Array] | None = None) -> State:
        """Start an episode from a physics state in robosuite's qpos/qvel layout.

        The given arm joints become the nullspace target and the grip command starts at 0, as after a
        robosuite reset. ``placement`` holds the model-side object placement (Door: ``door_pos``,
        ``door_quat``, robosuite's ``model.body_pos/body_quat`` of the door's root body); if ``None`` it
        is sampled from ``key`` (the task's ``placement_for``). ``key`` also seeds the episodes that follow.
        """
        placement, k_next = self.task.placement_for(qpos, key, placement)
        with self.physics_context():
            return self._start(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32), placement, k_next)

    def step(self, state: State, action: jax.Array) -> State:
        """One 20 Hz control step (``substeps`` physics steps), auto-resetting when the episode ends.

        The episode ends at the horizon or where the step's simulation diverged (the task's ``diverged``): then the
        step is a truncation with zero reward and terms, ``metrics["diverged"] = 1`` and the observation it started
        from as ``info["final_obs"]`` (the task's ``outcome``), and the env restarts. Traced at
        ``physics.matmul_precision``.

        ``action`` is one env's float[action_size]; vmap ``step`` for a batch. Any other shape raises a one-line
        ValueError at trace time (nothing at run time).
        """
        if jnp.shape(action) != (self.action_size,):
            raise ValueError(f"{self.task.name}.step: action has shape {tuple(jnp.shape(action))}, expected "
                             f"({self.action_size},) (one env's action; vmap step over a batch of envs)")
        with self.physics_context():
            return self._step(state, action)

    def arm_torques(self, model: mjx.Model, data: mjx.Data, goal_pos: jax.Array, goal_mat: jax.Array,
                    initial_joint: jax.Array) -> jax.Array:
        """The task's OSC torques from ``data``'s position and velocity stages (MJX's mass matrix and Jacobians)."""
        task = self.task
        jac_pos, jac_ori = mjx.jac(model, data, data.site_xpos[task.eef_site], task.eef_site_body)
        return task.osc_torques(mjx.full_m(model, data), jac_pos.T, jac_ori.T, data, goal_pos, goal_mat,
                                initial_joint)

    @contextlib.contextmanager
    def physics_context(self):
        """What MJX calls on this env's model are traced under: the physics' matmul precision and contact points
        (``envs.contact_points``). The env's own methods enter it; enter it around any other such call."""
        physics = self.config.physics
        with (jax.default_matmul_precision(physics.matmul_precision),
              contact_points.contact_points(physics.contact_points)):
            yield

    # ----- internals ------------------------------------------------------------------------------
    def _step(self, state: State, action: jax.Array) -> State:
        info, task = state.info, self.task
        model = self.episode_model(info["placement"])
        grip, grip_ctrl = task.grip(info["grip"], action)

        def substep(carry, i):
            data, goal_pos, goal_mat = carry
            data = mjx.fwd_velocity(model, mjx.fwd_position(model, data))
            # robosuite sets the goal once per control step, after the first substep's position stage.
            new_pos, new_mat = task.goal(data, action)
            first = i == 0
            goal_pos, goal_mat = jnp.where(first, new_pos, goal_pos), jnp.where(first, new_mat, goal_mat)
            torques = self.arm_torques(model, data, goal_pos, goal_mat, info["initial_joint"])
            ctrl = task.ctrl(data.ctrl, torques, grip_ctrl)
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
        diverged = task.diverged(data)
        obs, reward, metrics = task.outcome(data, data._impl.contact, state.obs, diverged)
        truncated = ((steps >= self.config.horizon) | diverged).astype(jnp.float32)
        finished = State(pipeline_state=data, obs=obs, reward=reward, done=truncated, truncated=truncated,
                         info={**info, "steps": steps, "grip": grip, "final_obs": obs}, metrics=metrics)

        def restart(_):
            fresh = self._sample_start(info["rng"], complete=False)
            return finished.replace(pipeline_state=fresh.pipeline_state, obs=fresh.obs,
                                    info={**fresh.info, "final_obs": obs})

        return jax.lax.cond(truncated > 0, restart, lambda _: finished, None)

    def _start(self, qpos: jax.Array, qvel: jax.Array, placement: dict[str, jax.Array], key: jax.Array,
               complete: bool = True) -> State:
        """Episode start. ``complete`` runs the position and velocity stages (contacts, mass matrix, bias
        forces: what ``reset``/``reset_to`` promise, e.g. for the grasp metric); the auto-reset inside
        ``step`` runs kinematics only, which is all its observation needs, since the first substep
        recomputes every stage. The solver warm-starts from zero, as after robosuite's reset."""
        model = self.episode_model(placement)
        data = mjx.make_data(self.mj_model).replace(qpos=qpos, qvel=qvel)
        data = mjx.fwd_velocity(model, mjx.fwd_position(model, data)) if complete else mjx.kinematics(model, data)
        obs, metrics = self.task.start(data, data._impl.contact)
        info = {"steps": jnp.zeros((), jnp.int32), "rng": key, "placement": placement,
                "initial_joint": qpos[self.task.arm_qpos], "grip": jnp.zeros(2), "final_obs": obs}
        zero = jnp.zeros(())
        return State(pipeline_state=data, obs=obs, reward=zero, done=zero, truncated=zero, info=info,
                     metrics=metrics)
