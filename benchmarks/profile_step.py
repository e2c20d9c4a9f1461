"""Where an MJX control step spends its time: each stage of a physics substep timed alone.

    python -m benchmarks.profile_step [--tasks Lift,Door] [--envs 1,4096] [--physics VARIANT] [--reps 50]

Each stage is ``vmap(stage)`` over N envs from a state a few random steps into an episode, applied ``--reps``
times inside one jitted ``lax.scan`` (each application feeds the next, so XLA cannot hoist it), so a row is
the stage's cost inside a compiled loop, as in the real step, and not the dispatch of a call with MJX's
hundreds of arguments. Wall and process CPU time are reported: where the CPU time equals the wall time, the
host's launches and synchronisation bound the stage, not the device. Stages, in the order ``envs.mjx_env.MjxEnv.step`` runs them
every substep: position (kinematics, collision, mass matrix), velocity, OSC (Jacobians and the controller),
actuation + acceleration, constraint solve, Euler. ``x substeps`` is the stage's share of one control step; the
last rows time the whole control step and, for reference, the small matrix inverses the controller needs.
"""
from __future__ import annotations

import argparse
import pathlib
import time

import jax
import jax.numpy as jnp
from mujoco import mjx

from benchmarks.common import physics, write_report
from envs import make, osc


def timed(fn, args, reps: int) -> tuple[float, float]:
    """(wall ms, CPU ms) per call of compiled ``fn``, after one warm-up call."""
    jax.block_until_ready(fn(*args))
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(reps):
        out = fn(*args)
    jax.block_until_ready(out)
    return 1e3 * (time.perf_counter() - wall) / reps, 1e3 * (time.process_time() - cpu) / reps


def timed_in_loop(stage, first, extras, reps: int) -> tuple[float, float]:
    """(wall ms, CPU ms) per application of ``stage(carry, *extras) -> carry`` (vmapped) in a scan of ``reps``."""
    batched = jax.vmap(stage)

    @jax.jit
    def loop(carry, extras):
        return jax.lax.scan(lambda c, _: (batched(c, *extras), None), carry, None, length=reps)[0]

    wall, cpu = timed(loop, (first, extras), 2)
    return wall / reps, cpu / reps


def stages(env, n_envs: int, reps: int) -> list[dict]:
    keys = jax.random.split(jax.random.PRNGKey(0), n_envs)
    state = jax.jit(jax.vmap(env.reset))(keys)
    step = jax.jit(jax.vmap(env.step))
    for i in range(3):
        state = step(state, jax.random.uniform(jax.random.PRNGKey(i), (n_envs, 4), minval=-1, maxval=1))
    model = env.episode_model(jax.tree.map(lambda x: x[0], state.info["placement"]))
    data = state.pipeline_state
    goal_pos = data.site_xpos[:, env.task.eef_site] + 0.01
    goal_mat, initial = data.site_xmat[:, env.task.eef_site], state.info["initial_joint"]

    def osc_stage(d, g, m, q):  # feeds the torques back as a negligible velocity change, so the loop is serial
        return d.replace(qvel=d.qvel + 1e-30 * jnp.sum(env.arm_torques(model, d, g, m, q)))

    fns = {
        "position": lambda d, *_: mjx.fwd_position(model, d),
        "velocity": lambda d, *_: mjx.fwd_velocity(model, d),
        "osc": osc_stage,
        "actuation+acceleration": lambda d, *_: mjx.fwd_acceleration(model, mjx.fwd_actuation(model, d)),
        "solve": lambda d, *_: mjx.solve(model, d),
        "euler": lambda d, *_: mjx.euler(model, d),
    }
    rows, substeps = [], env.config.physics.substeps
    for name, fn in fns.items():
        with env.physics_context():  # the stages trace with the env's contact points (its data's contact rows)
            wall, cpu = timed_in_loop(fn, data, (goal_pos, goal_mat, initial), reps)
        rows.append(dict(stage=name, n_envs=n_envs, ms=wall, cpu_ms=cpu, per_control_step_ms=wall * substeps))
    actions = jnp.zeros((n_envs, 4))
    wall, cpu = timed(step, (state, actions), max(reps // 10, 3))
    rows.append(dict(stage="control step (env.step)", n_envs=n_envs, ms=wall, cpu_ms=cpu, per_control_step_ms=wall))
    mass = jax.vmap(lambda d: mjx.full_m(model, d)[env.task.arm_dof][:, env.task.arm_dof])(data)
    for name, fn in (("inv 7x7 (jnp.linalg.inv)", jnp.linalg.inv),
                     ("pinv 7x7 (jnp.linalg.pinv, hermitian)", lambda a: jnp.linalg.pinv(a, hermitian=True)),
                     ("inv 7x7 (osc.spd_inverse)", osc.spd_inverse)):
        # a + 1e-30 inv(a) keeps the loop serial and the matrix unchanged; the controller inverts 4 per substep
        wall, cpu = timed_in_loop(lambda a, fn=fn: a + 1e-30 * fn(a), mass, (), reps)
        rows.append(dict(stage=name, n_envs=n_envs, ms=wall, cpu_ms=cpu, per_control_step_ms=4 * wall * substeps))
    return rows


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.profile_step",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="Lift,Door")
    parser.add_argument("--envs", default="1,4096")
    parser.add_argument("--physics", default="", help="PhysicsConfig overrides, e.g. 'iterations=5,ls_iterations=8'")
    parser.add_argument("--reps", type=int, default=50)
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("benchmarks/out/profile_step.json"))
    args = parser.parse_args(argv)
    config = physics(args.physics)
    device = jax.devices()[0]
    print(f"{device.platform}:{device.device_kind}, physics {config}")
    print(f"{'task':<6}{'stage':<40}{'envs':>6}{'ms':>9}{'cpu ms':>9}{'ms per control step':>21}")
    results = []
    for task in args.tasks.split(","):
        env = make(task, backend="mjx", physics=config)
        for n in (int(x) for x in args.envs.split(",")):
            for row in stages(env, n, args.reps):
                row["task"] = task
                print(f"{task:<6}{row['stage']:<40}{n:>6}{row['ms']:>9.3f}{row['cpu_ms']:>9.3f}"
                      f"{row['per_control_step_ms']:>21.2f}", flush=True)
                results.append(row)
    write_report(args.out, args, results)
    return results


if __name__ == "__main__":
    main()
