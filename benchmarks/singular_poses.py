"""The OSC at singular poses on the native backend: bad controls with and without the damped inverse.

    python -m benchmarks.singular_poses [--envs 8] [--steps 500] [--settings damped,undamped] [--out FILE]

tests/test_native.py's regression scenario: ``envs.make("Lift", backend="mujoco", n=envs)`` reset from
``jax.random.split(jax.random.PRNGKey(0), envs)``, env i holding the i-th of ``ACTIONS`` (constant, saturated) for
``--steps`` control steps, once per setting of ``envs.osc.spd_inverse``:

- ``damped``: envs.osc as it is (near-singular inputs damped by ``osc.CONDITIONING``).
- ``undamped``: ``osc.CONDITIONING`` set to 0 in this process while its functions are traced (the native batched
  functions are rebuilt for each setting): the damped factor is then the plain one, so ``spd_inverse`` is the undamped
  Cholesky (pivots floored at 1e-12 of the largest diagonal entry), as before the fix.

Per setting and env it reports C MuJoCo's mjWARN_BADCTRL count ("Nan, Inf or huge value in CTRL": C MuJoCo zeroes
the controls), the control step (1-based) during which the first appeared (None: never), the diverged steps, and
the largest condition number of ``J M⁻¹ Jᵀ``, the operational-space inertia inverse the OSC inverts: computed in
float64 with ``mj_fullM`` and ``mj_jacSite`` (the end-effector site, the arm dofs: ``Task.osc_torques``' slices)
from each env's MjData at every substep's position stage (where the OSC reads them), for the position part
(3×3, ``lambda_pos``) and the full 6×6 (``lambda_full``), with the eigenvalues at the worst pose. Warnings a reset
clears (``mj_resetData`` at an episode's end) are counted before it. The XLA optimisation level moves which states
give NaN, so the JSON records ``XLA_FLAGS``. Prints a table and writes JSON (default
benchmarks/out/singular_poses.json). CPU only.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import time

import jax
import mujoco
import numpy as np

from benchmarks.common import write_report

# tests/test_native.py::test_an_arm_stretched_to_a_singular_pose_gets_finite_torques: env i holds ACTIONS[i]
ACTIONS = np.array([[1, 1, 1, 1], [1, 0, 0, 0], [-1, 0, 0, 0], [0, 1, 0, 0], [0, -1, 0, 0], [0, 0, 1, 0],
                    [0, 0, -1, 1], [1, 1, -1, -1]], np.float32)
SETTINGS = ("damped", "undamped")


@contextlib.contextmanager
def conditioning(setting: str):
    """``osc.CONDITIONING`` of ``setting`` while the block runs, with the native batched functions traced afresh
    inside it (``envs.native`` caches them per task; the constant is read when they are traced)."""
    from envs import native, osc

    saved = osc.CONDITIONING
    osc.CONDITIONING = {"damped": saved, "undamped": 0.0}[setting]
    native.clear_batched_functions()
    try:
        yield osc.CONDITIONING
    finally:
        osc.CONDITIONING = saved
        native.clear_batched_functions()


class Watch:
    """Per env of a ``NativeEnv``: the bad-control warnings (counted across resets) and the conditioning of the
    OSC's operational-space matrices at every substep's position stage."""

    def __init__(self, env):
        self.env, m, n = env, env.model, env.n
        self.arm, self.site = env.task.arm_dof, env.task.eef_site
        self.mass, self.jac = np.zeros((m.nv, m.nv)), np.zeros((6, m.nv))
        self.banked = np.zeros(n, np.int64)  # warnings of episodes already reset
        self.worst = {part: [dict(condition=0.0, step=None, eig_min=None, eig_max=None) for _ in range(n)]
                      for part in ("pos", "full")}
        self.step = 0
        position_stage, start = env.position_stage, env.start

        def watched_position_stage():
            position_stage()
            self._measure()

        def watched_start(e, *args):
            self.banked[e] += self.env.datas[e].warning[mujoco.mjtWarning.mjWARN_BADCTRL].number
            start(e, *args)

        env.position_stage, env.start = watched_position_stage, watched_start

    def bad_ctrl(self) -> np.ndarray:
        current = [d.warning[mujoco.mjtWarning.mjWARN_BADCTRL].number for d in self.env.datas]
        return self.banked + np.array(current, np.int64)

    def _measure(self) -> None:
        m, arm = self.env.model, self.arm
        for e, data in enumerate(self.env.datas):
            mujoco.mj_fullM(m, self.mass, data.qM)
            mujoco.mj_jacSite(m, data, self.jac[:3], self.jac[3:], self.site)
            mass, jac = self.mass[np.ix_(arm, arm)], self.jac[:, arm]
            inverse = jac @ np.linalg.solve(mass, jac.T)  # J M^-1 J^T, float64
            for part, block in (("pos", inverse[:3, :3]), ("full", inverse)):
                eig = np.linalg.eigvalsh(block)
                condition = float(eig[-1] / eig[0]) if eig[0] > 0 else float("inf")
                worst = self.worst[part][e]
                if condition > worst["condition"]:
                    worst.update(condition=condition, step=self.step, eig_min=float(eig[0]), eig_max=float(eig[-1]))


def run(setting: str, n_envs: int, steps: int) -> dict:
    """One setting: the batch through ``steps`` control steps, per env its warnings, divergences, conditioning."""
    import envs

    with conditioning(setting) as value:
        t0 = time.perf_counter()
        env = envs.make("Lift", backend="mujoco", n=n_envs)
        watch = Watch(env)
        env.reset(np.asarray(jax.random.split(jax.random.PRNGKey(0), n_envs)))
        actions = ACTIONS[:n_envs]
        first = [None] * n_envs
        diverged = np.zeros(n_envs, np.int64)
        for t in range(1, steps + 1):
            watch.step = t
            diverged += np.asarray(env.step(actions).metrics["diverged"], np.int64)
            for e in np.nonzero(watch.bad_ctrl() > 0)[0]:
                first[e] = first[e] or t
        bad = watch.bad_ctrl()
        rows = [dict(env=e, action=actions[e].tolist(), bad_ctrl=int(bad[e]), first_bad_ctrl_step=first[e],
                     diverged_steps=int(diverged[e]), condition_pos=watch.worst["pos"][e],
                     condition_full=watch.worst["full"][e]) for e in range(n_envs)]
        return dict(setting=setting, conditioning=value, seconds=round(time.perf_counter() - t0, 1), envs=rows)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.singular_poses",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, default=len(ACTIONS), choices=range(1, len(ACTIONS) + 1),
                        help="envs of the batch: the first N of the test's eight actions")
    parser.add_argument("--steps", type=int, default=500, help="control steps (the horizon is 500)")
    parser.add_argument("--settings", default=",".join(SETTINGS), help=f"comma-separated, of {', '.join(SETTINGS)}")
    parser.add_argument("--out", default="benchmarks/out/singular_poses.json")
    args = parser.parse_args(argv)
    settings = args.settings.split(",")
    if unknown := set(settings) - set(SETTINGS):
        parser.error(f"unknown settings {sorted(unknown)}; valid: {', '.join(SETTINGS)}")
    xla_flags = os.environ.get("XLA_FLAGS", "")
    print(f"XLA_FLAGS={xla_flags!r}, {args.envs} envs, {args.steps} steps")
    print(f"{'setting':<10}{'env':>4}{'bad ctrl':>9}{'first':>7}{'diverged':>9}{'max cond pos':>14}{'at step':>8}"
          f"{'eig min':>10}{'eig max':>9}{'max cond 6x6':>14}{'s':>7}")
    results = {"xla_flags": xla_flags, "task": "Lift", "envs": args.envs, "steps": args.steps,
               "reset_keys": f"jax.random.split(jax.random.PRNGKey(0), {args.envs})",
               "undamped_how": "envs.osc.CONDITIONING patched to 0.0 inside this process while the native batched "
                               "functions are traced (the damped factor is then the plain one)",
               "matrix": "J M^-1 J^T of the end-effector site over the arm dofs (float64, mj_fullM and mj_jacSite at "
                         "every substep's position stage); pos: its 3x3 position block, full: 6x6",
               "settings": {}}
    for setting in settings:
        result = run(setting, args.envs, args.steps)
        results["settings"][setting] = result
        for row in result["envs"]:
            pos, full = row["condition_pos"], row["condition_full"]
            print(f"{setting:<10}{row['env']:>4}{row['bad_ctrl']:>9}{str(row['first_bad_ctrl_step']):>7}"
                  f"{row['diverged_steps']:>9}{pos['condition']:>14.3g}{str(pos['step']):>8}{pos['eig_min']:>10.2g}"
                  f"{pos['eig_max']:>9.3g}{full['condition']:>14.3g}{result['seconds']:>7}", flush=True)
    write_report(args.out, args, results)
    return results


if __name__ == "__main__":
    main()
