"""The training program's warm-up on the MJX scene stepped by C MuJoCo: is a divergence the model's or MJX's?

    python -m benchmarks.c_twin [--task Lift] [--seed 1] [--envs-per-seed 100] [--steps 50] [--iterations N]
                                [--out FILE]

The MJX env's own ``mj_model`` (the dieted scene, the same solver settings), its start states (``sample_initial``
of the keys the program resets with) and the program's uniform-random warm-up actions (``warmup_actions``, the
same keys as ``dspear_jax.train``), stepped by C MuJoCo in robosuite's ``lite_physics`` order (``mj_step1``, the
OSC torques of ``envs.osc`` from C MuJoCo's mass matrix, Jacobians and bias forces, ``mj_step2``) at every
substep. It reports the largest |qvel| each env reached and how far the object moved. If C MuJoCo stays sound
where MJX diverges on the same states and actions, the model is sound and MJX's numerics are at fault.
Prints a table and writes JSON (default benchmarks/out/c_twin.json). CPU only; seconds per hundred envs.
"""
from __future__ import annotations

import argparse
import time

import jax
import mujoco
import numpy as np

from benchmarks.common import write_report
from envs import osc


def warmup_actions(seed: int, envs_per_seed: int, steps: int, action_size: int = 4) -> tuple[jax.Array, np.ndarray]:
    """(the K reset keys, the [steps, K, action_size] uniform-random actions) of run ``seed``'s warm-up.

    ``train.make_train``'s ``init`` splits PRNGKey(seed) into (learner, env, run) keys and resets env i from the
    i-th split of the env key; each iteration's ``choose_action`` splits the run key in three (policy, random,
    next) and draws the actions from the second, then ``record`` splits the next key in two (update, next).
    tests/test_benchmarks.py checks this against the training program's own replay."""
    _, k_env, key = jax.random.split(jax.random.PRNGKey(seed), 3)
    actions = []
    for _ in range(steps):
        _, k_random, key = jax.random.split(key, 3)
        actions.append(np.asarray(jax.random.uniform(k_random, (envs_per_seed, action_size), minval=-1.0,
                                                  maxval=1.0)))
        _, key = jax.random.split(key)
    return jax.random.split(k_env, envs_per_seed), np.stack(actions)


def step_in_c(env, qpos: np.ndarray, actions: np.ndarray, model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """One env from ``qpos`` (zero velocity) through ``actions`` [steps, 4] in C MuJoCo: (max |qvel| after each
    control step [steps], qpos after each [steps, nq])."""
    cfg = env.config.osc
    torques = jax.jit(lambda *a: osc.arm_torques(*a, cfg=cfg))
    goal = jax.jit(lambda *a: osc.set_goal(*a, cfg=cfg))
    grip_command = jax.jit(lambda g, a: osc.grip_command(g, a, cfg))
    lo, hi = env._arm_range[:, 0], env._arm_range[:, 1]
    glo, ghi = env._grip_range[:, 0], env._grip_range[:, 1]
    site, arm_dof, arm_q = env._eef_site, env._arm_dof, env._arm_qpos
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    initial_joint, grip = data.qpos[arm_q].copy(), np.zeros(2)
    mass, jac_pos, jac_rot = np.zeros((model.nv, model.nv)), np.zeros((3, model.nv)), np.zeros((3, model.nv))
    speeds, poses = [], []
    for action in actions:
        grip = np.asarray(grip_command(grip, action[3]))
        grip_ctrl = np.clip(np.asarray(osc.grip_ctrl(grip, env._grip_range)), glo, ghi)
        for substep in range(env.config.physics.substeps):
            mujoco.mj_step1(model, data)
            eef_pos, eef_mat = data.site_xpos[site].copy(), data.site_xmat[site].reshape(3, 3).copy()
            if substep == 0:  # the goal is set once per control step, after the first position stage
                goal_pos, goal_mat = goal(action[:3], eef_pos, eef_mat, data.site_xmat[env._base_site].reshape(3, 3))
            mujoco.mj_fullM(model, mass, data.qM)
            mujoco.mj_jac(model, data, jac_pos, jac_rot, eef_pos, env._eef_site_body)
            tau = torques(mass[np.ix_(arm_dof, arm_dof)], jac_pos[:, arm_dof], jac_rot[:, arm_dof],
                          data.qfrc_bias[arm_dof], data.qpos[arm_q], data.qvel[arm_dof], eef_pos, eef_mat,
                          goal_pos, goal_mat, initial_joint)
            data.ctrl[env._arm_act] = np.clip(np.asarray(tau), lo, hi)
            data.ctrl[env._grip_act] = grip_ctrl
            mujoco.mj_step2(model, data)
        speeds.append(np.max(np.abs(data.qvel)))
        poses.append(data.qpos.copy())
    return np.array(speeds), np.array(poses)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="Lift", choices=["Lift"])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--envs-per-seed", type=int, default=100)
    parser.add_argument("--steps", type=int, default=50, help="control steps (the warm-up is 50 at K=100)")
    parser.add_argument("--iterations", type=int, default=0, help="solver iterations (0: the env's own)")
    parser.add_argument("--out", default="benchmarks/out/c_twin.json")
    args = parser.parse_args(argv)
    import envs

    env = envs.make(args.task, backend="mjx")
    model = env.mj_model
    if args.iterations:
        model.opt.iterations = args.iterations
    reset_keys, actions = warmup_actions(args.seed, args.envs_per_seed, args.steps)
    starts = np.asarray(jax.vmap(lambda k: env.sample_initial(k)[0])(reset_keys))
    t0 = time.perf_counter()
    speeds, cube_travel = [], []
    cube = slice(env._cube_qpos, env._cube_qpos + 3)
    for e in range(args.envs_per_seed):
        speed, poses = step_in_c(env, starts[e], actions[:, e], model)
        speeds.append(speed)
        cube_travel.append(float(np.max(np.linalg.norm(poses[:, cube] - starts[e][cube], axis=1))))
    speeds = np.stack(speeds)  # [envs, steps]
    worst = int(np.argmax(speeds.max(1)))
    result = {"task": args.task, "seed": args.seed, "envs": args.envs_per_seed, "steps": args.steps,
              "solver_iterations": int(model.opt.iterations), "max_qvel": float(speeds.max()),
              "worst_env": worst, "max_object_travel_m": float(max(cube_travel)),
              "envs_above_max_speed": int((speeds.max(1) > env.config.physics.max_speed).sum()),
              "seconds": round(time.perf_counter() - t0, 1)}
    print(f"{'seed':>5} {'envs':>5} {'steps':>6} {'max|qvel|':>10} {'worst env':>10} {'cube travel m':>14} "
          f"{'diverged envs':>14}")
    print(f"{args.seed:>5} {args.envs_per_seed:>5} {args.steps:>6} {result['max_qvel']:>10.3g} {worst:>10} "
          f"{result['max_object_travel_m']:>14.3f} {result['envs_above_max_speed']:>14}")
    write_report(args.out, args, result)


if __name__ == "__main__":
    main()
