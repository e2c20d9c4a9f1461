"""Replay speed: one update step's sample + set_priorities, ours (both modes) beside flashbax and cpprb.

    python -m benchmarks.replay [--capacity 262144] [--batch 256] [--steps 200] [--out benchmarks/out/replay.json]

Every JAX variant is timed the way the training computation runs it: a jitted ``lax.scan`` of ``--steps`` iterations of
(sample, write back random |δ| for the sampled critic slots), state donated, compile excluded, best of ``--repeats``.
cpprb (C++, host) is timed per call in a Python loop. Transitions are Lift-shaped (obs 53, action 4). flashbax and
cpprb are optional (``pip install -e .[bench]``); a missing one is reported and skipped.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from dspear_jax import replay
from dspear_jax.transition import Transition

OBS, ACT = 53, 4


def transitions(k: int, key) -> Transition:
    k1, k2, k3 = jax.random.split(key, 3)
    return Transition(obs=jax.random.normal(k1, (k, OBS)), action=jax.random.uniform(k2, (k, ACT), minval=-1),
                      reward=jax.random.uniform(k3, (k,)), next_obs=jax.random.normal(k1, (k, OBS)),
                      terminal=jnp.zeros((k,)), truncated=jnp.zeros((k,)))


def time_scan(step, state, steps, repeats):
    """(seconds per step, final state) of a jitted, donated scan of ``step(state, key) -> (state, live)``.

    ``live`` (a scalar computed from the sample) is accumulated in the carry so XLA cannot drop the sampling.
    """
    def body(carry, key):
        s, acc = carry
        s, live = step(s, key)
        return (s, acc + live), None

    run = jax.jit(lambda s, keys: jax.lax.scan(body, (s, jnp.float32(0)), keys)[0], donate_argnums=0)
    keys = jax.random.split(jax.random.key(1), steps)
    state, _ = jax.block_until_ready(run(state, keys))  # compile + warm
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, _ = jax.block_until_ready(run(state, keys))
        best = min(best, (time.perf_counter() - t0) / steps)
    return best, state


def ours(cfg: replay.ReplayConfig, steps: int, repeats: int) -> dict:
    state = replay.init(cfg, jax.tree_util.tree_map(lambda x: x[0], transitions(1, jax.random.key(0))))
    fill = jax.jit(replay.add)
    for i in range(cfg.capacity // 4096):
        state = fill(state, transitions(4096, jax.random.key(i)))
    state = jax.jit(replay.set_priorities)(state, jnp.arange(cfg.capacity),
                                            jax.random.exponential(jax.random.key(2), (cfg.capacity,)))

    def sample_only(s, k):
        out = replay.sample(s, k)
        return s, out.critic.obs.sum() + out.actor.obs.sum()

    def step(s, k):
        out = replay.sample(s, k)
        td = jnp.abs(out.critic.reward - out.actor.reward)  # depends on both gathered batches
        return replay.set_priorities(s, out.critic_idx, td), out.critic.obs.sum() + out.actor.obs.sum()

    total, state = time_scan(step, state, steps, repeats)
    sample, _ = time_scan(sample_only, state, steps, repeats)
    return {"sample_ms": sample * 1e3, "set_priorities_ms": max(total - sample, 0.0) * 1e3, "total_ms": total * 1e3}


def flashbax_prioritised(capacity: int, batch: int, steps: int, repeats: int) -> dict:
    import flashbax as fbx

    add_batch = 4096
    buf = fbx.make_prioritised_flat_buffer(max_length=capacity, min_length=batch, sample_batch_size=batch,
                                           add_batch_size=add_batch, priority_exponent=1.0)
    state = buf.init(jax.tree_util.tree_map(lambda x: x[0], transitions(1, jax.random.key(0))))
    add = jax.jit(buf.add, donate_argnums=0)
    for i in range(capacity // add_batch):
        state = add(state, transitions(add_batch, jax.random.key(i)))

    def sample_only(s, k):
        out = buf.sample(s, k)
        return s, out.experience.first.obs.sum()

    def step(s, k):
        out = buf.sample(s, k)
        td = jnp.abs(out.experience.first.reward) + 1e-3
        return buf.set_priorities(s, out.indices, td), out.experience.first.obs.sum()

    total, state = time_scan(step, state, steps, repeats)
    sample, _ = time_scan(sample_only, state, steps, repeats)
    return {"sample_ms": sample * 1e3, "set_priorities_ms": max(total - sample, 0.0) * 1e3, "total_ms": total * 1e3}


def cpprb_prioritised(capacity: int, batch: int, steps: int, repeats: int) -> dict:
    import cpprb

    rb = cpprb.PrioritizedReplayBuffer(capacity, {"obs": {"shape": OBS}, "act": {"shape": ACT}, "rew": {},
                                                  "next_obs": {"shape": OBS}, "done": {}}, alpha=1.0)
    rng = np.random.default_rng(0)
    for _ in range(capacity // 4096):
        rb.add(obs=rng.normal(size=(4096, OBS)), act=rng.uniform(-1, 1, (4096, ACT)), rew=rng.uniform(size=4096),
               next_obs=rng.normal(size=(4096, OBS)), done=np.zeros(4096))
    best_sample = best_update = np.inf
    for _ in range(repeats):
        t_sample = t_update = 0.0
        for _ in range(steps):
            t0 = time.perf_counter()
            out = rb.sample(batch, beta=0.4)
            t1 = time.perf_counter()
            rb.update_priorities(out["indexes"], np.abs(out["rew"][:, 0]) + 1e-3)
            t_update += time.perf_counter() - t1
            t_sample += t1 - t0
        best_sample, best_update = min(best_sample, t_sample / steps), min(best_update, t_update / steps)
    return {"sample_ms": best_sample * 1e3, "set_priorities_ms": best_update * 1e3,
            "total_ms": (best_sample + best_update) * 1e3}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.replay",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--capacity", type=int, default=2**18)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="benchmarks/out/replay.json")
    args = parser.parse_args(argv)

    base = replay.ReplayConfig(capacity=args.capacity, batch_size=args.batch)
    variants = {
        "ours: D-SPEAR dual-stream, candidates=4": base,
        "ours: D-SPEAR dual-stream, global sum-trees": dataclasses.replace(base, candidates=0),
        "ours: uniform (SAC)": dataclasses.replace(base, critic_stream="uniform", actor_stream="shared", anchor="none"),
        "ours: PER single stream, sum-tree": dataclasses.replace(base, candidates=0, actor_stream="shared",
                                                                 anchor="none"),
    }
    rows = {name: ours(cfg, args.steps, args.repeats) for name, cfg in variants.items()}
    for name, fn in (("flashbax prioritised (single stream)", flashbax_prioritised),
                     ("cpprb prioritised (single stream)", cpprb_prioritised)):
        try:
            rows[name] = fn(args.capacity, args.batch, args.steps, args.repeats)
        except ImportError as err:
            rows[name] = {"skipped": f"{err} (pip install -e .[bench])"}

    machine = common.machine()
    print(f"replay sample + set_priorities per update step; capacity {args.capacity}, batch {args.batch}, "
          f"{machine['device']}, {machine['cpu_count']} CPUs")
    print(f"{'variant':48s} {'sample ms':>10s} {'set ms':>8s} {'total ms':>9s}")
    for name, r in rows.items():
        if "skipped" in r:
            print(f"{name:48s} skipped: {r['skipped']}")
        else:
            print(f"{name:48s} {r['sample_ms']:10.3f} {r['set_priorities_ms']:8.3f} {r['total_ms']:9.3f}")
    common.write_report(args.out, args, rows)


if __name__ == "__main__":
    main()
