"""Side by side on one machine, in one run: our training on robosuite Lift against stable-baselines3 and sbx SAC.

    python -m benchmarks.peers [--env Lift] [--steps 300] [--warmup 300] [--out FILE]

Every contender trains on robosuite itself (OSC_POSITION, the same ``envs.robosuite_env`` settings), one env,
one update per env step after ``--warmup`` random steps, batch 256, 2x256 networks, and is timed over
``--steps`` steps of learning. Ours runs through ``benchmarks.train.measure_host`` (the CLI's CPU path), in
order: D-SPEAR, SAC, D-SPEAR with ``--act-ahead``. The peers run their own ``learn`` loops
(stable-baselines3 on PyTorch, sbx on JAX), each through robosuite's GymWrapper. robosuite stepping alone
(random actions, no learning) is the ceiling. Prints env-steps/s and the ratio to stable-baselines3 SAC; writes
JSON. Needs ``pip install -e ".[peers]"``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks import common
from benchmarks.train import measure_host


class _Clock:
    """A stable-baselines3 callback: the wall time when learning starts and when it ends."""

    def __new__(cls, warmup: int):
        from stable_baselines3.common.callbacks import BaseCallback

        class Clock(BaseCallback):
            def __init__(self):
                super().__init__()
                self.start = None

            def _on_step(self) -> bool:
                if self.num_timesteps == warmup:
                    self.start = time.perf_counter()
                return True

        return Clock()


def measure_peer(library: str, task: str, steps: int, warmup: int) -> dict:
    try:
        if library == "stable-baselines3":
            from stable_baselines3 import SAC
        else:
            from sbx import SAC
        from robosuite.wrappers import GymWrapper
    except ImportError as err:
        raise SystemExit(f"{err}: the peers need their packages; run pip install -e \".[peers]\"") from err
    from envs.robosuite_env import RobosuiteEnv

    env = GymWrapper(RobosuiteEnv(task).raw)
    model = SAC("MlpPolicy", env, learning_starts=warmup, batch_size=256, buffer_size=warmup + steps + 1,
                train_freq=1, gradient_steps=1, policy_kwargs=dict(net_arch=[256, 256]), seed=0, verbose=0,
                **({"device": "cpu"} if library == "stable-baselines3" else {}))
    clock = _Clock(warmup)
    model.learn(total_timesteps=warmup + steps, callback=clock)
    seconds = time.perf_counter() - clock.start
    return {"contender": f"{library} SAC", "seed_env_steps_per_s": steps / seconds}


def measure_robosuite(task: str, steps: int) -> dict:
    from envs.robosuite_env import RobosuiteEnv

    env = RobosuiteEnv(task).raw
    env.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, env.action_dim))
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    return {"contender": "robosuite env.step alone (no learning)", "seed_env_steps_per_s": steps / (time.perf_counter() - start)}


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Lift", choices=("Lift", "Door"))
    parser.add_argument("--steps", type=int, default=300, help="timed env steps with learning")
    parser.add_argument("--warmup", type=int, default=300, help="random steps before learning starts")
    parser.add_argument("--out", default="benchmarks/out/peers.json")
    args = parser.parse_args(argv)

    results = [measure_robosuite(args.env, args.steps)]
    for algo, act_ahead in (("dspear", False), ("sac", False), ("dspear", True)):
        row = measure_host(args.env, algo, 1, 1, args.steps, 1, act_ahead)
        results.append({"contender": f"ours {algo}" + (" --act-ahead" if act_ahead else ""),
                        "seed_env_steps_per_s": row["seed_env_steps_per_s"]})
    for library in ("stable-baselines3", "sbx"):
        results.append(measure_peer(library, args.env, args.steps, args.warmup))
    reference = next(r for r in results if r["contender"] == "stable-baselines3 SAC")["seed_env_steps_per_s"]
    print(f"robosuite {args.env}, 1 env, UTD 1, batch 256, 2x256, on {common.machine()['device']}")
    print(f"{'contender':<42}{'env-steps/s':>12}{'vs sb3 SAC':>12}")
    for r in results:
        r["vs_sb3_sac"] = r["seed_env_steps_per_s"] / reference
        print(f"{r['contender']:<42}{r['seed_env_steps_per_s']:>12.1f}{r['vs_sb3_sac']:>11.2f}x")
    common.write_report(args.out, args, results)
    return results


if __name__ == "__main__":
    main()
