"""The fused chunk without its physics: the table program's learners, replay, evaluation lanes and batching
around a stand-in environment of the task's observation and action sizes whose step costs next to nothing.

    python -m benchmarks.chunk [--task Lift] [--algos dspear,sac,td3,ddpg] [--seeds 5] [--k 100]
                               [--capacities 250000,10000] [--eval-every 5000] [--warmup-chunks 2]
                               [--learning-chunks 0] [--hidden 256,256] [--batch 256] [--out FILE]

A table chunk on a GPU is its MJX env steps (``benchmarks.envs``), its updates (``benchmarks.update``) and
everything else the compiled chunk does: inserting each iteration's transitions into replays of ``capacity``
slots, the warm-up's ``lax.cond`` around the update, the evaluation lanes' bookkeeping, joining every
algorithm's environments into one batch. This times that remainder: each capacity's runner (``FusedRunner``,
the program's own, no step reports) runs ``--warmup-chunks`` warm-up chunks (no updates) and then
``--learning-chunks`` learning chunks; each chunk's wall-clock is reported, the first including compilation.
A remainder that grows with the capacity is work proportional to the replay (a copy of it) in every iteration.
Prints a table and writes JSON (default benchmarks/out/chunk.json).
"""
from __future__ import annotations

import argparse
import dataclasses
import pathlib
import time

import jax
import jax.numpy as jnp
from flax import struct

from benchmarks import common
from dspear_jax import algorithms, runner, train

HORIZON = 500


@struct.dataclass
class StandInState:
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    info: dict
    metrics: dict


@dataclasses.dataclass(frozen=True)
class StandInEnv:
    """The Env protocol at a task's sizes: the observation decays towards the action (padded), the reward is
    minus the action's energy, episodes end at the horizon (auto-reset). A few element-wise ops a step."""

    observation_size: int
    action_size: int
    horizon: int = HORIZON

    def reset(self, key: jax.Array) -> StandInState:
        k_obs, k_next = jax.random.split(key)
        obs = jax.random.normal(k_obs, (self.observation_size,))
        zero = jnp.float32(0)
        return StandInState(obs=obs, reward=zero, done=zero, truncated=zero,
                            info={"rng": k_next, "steps": jnp.int32(0), "final_obs": obs},
                            metrics={"diverged": zero})

    def step(self, state: StandInState, action: jax.Array) -> StandInState:
        pad = jnp.zeros(self.observation_size).at[:self.action_size].set(action)
        final_obs = 0.9 * state.obs + 0.1 * pad
        steps = state.info["steps"] + 1
        end = steps >= self.horizon
        fresh = self.reset(state.info["rng"])
        keep = lambda new, old: jnp.where(end, new, old)  # noqa: E731
        return StandInState(obs=keep(fresh.obs, final_obs), reward=-jnp.sum(action ** 2),
                            done=end.astype(jnp.float32), truncated=end.astype(jnp.float32),
                            info={"rng": keep(fresh.info["rng"], state.info["rng"]),
                                  "steps": jnp.where(end, 0, steps), "final_obs": final_obs},
                            metrics={"diverged": jnp.float32(0)})


def time_chunks(env, algos: list[str], seeds: int, k: int, capacity: int, eval_every: int, warmup_chunks: int,
                learning_chunks: int, hidden: tuple[int, ...], batch: int) -> list[float]:
    """Wall-clock seconds of each chunk of one runner, in order (the first compiles the chunk)."""
    n_chunks = warmup_chunks + learning_chunks
    configs = {a: dataclasses.replace(algorithms.get(a), hidden=hidden, replay=dataclasses.replace(
        algorithms.get(a).replay, batch_size=batch)) for a in algos}
    # One chunk more than timed, so the last timed chunk is not the run's last (which would drain the lanes).
    tc = train.TrainConfig(total_steps=(n_chunks + 1) * eval_every, warmup_steps=warmup_chunks * eval_every,
                           envs_per_seed=k, eval_every=eval_every, capacity=capacity)
    fused = runner.FusedRunner(configs, tc, env, range(seeds), step_reports=False)
    runs = jax.block_until_ready(fused.init())
    seconds = []
    for c in range(n_chunks):
        t0 = time.perf_counter()
        runs, _, _ = fused.chunk(runs, c * eval_every)
        jax.block_until_ready(runs)
        seconds.append(time.perf_counter() - t0)
    fused.close()
    return seconds


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.chunk", description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="Lift", choices=("Lift", "Door"), help="the sizes of this task's env")
    parser.add_argument("--algos", default="dspear,sac,td3,ddpg", help="comma-separated algorithm names")
    parser.add_argument("--seeds", type=int, default=5, help="runs per algorithm")
    parser.add_argument("--k", type=int, default=100, help="environments per seed")
    parser.add_argument("--capacities", default="250000,10000", help="comma-separated replay capacities")
    parser.add_argument("--eval-every", type=int, default=5000, help="environment steps per chunk")
    parser.add_argument("--warmup-chunks", type=int, default=2, help="timed chunks of warm-up (no updates)")
    parser.add_argument("--learning-chunks", type=int, default=0, help="timed chunks with updates after them")
    parser.add_argument("--hidden", default="256,256", help="hidden layer widths")
    parser.add_argument("--batch", type=int, default=256, help="batch size N")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("benchmarks/out/chunk.json"))
    args = parser.parse_args(argv)
    algos = args.algos.split(",")
    unknown = [a for a in algos if a not in algorithms.names()]
    if unknown:
        parser.error(f"unknown algorithms {unknown}; valid: {', '.join(algorithms.names())}")
    if args.warmup_chunks < 1 or args.learning_chunks < 0:
        parser.error("--warmup-chunks must be at least 1 and --learning-chunks at least 0")
    from envs import make  # the task's own sizes, read from its native env (no MJX tracing)

    task_env = make(args.task, backend="mujoco")
    env = StandInEnv(task_env.observation_size, task_env.action_size, task_env.horizon)
    hidden = tuple(int(h) for h in args.hidden.split(","))
    device = jax.devices()[0]
    print(f"device {device.platform}: {device.device_kind}, jax {jax.__version__}")
    print(f"{args.task} sizes, {','.join(algos)} x {args.seeds} seeds, K={args.k}, {args.eval_every} steps a chunk "
          f"({args.eval_every // args.k} iterations)")
    print(f"{'capacity':>10}  {'chunk':>5}  {'kind':<9}{'s':>9}{'ms/iteration':>14}")
    rows = []
    for capacity in (int(c) for c in args.capacities.split(",")):
        seconds = time_chunks(env, algos, args.seeds, args.k, capacity, args.eval_every, args.warmup_chunks,
                              args.learning_chunks, hidden, args.batch)
        for c, s in enumerate(seconds):
            kind = "warm-up" if c < args.warmup_chunks else "learning"
            per_iteration = 1e3 * s / (args.eval_every // args.k)
            print(f"{capacity:>10}  {c:>5}  {kind:<9}{s:>9.2f}{per_iteration:>14.2f}"
                  f"{'  (with compilation)' if c == 0 else ''}", flush=True)
            rows.append(dict(capacity=capacity, chunk=c, kind=kind, compiles=c == 0, seconds=round(s, 3),
                             ms_per_iteration=round(per_iteration, 3)))
    common.write_report(args.out, args, rows)
    return rows


if __name__ == "__main__":
    main()
