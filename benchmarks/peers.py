"""Side by side on one machine, in one run: our training on robosuite Lift against stable-baselines3 and sbx SAC.

    python -m benchmarks.peers [--env Lift] [--steps 300] [--warmup 300] [--seeds 5] [--workers 1,2] [--out FILE]

The protocol, the same for every contender:
  - env: ``envs.robosuite_env.RobosuiteEnv(task).raw`` (robosuite itself, Panda, OSC_POSITION, horizon 500,
    shaped reward, hard reset). The peers see it through robosuite's GymWrapper and ``_Truncate`` (the horizon
    is a truncation, as in ours; observations float32); ours steps it through ``envs.make(task, "robosuite")``.
  - learning: SAC-style actor-critic, 2x256 networks, batch 256, one gradient update per env step (UTD 1).
  - timing: ``--steps`` env steps per env, each followed by its update(s), after a warm-up of random steps and
    after the first learning steps (those that compile: our update branch; sbx's update and action sampler, the
    latter twice, so the peers' first two learning steps are untimed); only these steps are timed.
    Rate = env steps of all envs / seconds.
Contenders (every row names its envs and UTD):
  - ours, as ``benchmarks.train.measure_host`` runs the CLI's CPU path: 1 seed with K=1 env (D-SPEAR, SAC,
    D-SPEAR ``--act-ahead``), then ``--seeds`` S seeds with K=1 env each (the main job: ``host_loop.HostLoop``
    steps the S envs, one vmapped update of all seeds per step), for each ``--workers`` value where measure_host
    takes one (``benchmarks.train.measure_host``'s signature is checked; without it ``--workers`` is ignored). Its
    warm-up is its own (max(batch, K) = 256 random steps per seed), not ``--warmup``.
  - stable-baselines3 SAC (PyTorch, CPU) on 1 env, and on a SubprocVecEnv of S envs (its fast path: the envs
    step in parallel processes). A vec-step is S env steps, so ``gradient_steps=S`` per vec-step keeps UTD 1.
    torch runs ``--torch-threads`` threads (default 1: the faster on a shared machine, ``measure_peer`` says why).
  - sbx SAC (JAX, CPU): the same two set-ups.
  - robosuite ``env.step`` alone (random actions, no learning): the ceiling of one env in one process.
Prints env-steps/s and the ratios to stable-baselines3 SAC on 1 env and on its SubprocVecEnv; writes JSON.
Needs ``pip install -e ".[peers]"`` (exits with one line if the peers are not installed).
"""
from __future__ import annotations

import argparse
import functools
import importlib
import inspect
import os
import time

import gymnasium as gym
import numpy as np

from benchmarks import common

PEER_MODULES = ("torch", "stable_baselines3", "sbx")
SB3 = "stable-baselines3"
UNTIMED = 2  # the peers' first learning vec-steps, untimed (measure_peer says why)
HOST_WARMUP = 256  # benchmarks.train.measure_host's warm-up for K=1: max(batch, K) random steps per seed


def ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.peers",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Lift", choices=("Lift", "Door"))
    parser.add_argument("--steps", type=int, default=300, help="timed env steps with learning, per env")
    parser.add_argument("--warmup", type=int, default=300, help="the peers' random steps per env before learning")
    parser.add_argument("--seeds", type=int, default=5, help="S: our seeds (K=1 env each) and the peers' vec envs")
    parser.add_argument("--workers", type=ints, default=[],
                        help="comma list: our S-seed rows once per value, where measure_host takes workers=")
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="stable-baselines3's torch.set_num_threads (0: torch's default, one per core)")
    parser.add_argument("--out", default="benchmarks/out/peers.json")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.warmup < 1 or args.seeds < 1:
        parser.error("--steps, --warmup and --seeds must be >= 1")
    return args


def require_peers() -> None:
    """Exit with one line naming every one of torch, stable-baselines3 and sbx that does not import."""
    missing = []
    for name in PEER_MODULES:
        try:
            importlib.import_module(name)
        except ImportError as err:
            missing.append(f"{name} ({err})")
    if missing:
        raise SystemExit(f"benchmarks.peers: not installed: {'; '.join(missing)}; run pip install -e \".[peers]\"")


class _Truncate(gym.Wrapper):
    """robosuite's GymWrapper ends an episode only at the horizon, as *terminated*: report it as truncated
    (a time limit, bootstrapped, as our training does) and give float32 observations."""

    def __init__(self, env):
        super().__init__(env)
        shape = env.observation_space.shape
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape, np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs.astype(np.float32), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs.astype(np.float32), float(reward), False, bool(terminated or truncated), info


def make_gym_env(task: str):
    """The peers' env: the same robosuite env as ours (``RobosuiteEnv(task).raw``) behind GymWrapper."""
    from robosuite.wrappers import GymWrapper

    from envs.robosuite_env import RobosuiteEnv

    return _Truncate(GymWrapper(RobosuiteEnv(task).raw))


def _clock(start_at: int):
    """A stable-baselines3 callback that notes the wall time when the rollout with ``num_timesteps ==
    start_at`` starts: the updates before it are done, nothing after it is."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Clock(BaseCallback):
        def __init__(self):
            super().__init__()
            self.start = None

        def _on_rollout_start(self) -> None:
            if self.num_timesteps == start_at:
                self.start = time.perf_counter()

        def _on_step(self) -> bool:
            return True

    return Clock()


def measure_peer(library: str, task: str, steps: int, warmup: int, n_envs: int = 1, torch_threads: int = 1) -> dict:
    """SAC of ``library`` on ``n_envs`` envs (one env in-process; more: a SubprocVecEnv), UTD 1.

    sb3's counting, in vec-steps of ``n_envs`` env steps: actions are random while ``num_timesteps <
    learning_starts``; after each vec-step, ``gradient_steps`` updates run once ``num_timesteps >
    learning_starts``. So vec-steps 1..W are random (W = warmup), the next ``UNTIMED`` learn untimed (sbx compiles
    its update and its action sampler in the first, and compiles the sampler again in the second, as the trained
    parameters lose JAX's weak type), and the ``steps`` vec-steps after them, each with ``n_envs`` updates, are
    timed.

    ``torch_threads`` (stable-baselines3 only; 0 keeps torch's default of one thread per core): with other work
    on the cores, torch's OpenMP threads wait on each other and a 2x256 update runs much slower with two
    threads than with one (seen on the 2-core dev box; not kept as an artefact), so one thread is
    stable-baselines3's fast setting.
    """
    if library == SB3:
        import torch
        from stable_baselines3 import SAC

        if torch_threads:
            torch.set_num_threads(torch_threads)
    else:
        from sbx import SAC
    from stable_baselines3.common.vec_env import SubprocVecEnv

    make = functools.partial(make_gym_env, task)
    env = make() if n_envs == 1 else SubprocVecEnv([make] * n_envs)
    model = SAC("MlpPolicy", env, learning_starts=warmup * n_envs, batch_size=256,
                buffer_size=(warmup + UNTIMED + steps + 1) * n_envs, train_freq=1, gradient_steps=n_envs,
                policy_kwargs=dict(net_arch=[256, 256]), seed=0, verbose=0, device="cpu")
    clock = _clock((warmup + UNTIMED) * n_envs)
    model.learn(total_timesteps=(warmup + UNTIMED + steps) * n_envs, callback=clock)
    seconds = time.perf_counter() - clock.start
    env.close()
    name = "stable-baselines3" if library == SB3 else "sbx"
    setup = "1 env" if n_envs == 1 else f"SubprocVecEnv {n_envs} envs, gradient_steps={n_envs}"
    return {"contender": f"{name} SAC, {setup}", "library": library, "envs": n_envs, "utd": 1,
            "torch_threads": torch_threads if library == SB3 else None,
            "timed_env_steps": steps * n_envs, "seconds": seconds, "env_steps_per_s": steps * n_envs / seconds}


def measure_ours(task: str, algo: str, seeds: int, steps: int, act_ahead: bool, workers: int | None = None) -> dict:
    from benchmarks.train import measure_host

    kwargs = {} if workers is None else {"workers": workers}
    # measure_host's run lasts (repeats + 3) blocks, past its 256-step warm-up: under 65 steps one block won't
    # fit, so it times more blocks of ``steps`` (the row's timed_env_steps says how many steps were timed)
    repeats = max(1, HOST_WARMUP // steps - 2)
    row = measure_host(task, algo, seeds, 1, steps, repeats, act_ahead, **kwargs)
    name = f"ours {algo}" + (" --act-ahead" if act_ahead else "")
    setup = "1 seed x K=1" if seeds == 1 else f"{seeds} seeds x K=1"
    if workers is not None:
        setup += f", workers={workers}"
    return {"contender": f"{name}, {setup}", "library": "dspear-jax", "algo": algo, "act_ahead": act_ahead,
            "envs": seeds, "seeds": seeds, "workers": workers, "utd": 1,
            "timed_env_steps": seeds * row["steps_per_block"] * repeats,
            "seconds": row["block_s"] * repeats, "compile_s": row["compile_s"], "env_steps_per_s": row["seed_env_steps_per_s"]}


def takes_workers() -> bool:
    from benchmarks.train import measure_host

    return "workers" in inspect.signature(measure_host).parameters


def measure_robosuite(task: str, steps: int) -> dict:
    from envs.robosuite_env import RobosuiteEnv

    env = RobosuiteEnv(task).raw
    env.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, env.action_dim))
    for action in actions[:10]:  # the first steps are slower (untimed, as the others' warm-up is)
        env.step(action)
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    seconds = time.perf_counter() - start
    return {"contender": "robosuite env.step alone (no learning), 1 env", "library": "robosuite", "envs": 1,
            "utd": 0, "timed_env_steps": steps, "seconds": seconds, "env_steps_per_s": steps / seconds}


def _run(results: list[dict], label: str, measure, *args) -> None:
    """Append ``measure(*args)``'s row; a contender that fails gets a row with its error (the others still run)."""
    try:
        row = measure(*args)
    except Exception as err:  # noqa: BLE001 - one contender's failure must not lose the others' rows
        row = {"contender": label, "library": label.split()[0], "envs": 0, "utd": 1, "env_steps_per_s": float("nan"),
               "error": f"{type(err).__name__}: {err}"}
        print(f"  {label}: FAILED {row['error']}", flush=True)
        results.append(row)
        return
    results.append(row)
    print(f"  {row['contender']}: {row['env_steps_per_s']:.1f} env-steps/s", flush=True)


def _rate(results: list[dict], library: str, envs: int) -> float:
    return next((r["env_steps_per_s"] for r in results if r["library"] == library and r["envs"] == envs
                 and "error" not in r), float("nan"))


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    require_peers()
    seeds = args.seeds
    workers: list[int | None] = [None]
    if args.workers:
        if takes_workers():
            workers = list(args.workers)
        else:
            print("note: benchmarks.train.measure_host takes no workers= yet; --workers ignored")

    args.started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    args.loadavg_start = " ".join(f"{x:.2f}" for x in os.getloadavg())
    results: list[dict] = []
    _run(results, "robosuite env.step alone", measure_robosuite, args.env, args.steps)
    variants = (("dspear", False), ("sac", False), ("dspear", True))
    for algo, act_ahead in variants:
        _run(results, f"ours {algo} act_ahead={act_ahead}, 1 seed", measure_ours, args.env, algo, 1, args.steps,
             act_ahead)
    if seeds > 1:
        for w in workers:
            for algo, act_ahead in variants:
                _run(results, f"ours {algo} act_ahead={act_ahead}, {seeds} seeds, workers={w}", measure_ours,
                     args.env, algo, seeds, args.steps, act_ahead, w)
    for library in (SB3, "sbx"):
        for n_envs in sorted({1, seeds}):
            _run(results, f"{library} SAC, {n_envs} envs", measure_peer, library, args.env, args.steps,
                 args.warmup, n_envs, args.torch_threads)
    args.loadavg_end = " ".join(f"{x:.2f}" for x in os.getloadavg())

    sb3_one, sb3_vec = _rate(results, SB3, 1), _rate(results, SB3, seeds)
    print(f"\nrobosuite {args.env} (OSC_POSITION, horizon 500), UTD 1, batch 256, 2x256, {args.steps} timed steps "
          f"per env, on {common.machine()['device']} ({common.machine()['cpu_count']} cores), started "
          f"{args.started}; load average {args.loadavg_start} at the start, {args.loadavg_end} at the end")
    head = f"{'contender':<64}{'envs':>5}{'UTD':>4}{'env-steps/s':>13}{'vs sb3 1 env':>14}"
    if seeds > 1:
        head += f"{f'vs sb3 {seeds} subproc':>18}"
    print(head)
    for r in results:
        r["vs_sb3_sac_1_env"] = r["env_steps_per_s"] / sb3_one
        r["vs_sb3_sac_subproc"] = r["env_steps_per_s"] / sb3_vec
        line = (f"{r['contender']:<64}{r['envs']:>5}{r['utd']:>4}{r['env_steps_per_s']:>13.1f}"
                f"{r['vs_sb3_sac_1_env']:>13.2f}x")
        if seeds > 1:
            line += f"{r['vs_sb3_sac_subproc']:>17.2f}x"
        print(line)
    common.write_report(args.out, args, results)
    return results


if __name__ == "__main__":
    main()
