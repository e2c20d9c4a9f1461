"""The parity side of the physics speed trade-off: the issue-4 gates for each solver/timestep variant.

    python -m benchmarks.physics_parity [--tasks Lift,Door] [--variants "iterations=5,ls_iterations=8;..."]
                                        [--out FILE]

A variant is a list of ``envs.scene.PhysicsConfig`` overrides (``benchmarks.common.physics``); the
empty variant is the default. For each task and variant: the largest end-effector and object
difference from robosuite over 50 random control steps (seeds 1 and 2; gate 1 cm) and whether the
scripted policy succeeds closed-loop on MJX within 200 steps. ``benchmarks.envs --physics`` measures
the speed of the same variants. Runs on the CPU (robosuite is on the host either way).
"""
from __future__ import annotations

import argparse
import pathlib

import numpy as np

from benchmarks.common import physics, write_report
from envs import parity
from envs.robosuite_env import RobosuiteConfig

GATE_M = 0.01


def gates(task: str, variant: str) -> dict:
    backends = parity.Backends(task, RobosuiteConfig(hard_reset=False), physics=physics(variant))
    errors = [parity.run(backends, steps=50, policy="random", seed=seed).errors() for seed in (1, 2)]
    eef = max(float(e["eef"].max()) for e in errors)
    obj = max(float(e["object"].max()) for e in errors)
    success = parity.scripted_closed_loop(backends, steps=200)
    first = int(np.argmax(success)) if success.any() else None
    return dict(task=task, variant=variant or "default", eef_cm=100 * eef, object_cm=100 * obj,
                scripted_success=bool(success[-1] == 1.0), first_success_step=first,
                passes=bool(eef < GATE_M and obj < GATE_M and success[-1] == 1.0))


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", default="Lift,Door", help="comma-separated tasks")
    parser.add_argument("--variants", default=";iterations=5,ls_iterations=8",
                        help="semicolon-separated PhysicsConfig overrides, e.g. 'iterations=5,ls_iterations=8'")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("benchmarks/out/physics_parity.json"))
    args = parser.parse_args(argv)
    variants = args.variants.split(";")
    for variant in variants:
        physics(variant)  # fail on a bad variant before minutes of compiling
    print(f"{'task':<6}{'variant':<52}{'eef cm':>8}{'obj cm':>8}{'scripted':>10}{'gates':>7}")
    results = []
    for task in args.tasks.split(","):
        for variant in variants:
            row = gates(task, variant)
            print(f"{task:<6}{row['variant']:<52}{row['eef_cm']:>8.3f}{row['object_cm']:>8.3f}"
                  f"{str(row['first_success_step']):>10}{'pass' if row['passes'] else 'FAIL':>7}", flush=True)
            results.append(row)
    write_report(args.out, args, results)
    return results


if __name__ == "__main__":
    main()
