"""End-to-end training throughput: seed-env-steps per second, environment steps and updates included.

    python -m benchmarks.train [--envs Lift,Door] [--runs 1,5,20,40] [--k 1,8,64] [--algo dspear] [--steps 512]
    python -m benchmarks.train --backend robosuite --envs Lift --runs 1 --k 1 --steps 300   # the CPU path

For every (task, runs vmapped, K envs per run) it builds the real training computation (``dspear_jax.train``) on the
MJX task, fills the replay past warm-up, compiles one ``train_steps`` block of ``--steps`` environment steps per
run (each step followed by its update: UTD 1; the evaluation lanes, ``lanes.EvalLanes``, step with them as in
a real run), then times ``--repeats`` such blocks. Rate = runs × steps / seconds.
Prints a table and writes JSON (``--out``).
"""
from __future__ import annotations

import argparse
import functools
import time

import jax
import jax.numpy as jnp

from benchmarks import common
from dspear_jax import algorithms, group, runner, train


def ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


class HostJob:
    """The CLI's CPU path (``HostSteppedRunner``) on robosuite, warmed up and ready to time: ``runs`` runs of ``k``
    envs, in this process (``workers`` 0) or over that many worker processes, the replay filled past warm-up and
    the update compiled (``compile_s``), ``capacity`` replay slots per run (the main job's: 250,000).
    ``block()`` times ``steps`` env steps per run with learning, ``evaluate()`` one evaluation of
    ``eval_episodes`` deterministic episodes per run; ``close()`` ends its envs and workers."""

    def __init__(self, name: str, algo: str, runs: int, k: int, steps: int, act_ahead: bool, workers: int = 0,
                 eval_episodes: int = 1, capacity: int = 250_000):
        import envs

        config = algorithms.get(algo)
        warmup = max(config.replay.batch_size, k)
        self.block_steps = max(steps // k, 1) * k
        tc = train.TrainConfig(total_steps=self.block_steps * 1000, warmup_steps=warmup, envs_per_seed=k,
                               eval_every=self.block_steps, eval_episodes=eval_episodes, capacity=capacity)
        self.runner = runner.HostSteppedRunner({algo: config}, tc,
                                               functools.partial(envs.make, name, backend="robosuite"),
                                               seeds=range(runs), act_ahead=act_ahead, workers=workers)
        try:
            self.host, self.algo = self.runner.host, algo
            self.state = self.runner.init()[algo]  # opens the envs (and starts the workers)
            self.state, _, _ = self.host.train_steps(algo, self.state, 0, -(-warmup // k) * k)
            t0 = time.perf_counter()
            self.state, _, _ = self.host.train_steps(algo, self.state, warmup, k)  # compiles the update branch
            self.compile_s = time.perf_counter() - t0
        except BaseException:
            self.close()
            raise
        self.warmup = warmup

    def block(self) -> float:
        t0 = time.perf_counter()
        self.state, _, _ = self.host.train_steps(self.algo, self.state, self.warmup, self.block_steps)
        return time.perf_counter() - t0

    def evaluate(self) -> float:
        t0 = time.perf_counter()
        self.host.evaluate(self.algo, self.state, 0)
        return time.perf_counter() - t0

    def close(self) -> None:
        self.runner.close()


def measure_host(name: str, algo: str, runs: int, k: int, steps: int, repeats: int, act_ahead: bool,
                 workers: int = 0) -> dict:
    """The same measurement for robosuite stepped on the host around the jitted learner (the CPU path: the CLI's
    ``HostSteppedRunner``), its envs in this process (``workers`` 0) or over that many worker processes. The
    replay holds the steps the measurement takes (as the peers' buffers do)."""
    block = max(steps // k, 1) * k
    job = HostJob(name, algo, runs, k, steps, act_ahead, workers, capacity=block * (repeats + 3))
    try:
        seconds = sum(job.block() for _ in range(repeats)) / repeats
    finally:
        job.close()
    return {"runs": runs, "k": k, "workers": workers, "steps_per_block": job.block_steps, "block_s": seconds,
            "compile_s": job.compile_s, "seed_env_steps_per_s": runs * job.block_steps / seconds}


def measure(env, algo: str, runs: int, k: int, steps: int, repeats: int) -> dict:
    config = algorithms.get(algo)
    warmup = max(config.replay.batch_size, k)
    block = max(steps // k, 1) * k
    tc = train.TrainConfig(total_steps=block * (repeats + 2), warmup_steps=warmup, envs_per_seed=k,
                           eval_every=block, eval_episodes=1)
    trainer = train.make_train(config, tc, env)
    run_state = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.PRNGKey(0), runs))
    runs = group.Group({algo: trainer})  # the runs of one algorithm, their envs as one batch
    fill = jax.jit(lambda r, s: runs.train_steps({algo: r}, s, -(-warmup // k) * k)[0][algo])
    run_state = jax.block_until_ready(fill(run_state, jnp.int32(0)))
    step = jax.jit(lambda r, s: tuple(d[algo] for d in runs.train_steps({algo: r}, s, block)), donate_argnums=0)
    t0 = time.perf_counter()
    run_state, metrics, _ = jax.block_until_ready(step(run_state, jnp.int32(tc.warmup_steps)))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(repeats):
        run_state, metrics, _ = step(run_state, jnp.int32(tc.warmup_steps))
    jax.block_until_ready(metrics)
    seconds = (time.perf_counter() - t0) / repeats
    return {"runs": runs, "k": k, "steps_per_block": block, "block_s": seconds, "compile_s": compile_s,
            "seed_env_steps_per_s": runs * block / seconds}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.train",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="Lift,Door")
    parser.add_argument("--runs", default="1,5,20,40")
    parser.add_argument("--k", default="1,8,64")
    parser.add_argument("--algo", default="dspear")
    parser.add_argument("--backend", choices=("mjx", "robosuite"), default="mjx",
                        help="mjx: the fused computation; robosuite: host-stepped robosuite (the CPU path)")
    parser.add_argument("--act-ahead", action="store_true", help="robosuite backend: overlap update and env step")
    parser.add_argument("--steps", type=int, default=512, help="environment steps per run per timed block")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", default="benchmarks/out/train.json")
    args = parser.parse_args(argv)

    import envs

    device = jax.devices()[0]
    results = []
    print(f"{args.algo} training throughput, {args.backend}, on {device.platform}:{device.device_kind}")
    print(f"{'env':6s} {'runs':>5s} {'K':>4s} {'block s':>9s} {'compile s':>10s} {'seed-env-steps/s':>17s}")
    for name in args.envs.split(","):
        env = envs.make(name, backend="mjx") if args.backend == "mjx" else None
        for runs in ints(args.runs):
            for k in ints(args.k):
                r = {"env": name, "backend": args.backend, "act_ahead": args.act_ahead,
                     **(measure(env, args.algo, runs, k, args.steps, args.repeats) if env is not None
                        else measure_host(name, args.algo, runs, k, args.steps, args.repeats, args.act_ahead))}
                results.append(r)
                print(f"{name:6s} {runs:5d} {k:4d} {r['block_s']:9.3f} {r['compile_s']:10.1f} "
                      f"{r['seed_env_steps_per_s']:17.1f}", flush=True)
    common.write_report(args.out, args, results)


if __name__ == "__main__":
    main()
