"""robosuite 1.5.1's OSC_POSITION arm controller and 1-D Panda grip, as pure JAX functions.

Mirrors ``robosuite/controllers/parts/arm/osc.py`` (fixed impedance, delta input in the base frame,
goal update mode "achieved", uncoupled position/orientation), ``controllers/parts/generic`` nullspace
torques, ``models/grippers/panda_gripper.py`` and ``controllers/parts/gripper/simple_grip.py``.
The goal is set once per control step (``set_goal``); torques are recomputed at every physics substep
(``arm_torques``) from that substep's mass matrix, Jacobians and bias forces, as robosuite does.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class OscConfig:
    """OSC_POSITION settings (defaults: robosuite's ``controllers/config/default/parts/osc_position.json``).

    Fields:
      kp: stiffness for position and (held) orientation.
      damping_ratio: kd = 2 sqrt(kp) * damping_ratio.
      output_max: metres of goal displacement for an input of 1 (inputs are clipped to [-1, 1]).
      nullspace_kp: joint stiffness pulling towards the episode's initial joints (robosuite's joint_kp).
      gripper_speed: change of the Panda grip command per control step (PandaGripper.speed).
    """

    kp: float = 150.0
    damping_ratio: float = 1.0
    output_max: float = 0.05
    nullspace_kp: float = 10.0
    gripper_speed: float = 0.2

    @property
    def kd(self) -> float:
        return 2.0 * self.kp ** 0.5 * self.damping_ratio


def set_goal(action: jax.Array, eef_pos: jax.Array, eef_mat: jax.Array, base_mat: jax.Array,
             cfg: OscConfig) -> tuple[jax.Array, jax.Array]:
    """World-frame goal (position, orientation matrix) from a 3-D delta action.

    robosuite stores the goal in the base frame, goal = R_b^T (p - o) + delta, and maps it back with
    o + R_b goal; that equals p + R_b delta. The orientation goal is the current orientation.
    """
    delta = jnp.clip(action, -1.0, 1.0) * cfg.output_max
    return eef_pos + base_mat @ delta, eef_mat


def orientation_error(desired: jax.Array, current: jax.Array) -> jax.Array:
    """robosuite's ``orientation_error``: half the sum of column cross products."""
    return 0.5 * jnp.sum(jnp.cross(current.T, desired.T), axis=0)


def arm_torques(mass: jax.Array, jac_pos: jax.Array, jac_ori: jax.Array, bias: jax.Array,
                joint_pos: jax.Array, joint_vel: jax.Array, eef_pos: jax.Array, eef_mat: jax.Array,
                goal_pos: jax.Array, goal_mat: jax.Array, initial_joint: jax.Array,
                cfg: OscConfig) -> jax.Array:
    """Joint torques of OSC_POSITION (before clipping to the actuator range).

    Args:
      mass: [n, n] mass matrix of the arm dofs (armature included, as ``mj_fullM``).
      jac_pos, jac_ori: [3, n] end-effector site Jacobians restricted to the arm dofs.
      bias: [n] ``qfrc_bias`` of the arm dofs (gravity + Coriolis compensation).
      joint_pos, joint_vel: [n] arm joint state; ``initial_joint``: [n] nullspace target.
      eef_pos, eef_mat: site position [3] and rotation [3, 3]; ``goal_*`` from ``set_goal``.
    The base is welded to the world, so robosuite's base-velocity terms vanish.
    """
    n = joint_pos.shape[0]
    assert mass.shape == (n, n) and jac_pos.shape == (3, n) and jac_ori.shape == (3, n), "arm shapes disagree"
    jac = jnp.concatenate([jac_pos, jac_ori])
    eef_vel, eef_omega = jac_pos @ joint_vel, jac_ori @ joint_vel
    force = cfg.kp * (goal_pos - eef_pos) - cfg.kd * eef_vel
    torque = cfg.kp * orientation_error(goal_mat, eef_mat) - cfg.kd * eef_omega

    mass_inv = spd_inverse(mass)
    # robosuite takes pinv of these operational-space inertias; they are SPD away from exact singular poses,
    # where pinv is the inverse (benchmarks/NOTES.md §6: eigh/LU custom calls cost host round trips on a GPU).
    lambda_full = spd_inverse(jac @ mass_inv @ jac.T)
    lambda_pos = spd_inverse(jac_pos @ mass_inv @ jac_pos.T)
    lambda_ori = spd_inverse(jac_ori @ mass_inv @ jac_ori.T)
    nullspace = jnp.eye(n) - mass_inv @ jac.T @ lambda_full @ jac

    wrench = jnp.concatenate([lambda_pos @ force, lambda_ori @ torque])
    joint_kv = 2.0 * cfg.nullspace_kp ** 0.5
    pose_torques = mass @ (cfg.nullspace_kp * (initial_joint - joint_pos) - joint_kv * joint_vel)
    return jac.T @ wrench + bias + nullspace.T @ pose_torques


# Where a pivot's square falls below this fraction of the largest diagonal entry, ``spd_inverse`` inverts the
# matrix damped by that much instead: an arm stretched to a singular pose gives its operational-space inertia
# inverse condition numbers of 1e8 to 1e10 (benchmarks/singular_poses.py), far past what float32 resolves, and
# its float32 factor overflowed into inf and NaN torques (C MuJoCo then reported "Nan, Inf or huge value in CTRL";
# MJX steps them into a non-finite state). robosuite's float64 pinv gives huge torques there, which the actuator
# range clips: so do the damped ones. Well-conditioned inputs (every pose the parity gates visit: ratios of 1e-2
# and more) are inverted exactly.
CONDITIONING = 1e-5


def _cholesky(a: jax.Array, floor: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(L with a = L L^T, the smallest pivot squared), pivots floored at ``floor``; unrolled, the size is static."""
    n = a.shape[-1]
    rows = jnp.arange(n)
    low, smallest = jnp.zeros_like(a), jnp.inf
    for j in range(n):  # column j of the factor
        square = a[j, j] - low[j, :j] @ low[j, :j]
        smallest = jnp.minimum(smallest, square)
        pivot = jnp.sqrt(jnp.maximum(square, floor))
        column = (a[:, j] - low[:, :j] @ low[j, :j]) / pivot
        low = low.at[:, j].set(jnp.where(rows > j, column, jnp.where(rows == j, pivot, 0.0)))
    return low, smallest


def spd_inverse(a: jax.Array) -> jax.Array:
    """Inverse of a small symmetric positive-definite matrix by an unrolled Cholesky factorisation.

    Plain element-wise JAX (the size is static), so XLA fuses it: no LAPACK/cuSOLVER call, which for 3x3 to
    7x7 matrices costs more in launches and host synchronisation than the arithmetic. A near-singular input (a pivot
    squared below ``CONDITIONING`` times the largest diagonal entry) is inverted as ``a + CONDITIONING * max diag
    * I``: large, finite values, never inf or NaN; any other input exactly.
    """
    n = a.shape[-1]
    assert a.shape == (n, n), f"spd_inverse takes one square matrix, got {a.shape}"
    scale = jnp.max(jnp.abs(jnp.diagonal(a)))
    low, smallest = _cholesky(a, 1e-12 * scale)
    damped, _ = _cholesky(a + CONDITIONING * scale * jnp.eye(n, dtype=a.dtype), 1e-12 * scale)
    low = jnp.where(smallest < CONDITIONING * scale, damped, low)
    inv_low = jnp.zeros_like(a)
    for i in range(n):  # forward substitution: row i of L^-1
        row = (jnp.eye(n, dtype=a.dtype)[i] - low[i, :i] @ inv_low[:i]) / low[i, i]
        inv_low = inv_low.at[i].set(row)
    return inv_low.T @ inv_low


def grip_command(previous: jax.Array, action: jax.Array, cfg: OscConfig) -> jax.Array:
    """PandaGripper.format_action: the 2-finger command moves by ±speed per step towards sign(action)."""
    return jnp.clip(previous + jnp.array([-1.0, 1.0]) * cfg.gripper_speed * jnp.sign(action), -1.0, 1.0)


def grip_ctrl(command: jax.Array, ctrl_range: jax.Array) -> jax.Array:
    """SimpleGripController: map the [-1, 1] command onto the finger actuators' ctrl range [2, 2]."""
    low, high = ctrl_range[:, 0], ctrl_range[:, 1]
    return 0.5 * (high + low) + 0.5 * (high - low) * command
