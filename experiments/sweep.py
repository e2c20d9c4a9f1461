"""Several tasks, each with several algorithms side by side, and one combined report.

    python -m experiments.sweep --envs Lift,Door --algos dspear,sac,td3,ddpg            # the paper's table
    python -m experiments.sweep --envs Lift,Door --algos dspear,no-dual-stream,no-low-actor,no-high-critic \
        --out runs/ablation                                                             # the ablation figure

Every other flag is a training flag (``python -m experiments.lift --help``) and applies to every task. Each task
runs as one computation in ``OUT/<env>``; ``OUT/table.md`` and ``OUT/curves.png`` (``ablation.png`` when the algorithms
include ablations) cover all tasks. ``--time-budget M`` bounds the whole sweep (exit status 3 when it stops);
``--resume`` continues each task from its checkpoint and starts the tasks not begun.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time

BASELINES = ("dspear", "sac", "td3", "ddpg")


def main(argv=None) -> int:
    # Imported here: host env workers (spawned) import this module again when it is run, and need none of these.
    from dspear_jax import multihost
    from experiments import cli, published, report, run_args, rundir

    parser = argparse.ArgumentParser(prog="python -m experiments.sweep",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="Lift,Door", help="comma list of tasks (Lift, Door; any case)")
    parser.add_argument("--algos", default=",".join(BASELINES), help="comma list of algorithms")
    parser.add_argument("--out", default="runs/sweep", help="output directory")
    parser.add_argument("--resume", action="store_true",
                        help="continue every task's run from its checkpoint (finished tasks are kept as they are)")
    parser.add_argument("--time-budget", type=float, default=0.0,
                        help="minutes for the whole sweep (0 = no limit); stopped runs resume with --resume")
    given = list(sys.argv[1:] if argv is None else argv)
    args, rest = parser.parse_known_args(argv)
    try:
        env_names = [run_args.task_name(e.strip(), "--envs") for e in args.envs.split(",") if e.strip()]
        if not env_names:
            raise run_args.UsageError(f"--envs {args.envs!r} names no task; choose from Lift, Door")
    except run_args.UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    deadline = time.monotonic() + 60 * args.time_budget if args.time_budget else None
    run_dirs = []
    for env in env_names:
        run_dir = os.path.join(args.out, env.lower())
        run_dirs.append(run_dir)
        # A task's run that was started (its config.json is written first) is resumed, checkpointed or not.
        started = args.resume and os.path.exists(rundir.path(run_dir, rundir.CONFIG))
        state = rundir.resume_state(run_dir) if started else None
        if state and state.finished:
            continue
        flags = ["--resume", run_dir] if started else ["--env", env, "--algo", args.algos, "--out", run_dir]
        if deadline is not None:
            minutes_left = (deadline - time.monotonic()) / 60
            if minutes_left <= 0:
                return cli.STOPPED
            flags += ["--time-budget", str(minutes_left)]
        code = cli.main(flags + rest)
        if code in (cli.STOPPED, 128 + signal.SIGINT, 128 + signal.SIGTERM):  # the task said how to resume it alone
            again = " ".join(["python -m experiments.sweep", *(a for a in given if a != "--resume"), "--resume"])
            print(f"the sweep stopped in {env}; continue every task with {again}", file=sys.stderr)
        if code:
            return code
    if "--dry-run" in rest or not multihost.is_writer():  # nothing ran; a --distributed sweep: process 0 writes
        return 0
    ours, robosuite = report.collect(run_dirs)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(report.table_markdown(ours, robosuite or None, report.protocols(run_dirs), published.load()))
    figure = "curves.png" if set(args.algos.split(",")) <= set(BASELINES) else "ablation.png"
    report.plot_curves(run_dirs, os.path.join(args.out, figure))
    print(open(os.path.join(args.out, "table.md")).read())
    return 0


if __name__ == "__main__":
    sys.exit(main())
