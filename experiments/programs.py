"""The results folder's programs as named command lines, so that a GPU call names a program and never spells flags.

    python -m experiments.programs list                  # the names
    python -m experiments.programs argv table/lift       # the experiments.sweep flags of one (--smoke: its smoke)
    python -m experiments.programs check [NAME ...]      # validate every flag of each (and of its smoke); exit 2 if bad

A program is one task's runs for one results folder (``experiments/results/<name>``): the algorithms side by side,
5 seeds, the paper's 250,000 steps and evaluation protocol, on MJX with ``ENVS_PER_SEED`` environments per seed
(docs/results.md says why that K). Its smoke is the same program, same shapes (the replay capacity is fixed, not
derived from the steps), for two chunks only: it compiles exactly what the full run compiles, so on a machine with
a persistent compilation cache the full run then starts without compiling, and a program that fails, fails in
the smoke within minutes.
"""
from __future__ import annotations

import sys

import tyro

from experiments import run_args

ENVS_PER_SEED = 100
STEPS = 250_000
EVAL_EVERY = 5_000
BASELINES = "dspear,sac,td3,ddpg"
ABLATIONS = "dspear,no-dual-stream,no-low-actor,no-high-critic,fixed-anchor,mse,global"

# Flags shared by every program: the paper's protocol on MJX, checkpoints every 10 chunks (each holds every
# run's replay, ~2 GB for a table).
COMMON = ("--backend", "mjx", "--seeds", "5", "--steps", str(STEPS), "--capacity", str(STEPS),
          "--eval-every", str(EVAL_EVERY), "--eval-episodes", "10", "--envs-per-seed", str(ENVS_PER_SEED),
          "--checkpoint-every", "10", "--no-progress")

# A few minutes on any CPU (robosuite itself, small networks): proves a machine's install and the GPU script's
# whole path (smoke, start, stop by the budget, resume, outputs) without a GPU. Not a result.
CHECK = ("--backend", "robosuite", "--seeds", "1", "--steps", "1800", "--capacity", "1800", "--warmup", "300",
         "--eval-every", "600", "--eval-episodes", "1", "--hidden", "32,32", "--batch-size", "32", "--no-progress")

# The K question on a CPU (does K = 100 learn like K = 1?): D-SPEAR and SAC, 50,000 steps, on the native C-MuJoCo
# backend (envs.native), which holds 100 envs per seed where robosuite cannot, 5 seeds; and K = 1 in robosuite
# itself, 3 seeds, the anchor that says whether the native scene learns like robosuite's task.
def cpu_k(backend: str, k: int, seeds: int) -> tuple[str, ...]:
    return ("--backend", backend, "--seeds", str(seeds), "--steps", "50000", "--capacity", "50000",
            "--eval-every", "5000", "--eval-episodes", "10", "--envs-per-seed", str(k), "--no-progress")


# The K question on MJX, the programs' own simulator (a GPU's): D-SPEAR and SAC, 3 seeds, 50,000 steps, at K = 10
# and K = 100. If K = 100 is more than 25% below K = 10 at 50,000 steps, or D-SPEAR's lead over SAC changes sign,
# the table programs move to K = 10 (docs/results.md).
def mjx_k(k: int) -> tuple[str, ...]:
    return ("--backend", "mjx", "--seeds", "3", "--steps", "50000", "--capacity", "50000", "--eval-every", "5000",
            "--eval-episodes", "10", "--envs-per-seed", str(k), "--checkpoint-every", "10", "--no-progress")


PROGRAMS: dict[str, tuple[str, str, tuple[str, ...]]] = {  # name -> (task, algorithms, training flags)
    "table/lift": ("Lift", BASELINES, COMMON),
    "table/door": ("Door", BASELINES, COMMON),
    "ablation/lift": ("Lift", ABLATIONS, COMMON),
    "ablation/door": ("Door", ABLATIONS, COMMON),
    "check/lift": ("Lift", "dspear,sac", CHECK),
    **{f"envs_per_seed/mujoco_k{k}": ("Lift", "dspear,sac", cpu_k("mujoco", k, 5)) for k in (1, 100)},
    "envs_per_seed/robosuite_k1": ("Lift", "dspear,sac", cpu_k("robosuite", 1, 3)),
    **{f"envs_per_seed/mjx_k{k}": ("Lift", "dspear,sac", mjx_k(k)) for k in (10, 100)},
    # One algorithm of a table or an ablation, a quarter of its envs: a task's whole table takes ~40 minutes of an
    # H100 at the default physics (benchmarks/NOTES.md §34), more than a lease holds; each algorithm's program fits
    # one, and experiments.paper joins a study's run folders of one task into its table as if one program made them.
    **{f"{study}/{task.lower()}-{algo}": (task, algo, COMMON)
       for study, algos in (("table", BASELINES), ("ablation", ABLATIONS)) for task in ("Lift", "Door")
       for algo in algos.split(",")},
}


def _training_flags(flags: tuple[str, ...], smoke: bool) -> list[str]:
    flags = list(flags)
    if smoke:  # two chunks
        flags[flags.index("--steps") + 1] = str(2 * int(flags[flags.index("--eval-every") + 1]))
    return flags


def _lookup(name: str) -> tuple[str, str, tuple[str, ...]]:
    if name not in PROGRAMS:
        raise run_args.UsageError(f"unknown program {name!r}; choose from: {', '.join(PROGRAMS)}")
    return PROGRAMS[name]


def argv(name: str, smoke: bool = False) -> list[str]:
    """The ``experiments.sweep`` flags of program ``name`` (without --out, --time-budget, --resume)."""
    task, algos, flags = _lookup(name)
    return ["--envs", task, "--algos", algos, *_training_flags(flags, smoke)]


def check(name: str) -> None:
    """Validate every training flag of ``name`` and of its smoke, exactly as the CLI would (no program is built)."""
    task, algos, flags = _lookup(name)
    for smoke in (False, True):
        args = tyro.cli(run_args.RunArgs, args=["--env", task, "--algo", algos, *_training_flags(flags, smoke)])
        args.validate()


def main(argv_: list[str] | None = None) -> int:
    argv_ = sys.argv[1:] if argv_ is None else argv_
    verb, names = (argv_[0], argv_[1:]) if argv_ else ("list", [])
    try:
        if verb == "list":
            print("\n".join(PROGRAMS))
        elif verb == "argv" and len([n for n in names if n != "--smoke"]) == 1:
            print(" ".join(argv([n for n in names if n != "--smoke"][0], smoke="--smoke" in names)))
        elif verb == "check":
            for name in names or PROGRAMS:
                check(name)
                print(f"{name}: flags ok")
        else:
            raise run_args.UsageError(
                "usage: python -m experiments.programs list | argv NAME [--smoke] | check [NAME ...]")
    except run_args.UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
