"""How often the MJX physics diverges under the training computation's own warm-up, per matmul precision.

    python -m benchmarks.divergence [--task Lift] [--seeds 0,1,2,3,4] [--envs-per-seed 100] [--steps 100]
                                    [--precisions highest,default] [--physics OVERRIDES] [--out FILE]

For each precision (``PhysicsConfig.matmul_precision``) it steps every seed's K training environments exactly as
the table program's first chunks do (the run's keys, its resets, its uniform-random warm-up actions:
``dspear_jax.train``'s own ``init``/``choose_action``/``record``, so the states are the training computation's),
all seeds as one batch, and reports: diverged env steps (the env's ``metrics["diverged"]``, after which it restarts),
the first one (seed, env, step), and the largest |qvel| and |observation| of the sound steps. The largest speed a
sound Lift state reaches under these actions is about 1 m/s; a diverged one is flagged above ``max_speed``.

On a GPU "default" lets XLA round matmul inputs to TF32; on a CPU both precisions are float32 and agree.
Prints a table and writes JSON (default benchmarks/out/divergence.json).
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import physics, write_report
from dspear_jax import algorithms, train


def warmup_functions(env, seeds, envs_per_seed: int, steps: int):
    """(init(), step(runs, step) -> (runs, diverged [seeds, K], max |qvel| [seeds, K], max |obs| [seeds, K]))."""
    # One chunk of warm-up long enough for ``steps`` iterations and a first batch; seeds' keys as the runner's.
    iterations = max(steps, -(-256 // envs_per_seed))
    chunk = envs_per_seed * iterations
    tc = train.TrainConfig(total_steps=2 * chunk, warmup_steps=chunk, envs_per_seed=envs_per_seed, eval_every=chunk,
                           eval_episodes=1, capacity=chunk)
    trainer = train.make_train(algorithms.get("sac"), tc, env)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds))

    def init():
        return jax.vmap(trainer.init)(keys)

    def step(runs, step):
        def one(run):
            run, action = trainer.choose_action(run, run.env_state.obs, step)
            stepped = jax.vmap(env.step)(run.env_state, action)
            run, _ = trainer.record(run, action, stepped, step)
            qvel = jnp.max(jnp.abs(stepped.pipeline_state.qvel), axis=-1)
            obs = jnp.max(jnp.abs(stepped.info["final_obs"]), axis=-1)
            return run.replace(env_state=stepped), (stepped.metrics["diverged"], qvel, obs)

        return jax.vmap(one)(runs)

    return jax.jit(init), jax.jit(step, donate_argnums=0)


def measure(task: str, physics_overrides: str, precision: str, seeds, envs_per_seed: int, steps: int) -> dict:
    import envs

    config = dataclasses.replace(physics(physics_overrides), matmul_precision=precision)
    env = envs.make(task, backend="mjx", physics=config)
    init, step = warmup_functions(env, seeds, envs_per_seed, steps)
    t0 = time.perf_counter()
    runs = init()
    diverged, qvel, obs = [], [], []
    for i in range(steps):
        runs, (d, q, o) = step(runs, jnp.int32(i * envs_per_seed))
        d, q, o = jax.device_get((d, q, o))
        diverged.append(d), qvel.append(q), obs.append(o)
    seconds = time.perf_counter() - t0
    diverged, qvel, obs = (np.stack(x) for x in (diverged, qvel, obs))  # [steps, seeds, K]
    sound = diverged == 0
    hits = np.argwhere(diverged > 0)
    first = None if not len(hits) else {"step": int(hits[0][0]), "seed": int(seeds[hits[0][1]]),
                                        "env": int(hits[0][2])}
    return {"precision": precision, "diverged_steps": int(diverged.sum()),
            "diverged_per_seed": {int(s): int(diverged[:, i].sum()) for i, s in enumerate(seeds)},
            "first_diverged": first, "max_sound_qvel": float(np.max(qvel, where=sound, initial=0.0)),
            "max_sound_obs": float(np.max(obs, where=sound, initial=0.0)), "seconds": round(seconds, 1),
            "env_steps": int(diverged.size)}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.divergence",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="Lift", choices=["Lift", "Door"])
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--envs-per-seed", type=int, default=100)
    parser.add_argument("--steps", type=int, default=100, help="control steps of each env (the warm-up is 50 at K=100)")
    parser.add_argument("--precisions", default="highest,default")
    parser.add_argument("--physics", default="", help="PhysicsConfig overrides, e.g. 'iterations=5,ls_iterations=8'")
    parser.add_argument("--out", default="benchmarks/out/divergence.json")
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    results = []
    print(f"{'precision':>10} {'diverged':>9} {'of steps':>9} {'first (step, seed, env)':>24} {'max|qvel|':>10} "
          f"{'max|obs|':>9} {'s':>6}", flush=True)
    for precision in args.precisions.split(","):
        r = measure(args.task, args.physics, precision, seeds, args.envs_per_seed, args.steps)
        first = r["first_diverged"]
        where = "-" if first is None else f"({first['step']}, {first['seed']}, {first['env']})"
        print(f"{precision:>10} {r['diverged_steps']:>9} {r['env_steps']:>9} {where:>24} {r['max_sound_qvel']:>10.3g} "
              f"{r['max_sound_obs']:>9.3g} {r['seconds']:>6}", flush=True)
        results.append(r)
    write_report(args.out, args, results)


if __name__ == "__main__":
    main()
