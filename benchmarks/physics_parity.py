"""The parity side of the physics speed trade-off: the issue-4 gates for each solver/timestep variant.

    python -m benchmarks.physics_parity [--tasks Lift,Door] [--variants "iterations=5,ls_iterations=8;..."]
                                        [--out FILE]

A variant is a list of ``envs.scene.PhysicsConfig`` overrides (``benchmarks.common.physics``); the
empty variant is the default. For each task and variant: the largest end-effector and object
difference from robosuite over 50 random control steps (seeds 1 and 2; gate 1 cm) and whether the
scripted policy succeeds closed-loop on MJX within 200 steps; and a stress gate for what 50 steps cannot
show: ``--stress-episodes`` whole episodes (500 steps) of uniform random actions on MJX alone, every
observation finite and the object never rising faster than 1.2 m/s. Only the hand lifts it, and OSC moves the
hand at most 5 cm per 50 ms step (1 m/s); a contact that pops launches it faster (a blown-up one at
hundreds). ``benchmarks.envs --physics`` measures the speed of the same variants. Runs on the CPU
(robosuite is on the host either way).
"""
from __future__ import annotations

import argparse
import pathlib

import jax
import numpy as np

from benchmarks.common import physics, write_report
from envs import parity
from envs.robosuite_env import RobosuiteConfig
from envs.scene import CONTROL_DT

GATE_M = 0.01
MAX_RISE_SPEED = 1.2  # m/s


def stress(backends: parity.Backends, episodes: int) -> dict:
    """Largest object speed and rise speed (m/s), and whether every observation stayed finite, over
    random-action episodes."""
    env, step = backends.compared, backends.step
    reset = jax.jit(env.reset)
    top_speed, top_rise, finite = 0.0, 0.0, True
    for e in range(episodes):
        key = jax.random.PRNGKey(100 + e)
        state = reset(key)
        actions = np.asarray(jax.random.uniform(key, (env.horizon, env.action_size), minval=-1.0, maxval=1.0))
        positions = [parity.observe(backends.task, np.asarray(state.obs))["object"]]
        for action in actions:
            state = step(state, action)
            obs = np.asarray(state.obs)
            finite &= bool(np.isfinite(obs).all())
            positions.append(parity.observe(backends.task, obs)["object"])
        # The last step auto-resets: its observation is the next episode's, so it is left out.
        moved = np.diff(np.stack(positions[:-1]), axis=0)
        top_speed = max(top_speed, float(np.nanmax(np.linalg.norm(moved, axis=-1))) / CONTROL_DT)
        top_rise = max(top_rise, float(np.nanmax(moved[:, 2])) / CONTROL_DT)
    return dict(max_object_speed=top_speed, max_object_rise=top_rise, finite=finite)


def gates(task: str, variant: str, stress_episodes: int) -> dict:
    backends = parity.Backends(task, RobosuiteConfig(hard_reset=False), physics=physics(variant))
    errors = [parity.run(backends, steps=50, policy="random", seed=seed).errors() for seed in (1, 2)]
    eef = max(float(e["eef"].max()) for e in errors)
    obj = max(float(e["object"].max()) for e in errors)
    success = parity.scripted_closed_loop(backends, steps=200)
    first = int(np.argmax(success)) if success.any() else None
    stressed = stress(backends, stress_episodes)
    stable = stressed["finite"] and stressed["max_object_rise"] < MAX_RISE_SPEED
    return dict(task=task, variant=variant or "default", eef_cm=100 * eef, object_cm=100 * obj,
                scripted_success=bool(success[-1] == 1.0), first_success_step=first,
                stress_episodes=stress_episodes, **stressed,
                passes=bool(eef < GATE_M and obj < GATE_M and success[-1] == 1.0 and stable))


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.physics_parity", description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default="Lift,Door", help="comma-separated tasks")
    parser.add_argument("--variants", default=";iterations=5,ls_iterations=8",
                        help="semicolon-separated PhysicsConfig overrides, e.g. 'iterations=5,ls_iterations=8'")
    parser.add_argument("--stress-episodes", type=int, default=4, help="random-action episodes per variant")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("benchmarks/out/physics_parity.json"))
    args = parser.parse_args(argv)
    variants = args.variants.split(";")
    for variant in variants:
        physics(variant)  # fail on a bad variant before minutes of compiling
    print(f"{'task':<6}{'variant':<52}{'eef cm':>8} {'obj cm':>8}{'scripted':>10}{'obj m/s':>9}{'rise m/s':>9}"
          f"{'gates':>7}")
    results = []
    for task in args.tasks.split(","):
        for variant in variants:
            row = gates(task, variant, args.stress_episodes)
            speed, rise = (f"{row[k]:.2f}" if row["finite"] else "nan" for k in ("max_object_speed", "max_object_rise"))
            print(f"{task:<6}{row['variant']:<52}{row['eef_cm']:>8.3f} {row['object_cm']:>8.3f}"
                  f"{str(row['first_success_step']):>10}{speed:>9}{rise:>9}{'pass' if row['passes'] else 'FAIL':>7}",
                  flush=True)
            results.append(row)
    write_report(args.out, args, results)
    return results


if __name__ == "__main__":
    main()
