"""Evaluate a run's exported policies in the backend asked for; robosuite's returns become table.md's column.

    python -m experiments.evaluate RUN_DIR [--backend robosuite|mjx|mujoco] [--episodes 10] [--workers N]
    python -m experiments.evaluate RUN_DIR/policies/dspear_seed0.policy [--backend mjx] [--episodes 10]

Only the policy files are read (RUN_DIR/policies, written at every checkpoint, so a stopped or killed run has its
latest): never the checkpoint, the replay or the training computation, so a run trained on either backend is evaluated
on either. Each policy plays ``--episodes`` deterministic episodes from the resets of its seed s,
``PRNGKey(10_000 s + e)`` (``dspear_jax.episodes.evaluation_keys``' offline rule, which ``experiments.render``
shares).

- ``robosuite``: robosuite itself on the host, the episodes spread over ``--workers`` processes (default: every
  core; ``dspear_jax.host_workers``, the training loop's mechanism), so a GPU machine's CPU cores evaluate a table
  while its GPU stays free. A run directory's returns go to RUN_DIR/robosuite_eval.csv (eval_episodes.csv's
  layout) and its report is rewritten with a "(robosuite)" column beside ours.
- ``mjx``: a policy's episodes as one jitted batch (minutes of compilation on a CPU, once per actor shape);
  ``mujoco``: the same scene in MuJoCo's C engine on the host (``envs.native``). On the engine a run trained on,
  the physics its config.json recorded; on the other, its ``--physics`` over that engine's defaults
  (``run_physics``); printed, nothing written.
"""
from __future__ import annotations

import argparse
import csv
import functools
import os
import sys

import jax
import numpy as np

from dspear_jax import compile_cache, episodes as episodes_lib, host_workers, policy as policy_lib
from envs.scene import PhysicsConfig
from experiments import report, resume, rundir
from experiments.logs import EPISODE_FIELDS
from experiments.tasks import make_env, native_factory  # the envs (tests stand the pendulum in for make_env)

BACKENDS = ("robosuite", "mjx", "mujoco")


def _keys(pi: policy_lib.Policy, episodes: int) -> jax.Array:
    """The policy's evaluation keys: ``episodes.evaluation_keys``' offline rule, from its seed."""
    return episodes_lib.evaluation_keys(int(pi.meta.get("seed", 0)), episodes)


def host_returns(policies: list[policy_lib.Policy], make: functools.partial, episodes: int,
                 workers: int) -> list[list[float]]:
    """Each policy's deterministic returns over ``episodes`` episodes on host envs made by ``make()``, played over
    ``workers`` processes (1: in this one; ``make`` picklable: the workers are spawned), every episode on whichever
    worker is free."""
    keys = [(i, k) for i, pi in enumerate(policies) for k in np.asarray(_keys(pi, episodes))]
    with host_workers.open_envs(make, [0], max(1, min(workers, len(keys)))) as envs:
        played = envs.banks[0].evaluate(policies, keys)
    return played.returns.reshape(len(policies), episodes).tolist()


@functools.lru_cache(maxsize=None)
def _batched_returns(env, apply):
    """jit of (params, keys[E]) -> returns[E]: ``episodes.play_batch`` of ``env`` (a JAX env) with ``apply``'s
    actions."""
    return jax.jit(lambda params, keys: episodes_lib.play_batch(env, lambda obs: apply(params, obs), keys).total)


def jax_returns(policies: list[policy_lib.Policy], env, episodes: int) -> list[list[float]]:
    """Each policy's deterministic returns over ``episodes`` episodes of the JAX env ``env``, all of one policy's
    episodes as one batch (one compilation per actor shape)."""
    return [np.asarray(_batched_returns(env, pi.apply)(pi.params, _keys(pi, episodes))).tolist()
            for pi in policies]


def returns(policies: list[policy_lib.Policy], task: str, backend: str, episodes: int, workers: int = 1,
            physics: PhysicsConfig | None = None) -> list[list[float]]:
    """Each policy's deterministic returns on ``task`` in ``backend`` ("robosuite", "mujoco": host envs over
    ``workers`` processes; "mjx": batched in JAX), the MJX scene's simulated with ``physics`` (None: the engine's
    defaults)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "mjx":
        return jax_returns(policies, make_env(task, backend, physics), episodes)
    make = (native_factory(task, physics) if backend == "mujoco" else functools.partial(make_env, task, backend))
    return host_returns(policies, make, episodes, workers)


def run_physics(config: dict, backend: str) -> PhysicsConfig | None:
    """The simulation a run's policies play with on ``backend``, from its config.json (``config``): on the engine it
    trained on, the physics it recorded (a later change of the defaults never changes its scene); on the other
    engine, its --physics over that engine's defaults (MJX's line search passes the gates at 8 trips, C MuJoCo's
    throws the cube there); None (the defaults) for robosuite, or a run of robosuite's."""
    if backend == "robosuite":
        return None
    trained_on = config.get("backend")
    if trained_on == backend and (recorded := resume.physics_recorded(config)) is not None:
        return recorded
    return PhysicsConfig.parse(config["args"].get("physics", "") if trained_on in ("mjx", "mujoco") else "",
                               engine=backend)


def _check_task(policies: list[policy_lib.Policy], source: str) -> str:
    tasks = {p.meta.get("task") for p in policies}
    if len(tasks) != 1 or None in tasks:
        raise ValueError(f"{source}: the policies name the tasks {sorted(map(str, tasks))}; one task per evaluation")
    return tasks.pop()


def main(argv=None) -> int:
    compile_cache.enable()
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                     prog="python -m experiments.evaluate")
    parser.add_argument("source", metavar="RUN_DIR_OR_POLICY_FILE")
    parser.add_argument("--backend", choices=BACKENDS, default="robosuite")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--workers", type=int, default=0,
                        help="processes for the robosuite episodes (0 = one per core, 1 = in this process)")
    a = parser.parse_args(argv)
    if a.episodes < 1 or a.workers < 0:
        print(f"error: --episodes must be >= 1 and --workers >= 0, got {a.episodes} and {a.workers}",
              file=sys.stderr)
        return 2
    is_run = not os.path.isfile(a.source)
    try:
        policies = rundir.read_policies(a.source) if is_run else [policy_lib.load(a.source)]
        task = _check_task(policies, a.source)
        physics = None
        if is_run and os.path.isfile(rundir.path(a.source, rundir.CONFIG)):
            physics = run_physics(rundir.read_config(a.source), a.backend)
        results = returns(policies, task, a.backend, a.episodes, a.workers or os.cpu_count() or 1, physics)
    except (ValueError, OSError, host_workers.WorkerError) as err:
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    rows = []
    for pi, played in zip(policies, results):
        label, seed = pi.meta.get("algorithm"), int(pi.meta.get("seed", 0))
        rows += [{"step": pi.meta.get("steps", 0), "algo": label, "seed": seed, "episode": e, "return": float(r)}
                 for e, r in enumerate(played)]
        print(f"{a.backend} {label} seed {seed}: mean return {np.mean(played):.2f} over {a.episodes} episodes: "
              f"{', '.join(f'{r:.2f}' for r in played)}")
    if is_run and a.backend == "robosuite":
        with open(rundir.path(a.source, rundir.ROBOSUITE_CSV), "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EPISODE_FIELDS)
            w.writeheader()
            w.writerows(rows)
        report.write_report(a.source)
        print(open(rundir.path(a.source, rundir.TABLE_MD)).read())
    return 0


if __name__ == "__main__":
    sys.exit(main())
