"""The transfer gate's noise floor: how far a policy's robosuite return moves when robosuite is played again with
its first action nudged, beside how far the native backend moves it.

    python -m benchmarks.transfer_floor --task Door --policy FILE [--policy FILE ...] [--starts 30]
                                        [--nudge 1e-4] [--out FILE]

``envs.fidelity``'s transfer gate holds the compared backend's mean return over the starts within 10% of
robosuite's. A policy whose episodes are chaotic (a slip of the hand on the handle or the cube decides the
return) cannot be held to that: robosuite itself, played from the same starts with the first action of each
episode moved by ``--nudge`` in every dimension, lands elsewhere. Per policy this plays, over ``--starts`` of
robosuite's starts (``fidelity.start_key``), one episode each of: robosuite, robosuite nudged, and the native
backend at its default physics from robosuite's states; it prints the three means and the two relative gaps at
10 starts and at all of them, and writes every return to JSON (default benchmarks/out/transfer_floor.json). CPU.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.common import write_report


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.transfer_floor", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=("Lift", "Door"), required=True)
    parser.add_argument("--policy", action="append", required=True, help="a policy file (repeatable)")
    parser.add_argument("--starts", type=int, default=30)
    parser.add_argument("--nudge", type=float, default=1e-4, help="added to every dimension of the first action")
    parser.add_argument("--out", default="benchmarks/out/transfer_floor.json")
    args = parser.parse_args(argv)

    from dspear_jax import policy
    from envs import fidelity

    reference, compared = fidelity.Reference(args.task), fidelity.Compared(args.task, "mujoco")
    starts = range(args.starts)
    results = {}
    print(f"{'policy':<60} {'starts':>6} {'robosuite':>9} {'nudged':>8} {'gap':>7} {'mujoco':>8} {'gap':>7}")
    for path in args.policy:
        act = fidelity.learned_act(policy.load(path))
        t0 = time.perf_counter()
        plays = {"robosuite": reference.play(starts, act, fidelity.TRANSFER_STEPS),
                 "robosuite_nudged": reference.play(starts, fidelity.nudged(act, 0, args.nudge),
                                                    fidelity.TRANSFER_STEPS),
                 "mujoco": compared.play([reference.start_state(i) for i in starts], act, fidelity.TRANSFER_STEPS)}
        returns = {name: play.returns for name, play in plays.items()}
        results[path] = {**{name: r.tolist() for name, r in returns.items()},
                         "seconds": round(time.perf_counter() - t0, 1)}
        for n in sorted({min(10, args.starts), args.starts}):
            base, moved, native = (float(np.mean(returns[k][:n])) for k in returns)
            results[path][f"gaps_at_{n}_starts"] = {"nudged": moved / base - 1, "mujoco": native / base - 1}
            print(f"{path[-60:]:<60} {n:>6} {base:9.1f} {moved:8.1f} {moved / base - 1:+7.1%} {native:8.1f} "
                  f"{native / base - 1:+7.1%}")
    write_report(args.out, args, results)


if __name__ == "__main__":
    main()
