"""Scripted policies that read only the observation vector, so one policy drives both backends.

Observation layout (robosuite GymWrapper order, robosuite 1.5.1, Panda):
  Lift (53): cube_pos 0:3, cube_quat 3:7, gripper_to_cube_pos 7:10, then proprio from 10.
  Door (57): door_pos 0:3, handle_pos 3:6, hinge_qpos 6, door_to_eef_pos 7:10,
             handle_to_eef_pos 10:13, handle_qpos 13, then proprio from 14.
  proprio (43), offsets from its start: joint_pos 0:7, joint_pos_cos 7:14, joint_pos_sin 14:21,
             joint_vel 21:28, eef_pos 28:31, eef_quat 31:35, eef_quat_site 35:39,
             gripper_qpos 39:41, gripper_qvel 41:43.
Action (4): OSC_POSITION delta in the robot base frame (input 1 = 5 cm per step), then the grip
(+1 closes, -1 opens).

The policies are stateless functions of one observation written in jax.numpy: they jit and vmap
on MJX and accept the host arrays of the robosuite backend.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

PROPRIO = dict(Lift=10, Door=14)
EEF_POS = 28
GRIPPER_QPOS = 39
HOOK = 0.018  # m from the handle towards +y (the robot's side of robosuite's door) where the gripper hooks it
OPEN = 0.35  # hinge angle (rad) where pulling stops; robosuite's success is > 0.3
UNLATCH = 1.0  # handle angle (rad) at which the Door's latch clears the frame


def move_by(delta: jax.Array, gain: float = 10.0) -> jax.Array:
    """OSC input that moves ``delta`` metres, saturated at the controller's +-1."""
    return jnp.clip(gain * delta, -1.0, 1.0)


def lift(obs: jax.Array) -> jax.Array:
    """Reach above the cube, descend open, close, and lift once the fingers hold it."""
    p = PROPRIO["Lift"]
    to_cube = obs[7:10]  # cube - eef
    fingers = obs[p + GRIPPER_QPOS : p + GRIPPER_QPOS + 2]
    finger_vel = obs[p + GRIPPER_QPOS + 2 : p + GRIPPER_QPOS + 4]
    width = fingers[0] - fingers[1]  # ~0.08 open, ~0.058 closed on the cube
    xy_err = jnp.linalg.norm(to_cube[:2])
    at_cube = (xy_err < 0.01) & (jnp.abs(to_cube[2]) < 0.01)
    # closed onto the cube and stopped there (a width below 0.065 alone is met while still closing)
    holding = at_cube & (width < 0.065) & (jnp.abs(finger_vel).max() < 0.01)
    hover = jnp.array([to_cube[0], to_cube[1], to_cube[2] + 0.05])
    descend = jnp.where(xy_err < 0.01, to_cube, hover)
    move = jnp.where(holding, jnp.array([0.0, 0.0, 0.5]), move_by(descend))
    grip = jnp.where(at_cube, 1.0, -1.0)
    return jnp.concatenate([move, grip[None]])


def door(obs: jax.Array) -> jax.Array:
    """Hook the handle with an open gripper from above, close, press it down, then pull the door.

    OSC_POSITION holds the hand's orientation, which leaves the hand 10 cm wide towards the door
    panel: the gripper cannot straddle the handle bar centred. It descends HOOK m in front of the
    bar, where the open gripper's far finger pad slips between bar and panel; closing hooks the bar,
    pressing down turns the latch (the handle angle), and pulling towards the robot swings the door.
    Each phase is chosen from the observation alone (no memory).
    """
    p = PROPRIO["Door"]
    to_handle = obs[10:13] + jnp.array([0.0, HOOK, 0.0])  # hook point - eef
    hinge, handle = obs[6], jnp.abs(obs[13])
    fingers = obs[p + GRIPPER_QPOS : p + GRIPPER_QPOS + 2]
    finger_vel = obs[p + GRIPPER_QPOS + 2 : p + GRIPPER_QPOS + 4]
    closed = (fingers[0] - fingers[1] < 0.075) & (jnp.abs(finger_vel).max() < 0.01)
    xy_err = jnp.linalg.norm(to_handle[:2])
    at_handle = (xy_err < 0.01) & (jnp.abs(to_handle[2]) < 0.01)
    unlatched = (handle > UNLATCH) | (hinge > 0.02)
    hover = jnp.array([to_handle[0], to_handle[1], to_handle[2] + 0.06])
    reach = move_by(jnp.where(xy_err < 0.01, to_handle, hover))
    press = jnp.array([0.0, 0.0, -1.0])
    # pull towards the robot (pressing down keeps the latch open); hold still once open
    pull = jnp.where(hinge < OPEN, 1.0, 0.0) * jnp.array([0.0, 1.0, -0.3])
    hooked = handle > 0.05
    wait = jnp.zeros(3)  # at the hook point while the fingers close
    move = jnp.where(unlatched, pull, jnp.where(hooked | (at_handle & closed), press, jnp.where(at_handle, wait, reach)))
    grip = jnp.where(at_handle | hooked | unlatched, 1.0, -1.0)
    return jnp.concatenate([move, grip[None]])


POLICIES = dict(Lift=lift, Door=door)
