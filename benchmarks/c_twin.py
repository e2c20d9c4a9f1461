"""The training computation's warm-up on the MJX scene stepped by C MuJoCo: is a divergence the model's or MJX's?

    python -m benchmarks.c_twin [--task Lift] [--seed 1] [--envs-per-seed 100] [--steps 50] [--iterations N]
                                [--out FILE]

The MJX env's own ``mj_model`` (the dieted scene, the same solver settings), its start states (``sample_initial``
of the keys the training computation resets with) and its uniform-random warm-up actions (``warmup_actions``, the
same keys as ``dspear_jax.train``), stepped by C MuJoCo in robosuite's ``lite_physics`` order by the native backend
(``envs.native``: ``mj_step1``, the MJX task's OSC torques from C MuJoCo's mass matrix, Jacobians and bias forces,
``mj_step2``) at every substep, all envs as one batch. It reports the largest |qvel| each env reached and how far
the object moved (the twin restarts only non-finite states, so that speeds above ``max_speed`` show). If C MuJoCo
stays sound where MJX diverges on the same states and actions, the model is sound and MJX's numerics are at fault.
Prints a table and writes JSON (default benchmarks/out/c_twin.json). CPU only.
"""
from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from benchmarks.common import write_report
from envs.native import NativeEnv
from envs.scene import PhysicsConfig


def warmup_actions(seed: int, envs_per_seed: int, steps: int, action_size: int = 4) -> tuple[jax.Array, np.ndarray]:
    """(the K reset keys, the [steps, K, action_size] uniform-random actions) of run ``seed``'s warm-up.

    ``train.make_train``'s ``init`` splits PRNGKey(seed) into (learner, env, run) keys and resets env i from the
    i-th split of the env key; each iteration's ``choose_action`` splits the run key in three (policy, random,
    next) and draws the actions from the second, then ``record`` splits the next key in two (update, next).
    tests/test_benchmarks.py checks this against the training computation's own replay."""
    _, k_env, key = jax.random.split(jax.random.PRNGKey(seed), 3)
    actions = []
    for _ in range(steps):
        _, k_random, key = jax.random.split(key, 3)
        actions.append(np.asarray(jax.random.uniform(k_random, (envs_per_seed, action_size), minval=-1.0,
                                                  maxval=1.0)))
        _, key = jax.random.split(key)
    return jax.random.split(k_env, envs_per_seed), np.stack(actions)


def step_in_c(task, reset_keys: jax.Array, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The envs started from ``reset_keys`` [K] through ``actions`` [steps, K, 4] in C MuJoCo, one native batch of
    ``task`` (an ``envs.task.Task``): (max |qvel| after each control step [K, steps], inf where the state went
    non-finite; qpos after each [K, steps, nq])."""
    batch = NativeEnv(task, len(reset_keys))
    batch.reset(np.asarray(reset_keys))
    speeds, poses = [], []
    for action in actions:
        diverged = batch.step(action).metrics["diverged"]
        speeds.append(np.where(diverged, np.inf, [np.abs(data.qvel).max() for data in batch.datas]))
        poses.append(np.stack([data.qpos.copy() for data in batch.datas]))
    return np.stack(speeds, 1), np.stack(poses, 1)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.c_twin",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="Lift", choices=["Lift"])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--envs-per-seed", type=int, default=100)
    parser.add_argument("--steps", type=int, default=50, help="control steps (the warm-up is 50 at K=100)")
    parser.add_argument("--iterations", type=int, default=0, help="solver iterations (0: the env's own)")
    parser.add_argument("--out", default="benchmarks/out/c_twin.json")
    args = parser.parse_args(argv)
    import envs

    physics = PhysicsConfig.for_engine("mjx", max_speed=float("inf"),  # only non-finite states restart: the speeds
                                       **({"iterations": args.iterations} if args.iterations else {}))  # are the report
    env = envs.make(args.task, backend="mjx", physics=physics)
    reset_keys, actions = warmup_actions(args.seed, args.envs_per_seed, args.steps)
    starts = np.asarray(jax.vmap(lambda k: env.task.sample_initial(k)[0])(reset_keys))
    t0 = time.perf_counter()
    speeds, poses = step_in_c(env.task, reset_keys, actions)
    cube = slice(env.task.cube_qpos, env.task.cube_qpos + 3)
    cube_travel = np.linalg.norm(poses[:, :, cube] - starts[:, None, cube], axis=-1).max(1)
    worst = int(np.argmax(speeds.max(1)))
    result = {"task": args.task, "seed": args.seed, "envs": args.envs_per_seed, "steps": args.steps,
              "solver_iterations": int(env.mj_model.opt.iterations), "max_qvel": float(speeds.max()),
              "worst_env": worst, "max_object_travel_m": float(cube_travel.max()),
              "envs_above_max_speed": int((speeds.max(1) > PhysicsConfig().max_speed).sum()),
              "seconds": round(time.perf_counter() - t0, 1)}
    print(f"{'seed':>5} {'envs':>5} {'steps':>6} {'max|qvel|':>10} {'worst env':>10} {'cube travel m':>14} "
          f"{'diverged envs':>14}")
    print(f"{args.seed:>5} {args.envs_per_seed:>5} {args.steps:>6} {result['max_qvel']:>10.3g} {worst:>10} "
          f"{result['max_object_travel_m']:>14.3f} {result['envs_above_max_speed']:>14}")
    write_report(args.out, args, result)


if __name__ == "__main__":
    main()
