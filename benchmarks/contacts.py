"""Contacts per geom pair: C MuJoCo against MJX at robosuite's own states along a policy's episode.

    python -m benchmarks.contacts --task Lift --policy FILE [--start 0] [--steps 120] [--every 6]
                                  [--contact-points mujoco|mjx] [--out FILE]

A learned policy (or the task's scripted one) plays one episode in robosuite itself from
``fidelity.start_key(start)``; every ``--every`` steps its physics state (and, for Door, robosuite's placement of
the door in its model) is set on the scene's model (the diet; the same qpos/qvel layout) and both engines find
its contacts, C MuJoCo (``mj_forward``) and MJX (``mjx.forward``). Printed per step: each geom pair in contact
with the task's object (the cube; the door's handle, latch and panel), as C's contacts / MJX's. Two engines that make a
different number of contact points for one pair press the object differently: MJX collides a convex mesh with a
box by a four-point manifold where C MuJoCo makes one point there, and two boxes by four points that repeat C's;
``--contact-points`` is the scene's ``PhysicsConfig.contact_points`` (default "mujoco": MJX keeps C MuJoCo's points,
``envs.contact_points``; "mjx": its own). Writes JSON (default
benchmarks/out/contacts.json). CPU or any device; MJX's forward compiles once (minutes on a CPU).
"""
from __future__ import annotations

import argparse
import collections

import mujoco
import numpy as np

from benchmarks.common import write_report
from envs import scene

OBJECTS = {"Lift": ("cube",), "Door": ("Door_handle", "Door_latch", "Door_panel")}


def pair_counts(model: mujoco.MjModel, geom1, geom2, dist, objects) -> dict[str, int]:
    """Contacts (dist < 0) per geom pair touching one of ``objects`` (name fragments), as "geom/geom": count."""
    name = lambda g: mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g))  # noqa: E731
    counts = collections.Counter()
    for g1, g2, d in zip(geom1, geom2, dist):
        pair = sorted((name(g1), name(g2)))
        if d < 0 and any(o in p for p in pair for o in objects):
            counts["/".join(pair)] += 1
    return dict(sorted(counts.items()))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.contacts", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=tuple(OBJECTS), required=True)
    parser.add_argument("--policy", required=True, help="a policy file, or 'scripted' (the task's scripted policy)")
    parser.add_argument("--start", type=int, default=0, help="robosuite's start (fidelity.start_key)")
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--every", type=int, default=6)
    parser.add_argument("--contact-points", choices=scene.CONTACT_POINTS, default=scene.PhysicsConfig().contact_points)
    parser.add_argument("--out", default="benchmarks/out/contacts.json")
    args = parser.parse_args(argv)

    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from dspear_jax import policy
    from envs import contact_points, fidelity

    act = jax.jit(fidelity.scripted_act(args.task) if args.policy == "scripted"
                  else fidelity.learned_act(policy.load(args.policy)))
    reference = fidelity.Reference(args.task)
    model, objects = scene.build_model(args.task), OBJECTS[args.task]
    state, rows = reference.env.reset(fidelity.start_key(args.start)), []
    # robosuite places the door in its model, not in qpos: the episode's body poses (the diet keeps every body)
    model.body_pos[:], model.body_quat[:] = reference.env.raw.sim.model.body_pos, reference.env.raw.sim.model.body_quat
    data, mjx_model, forward = mujoco.MjData(model), mjx.put_model(model), jax.jit(mjx.forward)
    for t in range(args.steps):
        state = reference.env.step(state, np.asarray(act(jnp.asarray(state.obs), t), np.float64))
        if t % args.every:
            continue
        sim = reference.env.raw.sim.data
        data.qpos[:], data.qvel[:] = sim.qpos, sim.qvel
        mujoco.mj_forward(model, data)
        c = pair_counts(model, data.contact.geom1, data.contact.geom2, data.contact.dist, objects)
        with contact_points.contact_points(args.contact_points):  # traced (first call) and sized under the setting
            con = forward(mjx_model, mjx.put_data(model, data))._impl.contact
        m = pair_counts(model, np.asarray(con.geom1), np.asarray(con.geom2), np.asarray(con.dist), objects)
        rows.append(dict(step=t, c_mujoco=c, mjx=m))
        print(f"step {t:>4}: " + ", ".join(f"{pair} {c.get(pair, 0)}/{m.get(pair, 0)}" for pair in sorted({*c, *m})),
              flush=True)
    write_report(args.out, args, rows)


if __name__ == "__main__":
    main()
