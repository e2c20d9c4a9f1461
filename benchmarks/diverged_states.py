"""What a run's policies drive into the diverged-state check, on the native backend.

    python -m benchmarks.diverged_states RUN_DIR [--envs 10] [--steps 500] [--out FILE]

Each policy file of the run (``rundir.read_policies``) acts deterministically in ``--envs`` native envs of the
run's task (``envs.make(task, backend="mujoco", n=envs)``, reset from ``jax.random.split(PRNGKey(1), envs)``) for
``--steps`` control steps. Every step that ends an episode as diverged is read from the env's MjData just before
its restart: the dof with the largest |qvel| (its joint and value), whether qpos and qvel are finite, and C
MuJoCo's bad-qacc and bad-ctrl warning counts. It says whether the check (non-finite, or any |qvel| above
``PhysicsConfig.max_speed``) caught a blow-up or a finite state moving fast. Prints a table and writes JSON
(default benchmarks/out/diverged_states.json). CPU only.
"""
from __future__ import annotations

import argparse
import collections

import jax
import mujoco
import numpy as np

from benchmarks.common import write_report


def diverged_records(env, act, steps: int, seed: int = 1) -> tuple[int, list[dict]]:
    """(diverged steps counted by the env, a record per diverged step read before its restart)."""
    model, records, now = env.model, [], [0]
    start = env._start

    def read_then_start(e, *args):  # the env restarts a diverged (or finished) episode here
        data = env.datas[e]
        speed = np.abs(data.qvel)
        dof = int(np.argmax(np.where(np.isfinite(speed), speed, np.inf)))
        records.append(dict(step=now[0], env=int(e), dof=dof, joint=model.joint(model.dof_jntid[dof]).name,
                            max_abs_qvel=float(speed[dof]),
                            finite=bool(np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()),
                            bad_qacc=int(data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number),
                            bad_ctrl=int(data.warning[mujoco.mjtWarning.mjWARN_BADCTRL].number)))
        start(e, *args)

    obs = env.reset(np.asarray(jax.random.split(jax.random.PRNGKey(seed), env.n)))
    env._start, counted, diverged = read_then_start, 0, []
    try:
        for t in range(1, steps + 1):
            now[0], before = t, len(records)
            out = env.step(np.asarray(act(obs)))
            flagged = set(np.nonzero(out.diverged)[0].tolist())
            diverged += [r for r in records[before:] if r["env"] in flagged]
            counted, obs = counted + len(flagged), out.obs
    finally:
        env._start = start
    return counted, diverged


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", help="a run directory with policy files (policies/*.policy)")
    parser.add_argument("--envs", type=int, default=10)
    parser.add_argument("--steps", type=int, default=500, help="control steps (the horizon is 500)")
    parser.add_argument("--out", default="benchmarks/out/diverged_states.json")
    args = parser.parse_args(argv)
    import envs
    from experiments import rundir

    results = {"run_dir": args.run_dir, "envs": args.envs, "steps": args.steps, "policies": []}
    print(f"{'policy':<22}{'diverged':>9}  joints (max |qvel|)")
    for pi in rundir.read_policies(args.run_dir):
        name = f"{pi.meta['algorithm']} seed {pi.meta['seed']}"
        env = envs.make(pi.meta["task"], backend="mujoco", n=args.envs)
        counted, records = diverged_records(env, pi.act, args.steps)
        joints = collections.Counter(r["joint"] for r in records)
        results["policies"].append(dict(policy=name, steps_trained=pi.meta.get("steps"), diverged_steps=counted,
                                        records=records, joints=dict(joints)))
        speeds = ", ".join(f"{r['joint']} dof {r['dof']} {r['max_abs_qvel']:.1f}" for r in records)
        print(f"{name:<22}{counted:>9}  {speeds}", flush=True)
    write_report(args.out, args, results)
    return results


if __name__ == "__main__":
    main()
