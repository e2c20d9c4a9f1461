"""The native C MuJoCo env against MJX on the same model, start and actions: where do the two engines part?

    python -m benchmarks.native_twin [--tasks Lift,Door] [--policies scripted,random] [--steps 500] [--seed 0]
                                     [--out FILE]

``envs.parity.Twins``: the native env (``envs.native``) resets from a key, MJX ``reset_to`` the state it reached
(the same MJX task: one model, one set of task functions), then both take the same actions: ``scripted`` runs
``envs.scripted`` closed-loop on the native env and replays its actions open-loop on MJX; ``random`` draws them
uniformly. Both run with a horizon one step longer than ``--steps`` so that no episode auto-resets. Per task and
policy it reports the largest observation difference (max-abs over the 53/57 entries) in the first 10 steps and
over the run, the step where the observations first differ by more than each of ``TOLERANCES`` (None: never),
and both engines' success. Prints a table and writes JSON (default benchmarks/out/native_twin.json). MJX
compiles for minutes on a CPU.
"""
from __future__ import annotations

import argparse
import time

from benchmarks.common import write_report

TOLERANCES = (1e-5, 1e-4, 1e-3, 1e-2)  # observation units (m, rad, rad/s)
EARLY_STEPS = 10


def compare(task: str, policy: str, steps: int, seed: int = 0, twins=None) -> dict:
    """One task and policy: the ``envs.parity`` trace of native (reference) against MJX, summarised."""
    from envs import parity

    twins = twins or parity.Twins(task, horizon=steps + 1)
    trace = parity.run(twins, steps, policy, seed)
    obs = trace.errors()["obs"]
    return dict(task=task, policy=policy, steps=steps, seed=seed,
                max_obs_diff_first_10=float(obs[:EARLY_STEPS + 1].max()), max_obs_diff=float(obs.max()),
                max_eef_diff_m=float(trace.errors()["eef"].max()),
                parting_step={str(tol): trace.parting(tol) for tol in TOLERANCES},
                success_native=float(trace.reference["success"].max()),
                success_mjx=float(trace.compared["success"].max()))


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.native_twin",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="Lift,Door")
    parser.add_argument("--policies", default="scripted,random")
    parser.add_argument("--steps", type=int, default=500, help="control steps (a whole episode: 500)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="benchmarks/out/native_twin.json")
    args = parser.parse_args(argv)
    from envs import parity

    rows = []
    print(f"{'task':<6}{'policy':<10}{'steps':>6}{'max obs diff (10 steps)':>25}{'max obs diff':>14}"
          + "".join(f"{'parts >' + format(t, 'g'):>14}" for t in TOLERANCES) + f"{'success n/m':>13}{'s':>6}")
    for task in args.tasks.split(","):
        start = time.perf_counter()
        twins = parity.Twins(task, horizon=args.steps + 1)
        for policy in args.policies.split(","):
            row = compare(task, policy, args.steps, args.seed, twins)
            row["seconds"] = round(time.perf_counter() - start, 1)
            start = time.perf_counter()
            rows.append(row)
            parts = "".join(f"{str(row['parting_step'][str(t)]):>14}" for t in TOLERANCES)
            print(f"{task:<6}{policy:<10}{args.steps:>6}{row['max_obs_diff_first_10']:>25.3g}"
                  f"{row['max_obs_diff']:>14.3g}{parts}{row['success_native']:>7.0f}/{row['success_mjx']:<5.0f}"
                  f"{row['seconds']:>6}", flush=True)
    write_report(args.out, args, rows)
    return rows


if __name__ == "__main__":
    main()
