"""What a run's policies drive into the diverged-state check, on the native backend.

    python -m benchmarks.diverged_states RUN_DIR [--envs 10] [--steps 500] [--replay 10] [--out FILE]

Each policy file of the run (``rundir.read_policies``) acts deterministically in ``--envs`` native envs of the
run's task (``envs.make(task, backend="mujoco", n=envs)``, reset from ``jax.random.split(PRNGKey(1), envs)``) for
``--steps`` control steps. Every step that ends an episode as diverged is read from the env's MjData just before
its restart: the dof with the largest |qvel| (its joint and value), whether qpos and qvel are finite, and C
MuJoCo's bad-qacc and bad-ctrl warning counts. It says whether the check (non-finite, or any |qvel| above
``PhysicsConfig.max_speed``) caught a blow-up or a finite state moving fast.

``--replay K`` then asks whether robosuite's own scene moves that joint so fast from there: the env's state K
control steps earlier (or its episode's start, if nearer) is given to robosuite (``RobosuiteEnv.reset_to``) and to
a fresh native env (``NativeEnv.reset_to``, the same rules: the arm joints become the nullspace target, the grip
command starts at 0), and both replay the policy's K recorded actions open-loop. Each record gets the joint's
largest |qvel| over the replay in each (``replay_max_abs_qvel``): the native replay says whether the fling
survives the restart's reset of the controller, robosuite's whether robosuite's scene flings it too.
Each ``--physics OVERRIDES`` adds a native replay under other ``PhysicsConfig`` settings (e.g. robosuite's
solver iterations), to tell which edit of the scene the fling needs. Prints a table and writes JSON (default benchmarks/out/diverged_states.json). CPU only.
"""
from __future__ import annotations

import argparse
import collections
import contextlib

import jax
import mujoco
import numpy as np

from benchmarks.common import write_report


@contextlib.contextmanager
def reading_restarts(env, read):
    """Within it, ``read(e)`` sees env e's MjData just before the native batch ``env`` restarts it (a finished
    or diverged episode), while the step that ended it is still there to read."""
    start = env.start

    def read_then_start(e, *args):
        read(e)
        start(e, *args)

    env.start = read_then_start
    try:
        yield
    finally:
        env.start = start


def diverged_records(env, act, steps: int, seed: int = 1, history: list | None = None) -> tuple[int, list[dict]]:
    """(diverged steps counted by the env, a record per diverged step read before its restart). ``history``, if
    given, gets each step's (qpos[n, nq], qvel[n, nv], placement {name: [n, ...]}, steps[n], actions[n, 4]):
    the states the actions were taken from, before the step."""
    model, records, now = env.model, [], [0]

    def read(e):
        data = env.datas[e]
        speed = np.abs(data.qvel)
        dof = int(np.argmax(np.where(np.isfinite(speed), speed, np.inf)))
        records.append(dict(step=now[0], env=int(e), dof=dof, joint=model.joint(model.dof_jntid[dof]).name,
                            max_abs_qvel=float(speed[dof]),
                            finite=bool(np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()),
                            bad_qacc=int(data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number),
                            bad_ctrl=int(data.warning[mujoco.mjtWarning.mjWARN_BADCTRL].number)))

    obs = env.reset(np.asarray(jax.random.split(jax.random.PRNGKey(seed), env.n)))
    counted, diverged = 0, []
    with reading_restarts(env, read):
        for t in range(1, steps + 1):
            now[0], before = t, len(records)
            actions = np.asarray(act(obs))
            if history is not None:
                history.append((np.array([d.qpos for d in env.datas]), np.array([d.qvel for d in env.datas]),
                                {k: np.array(v) for k, v in env.placement.items()}, env.steps.copy(), actions))
            out = env.step(actions)
            flagged = set(np.nonzero(out.metrics["diverged"])[0].tolist())
            diverged += [r for r in records[before:] if r["env"] in flagged]
            counted, obs = counted + len(flagged), out.obs
    return counted, diverged


def joint_speed(model, name: str):
    """A function of an MjData: the largest |qvel| over joint ``name``'s dofs in ``model``."""
    joint = model.joint(name)
    first, width = int(joint.dofadr[0]), {0: 6, 1: 3}.get(int(joint.type[0]), 1)  # free, ball, hinge/slide
    return lambda data: float(np.max(np.abs(data.qvel[first:first + width])))


def replay_in_robosuite(records: list[dict], history: list, k: int, reference, natives: dict) -> None:
    """Add each record's replay (``--replay``, module doc) in place: ``replay_from_step`` and
    ``replay_max_abs_qvel`` ({"robosuite": ..., name: ... for each of ``natives``}). ``reference``: a
    ``RobosuiteEnv`` of the task; ``natives``: {name: ``NativeSingle``} (its joint is read before any restart)."""
    for r in records:
        t, e = r["step"], r["env"]  # the step that diverged took history[t - 1]'s state and action
        start = max(t - k, t - int(history[t - 1][3][e]))  # not before the episode's first step
        qpos, qvel, placement, _, _ = history[start - 1]
        placement = {name: v[e] for name, v in placement.items()} or None
        key, actions = jax.random.PRNGKey(0), [history[step - 1][4][e] for step in range(start, t + 1)]
        speed = joint_speed(reference.raw.sim.model._model, r["joint"])
        state, top = reference.reset_to(qpos[e], qvel[e], key, placement), {"robosuite": 0.0}
        for action in actions:
            state = reference.step(state, action)
            top["robosuite"] = max(top["robosuite"], speed(reference.raw.sim.data))
        for name, native in natives.items():
            speed, top[name] = joint_speed(native.batch.model, r["joint"]), 0.0

            def read(_, name=name, speed=speed, native=native):
                top[name] = max(top[name], speed(native.batch.datas[0]))

            state = native.reset_to(qpos[e], qvel[e], key, placement)  # (its own start is not read)
            with reading_restarts(native.batch, read):
                for action in actions:
                    state = native.step(state, action)
                    read(0)
        r.update(replay_from_step=start - 1, replay_max_abs_qvel=top)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.diverged_states",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", help="a run directory with policy files (policies/*.policy)")
    parser.add_argument("--envs", type=int, default=10)
    parser.add_argument("--steps", type=int, default=500, help="control steps (the horizon is 500)")
    parser.add_argument("--replay", type=int, default=0, metavar="K",
                        help="replay each diverged step's last K actions in robosuite (module doc); 0: off")
    parser.add_argument("--physics", action="append", default=[], metavar="OVERRIDES",
                        help="with --replay, a further native replay under these PhysicsConfig overrides "
                             "(e.g. iterations=100,ls_iterations=50: robosuite's solver); repeat for more")
    parser.add_argument("--out", default="benchmarks/out/diverged_states.json")
    args = parser.parse_args(argv)
    import envs
    from envs.scene import PhysicsConfig
    from experiments import rundir

    results = {"run_dir": args.run_dir, "envs": args.envs, "steps": args.steps, "replay": args.replay,
               "replay_physics": args.physics, "policies": []}
    replayers = {}
    replayed = "; replayed: robosuite, native" + "".join(f", native {o}" for o in args.physics)
    print(f"{'policy':<22}{'diverged':>9}  joints (max |qvel|{replayed * bool(args.replay)})")
    for pi in rundir.read_policies(args.run_dir):
        name = f"{pi.meta['algorithm']} seed {pi.meta['seed']}"
        env = envs.make(pi.meta["task"], backend="mujoco", n=args.envs)
        history = [] if args.replay else None
        counted, records = diverged_records(env, pi.act, args.steps, history=history)
        if args.replay and records:
            task = pi.meta["task"]
            if task not in replayers:
                from envs.robosuite_env import RobosuiteEnv
                natives = {"native": envs.make(task, backend="mujoco", n=1).single()}
                for overrides in args.physics:
                    natives[f"native {overrides}"] = envs.make(
                        task, backend="mujoco", n=1, physics=PhysicsConfig.parse(overrides, engine="mujoco")).single()
                replayers[task] = (RobosuiteEnv(task), natives)
            replay_in_robosuite(records, history, args.replay, *replayers[task])
        joints = collections.Counter(r["joint"] for r in records)
        results["policies"].append(dict(policy=name, steps_trained=pi.meta.get("steps"), diverged_steps=counted,
                                        records=records, joints=dict(joints)))
        speeds = ", ".join(f"{r['joint']} dof {r['dof']} {r['max_abs_qvel']:.1f}" + (
            " (" + ", ".join(f"{v:.1f}" for v in r["replay_max_abs_qvel"].values()) + ")" if args.replay else "")
            for r in records)
        print(f"{name:<22}{counted:>9}  {speeds}", flush=True)
    write_report(args.out, args, results)
    return results


if __name__ == "__main__":
    main()
