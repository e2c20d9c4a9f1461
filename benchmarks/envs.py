"""Environment throughput: MJX (jitted, vmapped) on the present JAX device vs robosuite on the host.

    python -m benchmarks.envs [--envs 1,64,512,4096,4x5x200] [--tasks Lift,Door] [--steps 20] [--rounds 3]
                              [--robosuite-steps 200] [--no-mjx] [--no-robosuite]
                              [--physics "iterations=5,ls_iterations=8;..."] [--out FILE]

MJX: ``jit(vmap(step))`` over N envs (``jit(step)`` for one) with fresh uniform random actions each step,
timed after a compile-and-warm-up call; reports control steps per second summed over the N envs and the wall (and
process CPU) time of one batched control step. A batch written ``AxBxC`` is stepped as the table program steps its
envs, ``vmap`` nested once per axis (algorithms, runs, each run's training and evaluation envs: 4x5x200 is a
table's 4,000), to compare with one flat ``vmap`` of as many. The ``--physics`` variants of one task and batch size
are all compiled first, then timed in ``--rounds`` alternated rounds (A B, B A, A B, ...) after one dropped
warm-up round; each row gives the median round. Timed once each, whichever variant a process timed first ran
slower (on an H200, by 40–65 ms a step at 4,096 envs, whichever variant it was), so a single pass measures the
order, not the variant. robosuite: one env in a host loop, both robosuite's own ``env.step`` and the
``envs.robosuite_env`` wrapper (which adds flattening and reward terms). Prints a table and
writes JSON (default benchmarks/out/envs.json). ``--physics`` lists ``envs.scene.PhysicsConfig`` variants
(semicolon-separated overrides, "" = default; ``benchmarks.physics_parity`` checks the same variants
against robosuite); each MJX row names its variant and the ``XLA_FLAGS`` it ran under. Run it with ``-m`` from
the repository root: as a script, this file's own name would shadow the ``envs`` package.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import time

import jax
import numpy as np


class Timer:
    """Wall and process CPU time of a block. On a shared machine the CPU time is the steadier cost."""

    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.wall, time.process_time() - self.cpu

    def rates(self, steps: int, n_envs: int) -> dict:
        return dict(ms_per_step=1e3 * self.wall / steps, cpu_ms_per_step=1e3 * self.cpu / steps,
                    env_steps_per_s=n_envs * steps / self.wall)


def batch_shape(spec: str) -> tuple[int, ...]:
    """``"4096"`` -> (4096,), ``"4x5x200"`` -> (4, 5, 200) (nested vmaps), ``"1"`` -> () (one env, unbatched)."""
    shape = tuple(int(n) for n in spec.split("x"))
    if not shape or min(shape) < 1:
        raise ValueError(f"--envs: {spec!r} is not a batch size or AxB... shape of positive sizes")
    return () if shape == (1,) else shape


def prepare_mjx(task: str, batch: tuple[int, ...], variant: str = ""):
    """A compiled step of ``task``'s MJX env over ``batch`` (one nested vmap per axis; () for one env) with random
    actions, its warmed-up states and compile seconds."""
    from benchmarks.common import physics
    from envs import make

    env = make(task, backend="mjx", physics=physics(variant))
    # One env is stepped unbatched: the latency a single env has (on a CPU, XLA runs MJX's vmapped while
    # loops and scatters of a batch of one hundreds of times slower than the unbatched step).
    reset, env_step = env.reset, env.step
    for _ in batch:
        reset, env_step = jax.vmap(reset), jax.vmap(env_step)
    n_envs = int(np.prod(batch, dtype=int))
    keys = jax.random.split(jax.random.PRNGKey(0), n_envs).reshape(batch + (-1,))
    states = jax.jit(reset)(keys)

    @jax.jit
    def step(states, key):
        return env_step(states, jax.random.uniform(key, batch + (env.action_size,), minval=-1.0, maxval=1.0))

    start = time.perf_counter()
    states = jax.block_until_ready(step(states, jax.random.PRNGKey(1)))  # compile + one step
    return step, states, time.perf_counter() - start


def alternated_rounds(runners: dict, rounds: int) -> dict:
    """``{name: [result per round]}`` of calling each ``runners[name]()`` once a round, the order reversed every
    other round (A B, B A, ...), so that no variant always goes first."""
    results = {name: [] for name in runners}
    for r in range(rounds):
        for name in (list(runners) if r % 2 == 0 else list(runners)[::-1]):
            results[name].append(runners[name]())
    return results


def bench_mjx(task: str, batch: tuple[int, ...], steps: int, variants: list[str], rounds: int) -> list[dict]:
    """One row per variant: the median of ``rounds`` alternated timings of ``steps`` batched control steps."""
    step_fns, states, compile_s = {}, {}, {}
    for variant in variants:
        step_fns[variant], states[variant], compile_s[variant] = prepare_mjx(task, batch, variant)
    n_envs = int(np.prod(batch, dtype=int))
    keys = {variant: jax.random.PRNGKey(2) for variant in variants}

    def runner(variant: str):
        def run() -> Timer:  # each round continues the variant's episodes from where the last left them
            keys[variant], key = jax.random.split(keys[variant])
            with Timer() as timer:
                for k in jax.random.split(key, steps):
                    states[variant] = step_fns[variant](states[variant], k)
                jax.block_until_ready(states[variant])
            return timer
        return run

    # One more round than counted: the first, right after the compiles, warms the device up and is dropped.
    timings = {variant: rounds_[1:] for variant, rounds_ in
               alternated_rounds({variant: runner(variant) for variant in variants}, rounds + 1).items()}
    rows = []
    for variant in variants:
        by_wall = sorted(timings[variant], key=lambda t: t.wall)
        rows.append(dict(task=task, backend="mjx", physics=variant or "default",
                         xla_flags=os.environ.get("XLA_FLAGS", ""), n_envs=n_envs,
                         batch_shape=list(batch) or [1], steps=steps, rounds=rounds,
                         compile_s=round(compile_s[variant], 2),
                         round_ms_per_step=[round(1e3 * t.wall / steps, 3) for t in timings[variant]],
                         **by_wall[len(by_wall) // 2].rates(steps, n_envs)))
    return rows


def bench_robosuite(task: str, steps: int) -> list[dict]:
    from envs.robosuite_env import RobosuiteEnv

    env = RobosuiteEnv(task)
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (steps, env.action_size))
    env.reset(jax.random.PRNGKey(0))
    with Timer() as raw:
        for action in actions:
            env.raw.step(action)
    state = env.reset(jax.random.PRNGKey(0))
    with Timer() as wrapped:
        for action in actions:
            state = env.step(state, action)
    return [dict(task=task, backend="robosuite (raw env.step)", n_envs=1, steps=steps, **raw.rates(steps, 1)),
            dict(task=task, backend="robosuite (RobosuiteEnv)", n_envs=1, steps=steps, **wrapped.rates(steps, 1))]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.envs", description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", default="1,64,512,4096",
                        help="comma-separated MJX batch sizes, each N or a nested shape AxBx...")
    parser.add_argument("--tasks", default="Lift,Door", help="comma-separated tasks")
    parser.add_argument("--steps", type=int, default=20, help="timed MJX control steps per batch size and round")
    parser.add_argument("--rounds", type=int, default=3, help="alternated timing rounds of the variants (median)")
    parser.add_argument("--robosuite-steps", type=int, default=200, help="timed robosuite control steps")
    parser.add_argument("--no-mjx", action="store_true", help="skip the MJX measurements")
    parser.add_argument("--no-robosuite", action="store_true", help="skip the robosuite measurements")
    parser.add_argument("--physics", default="", help="semicolon-separated PhysicsConfig variants ('' = default)")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("benchmarks/out/envs.json"))
    args = parser.parse_args(argv)
    from benchmarks.common import physics

    variants = args.physics.split(";")
    for variant in variants:
        physics(variant)  # a bad variant fails before any compile
    tasks = args.tasks.split(",")
    for task in tasks:
        if task not in ("Lift", "Door"):
            parser.error(f"unknown task {task!r}; valid: Lift, Door")
    try:
        batches = [batch_shape(spec) for spec in args.envs.split(",")]
    except ValueError as err:
        parser.error(str(err))
    if args.rounds < 1 or args.steps < 1:
        parser.error("--rounds and --steps must be at least 1")

    device = jax.devices()[0]
    print(f"device {device.platform}: {device.device_kind}, jax {jax.__version__}")
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
    print(f"{'task':<6}{'backend':<28}{'physics':<34}{'envs':>9}{'ms/step':>10}{'cpu ms/step':>13}{'env-steps/s':>13}"
          f"{'compile s':>11}")
    results = []

    def record(row: dict) -> None:  # print each measurement as soon as it exists
        envs = "x".join(map(str, row.get("batch_shape", [row["n_envs"]])))
        print(f"{row['task']:<6}{row['backend']:<28}{row.get('physics', ''):<34}{envs:>9}{row['ms_per_step']:>10.2f}"
              f"{row['cpu_ms_per_step']:>13.2f}{row['env_steps_per_s']:>13.1f}"
              f"{row.get('compile_s', float('nan')):>11.1f}", flush=True)
        results.append(row)

    for task in tasks:
        for row in [] if args.no_robosuite else bench_robosuite(task, args.robosuite_steps):
            record(row)
        for batch in [] if args.no_mjx else batches:
            for row in bench_mjx(task, batch, args.steps, variants, args.rounds):
                record(row)
    report = dict(device=f"{device.platform}: {device.device_kind}", host=platform.node(),
                  cpu_count=os.cpu_count(), jax=jax.__version__, results=results)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out}")
    return report


if __name__ == "__main__":
    main()
