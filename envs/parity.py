"""Parity harness: a backend against a reference, one state and one action sequence.

    python -m envs.parity --env Lift --steps 200 [--backend mjx|mujoco] [--policy random|scripted] [--seed 0]
                          [--out DIR]

``Backends``: robosuite itself against the MJX env (``--backend mjx``) or the native C MuJoCo env
(``--backend mujoco``, ``envs.native``). Both start from the same state (robosuite resets, the compared
backend ``reset_to`` robosuite's qpos, qvel and, for Door, the door placement robosuite keeps in its model),
then take the same actions: ``random`` draws them uniformly in [-1, 1] with a fixed seed; ``scripted`` runs
``envs.scripted`` closed-loop on the reference and replays those actions open-loop on the compared backend.
``Twins``: the native env as the reference against MJX on the same model (``benchmarks.native_twin``).
Per step it compares, read from each backend's observation: end-effector position, object position (Lift:
cube; Door: handle), the Door's hinge and latch angles, arm joint angles, and the reward. Prints a summary and
a few rows, writes a PNG of the per-step differences and the raw arrays (.npz) into ``--out``.
"""
from __future__ import annotations

import argparse
import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from envs import make, scripted
from envs.robosuite_env import RobosuiteConfig, RobosuiteEnv

POLICIES = ("random", "scripted")
# (quantity, unit scale, unit): how the summary reports each per-step difference
UNITS = dict(eef=(100.0, "cm"), object=(100.0, "cm"), hinge=(1.0, "rad"), latch=(1.0, "rad"),
             joints=(1.0, "rad"), reward=(1.0, ""))


def observe(task: str, obs: np.ndarray) -> dict[str, np.ndarray]:
    """The compared quantities, sliced from an observation (layout in ``envs.scripted``)."""
    p = scripted.PROPRIO[task]
    out = dict(eef=obs[p + scripted.EEF_POS : p + scripted.EEF_POS + 3], joints=obs[p : p + 7])
    if task == "Lift":
        out["object"] = obs[0:3]
    else:
        out.update(object=obs[3:6], hinge=obs[6:7], latch=obs[13:14])
    return out


COMPARED = ("mjx", "mujoco")  # the backends compared against robosuite


def compared_env(task: str, backend: str, mjx_env=None, **config):
    """(env, reset_to, step) of the compared backend: MJX's jitted once for every run (``mjx_env``: an MJX env
    already built), the native single env's as they are."""
    if backend == "mjx":
        env = mjx_env or make(task, backend="mjx", **config)
        return env, jax.jit(env.reset_to), jax.jit(env.step)
    if backend == "mujoco":
        env = make(task, backend="mujoco", n=1, **config).single()
        return env, env.reset_to, env.step
    raise ValueError(f"unknown compared backend {backend!r}; valid: {', '.join(COMPARED)}")


class Backends:
    """One task on robosuite (the reference) and on ``backend`` ("mjx" or "mujoco", built with ``config``)."""

    def __init__(self, task: str, robosuite_config: RobosuiteConfig = RobosuiteConfig(), backend: str = "mjx",
                 **config):
        self.task, self.names = task, ("robosuite", backend)
        self.compared, self.reset_to, self.step = compared_env(task, backend, **config)
        self.reference = RobosuiteEnv(task, robosuite_config)

    def start(self, key: jax.Array):
        """robosuite's reset from ``key``, and the compared backend started from the state it reached."""
        rs_state = self.reference.reset(key)
        sim = self.reference.raw.sim
        state = self.reset_to(np.array(sim.data.qpos), np.array(sim.data.qvel), key, self.reference.placement())
        return rs_state, state


class Twins:
    """One task on C MuJoCo (the native env: the reference) and on MJX: both engines step the same ``envs.task``
    object (model, functions)."""

    def __init__(self, task: str, **config):
        from envs.mjx_env import MjxEnv

        self.task, self.names = task, ("mujoco", "mjx")
        self.reference = make(task, backend="mujoco", n=1, **config).single()
        self.compared, self.reset_to, self.step = compared_env(task, "mjx", mjx_env=MjxEnv(self.reference.task))

    def start(self, key: jax.Array):
        """The native env's reset from ``key``, and MJX started from its qpos, qvel and placement."""
        state = self.reference.reset(key)
        data = state.pipeline_state
        return state, self.reset_to(np.array(data.qpos), np.array(data.qvel), key, state.info["placement"])


@dataclasses.dataclass(frozen=True)
class ParityTrace:
    """Per-step records of one parity run; row 0 is the common start, row t the state after action t.

    Fields:
      task: "Lift" or "Door".
      policy: "random" or "scripted".
      actions: float32[steps, 4], the actions both backends took.
      names: (reference backend, compared backend), e.g. ("robosuite", "mjx").
      reference, compared: quantity -> array[steps + 1, ...]: ``observe``'s quantities plus ``obs``,
        ``reward`` (0 at row 0) and ``success``.
    """

    task: str
    policy: str
    actions: np.ndarray
    names: tuple[str, str]
    reference: dict[str, np.ndarray]
    compared: dict[str, np.ndarray]

    def errors(self) -> dict[str, np.ndarray]:
        """Per-step difference of each quantity: Euclidean for positions, max-abs for angles and obs."""
        out = {}
        for name in self.reference:
            diff = np.abs(self.reference[name] - self.compared[name])
            out[name] = np.linalg.norm(diff, axis=-1) if name in ("eef", "object") else (
                diff.max(axis=-1) if diff.ndim == 2 else diff)
        return out

    def parting(self, tolerance: float) -> int | None:
        """The first row whose observations differ by more than ``tolerance`` (max-abs), or None."""
        above = np.nonzero(self.errors()["obs"] > tolerance)[0]
        return int(above[0]) if above.size else None


def _record(task: str, state, rows: dict[str, list]) -> None:
    obs = np.asarray(state.obs, np.float64)
    values = dict(observe(task, obs), obs=obs, reward=np.float64(state.reward),
                  success=np.float64(state.metrics["success"]))
    for name, value in values.items():
        rows.setdefault(name, []).append(value)


def run(backends: Backends | Twins, steps: int, policy: str = "random", seed: int = 0) -> ParityTrace:
    """Start both backends from one state and take ``steps`` identical actions (see module doc)."""
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; valid: {', '.join(POLICIES)}")
    horizon = min(backends.reference.config.horizon, backends.compared.config.horizon)
    if not 0 < steps < horizon:
        raise ValueError(f"steps must be in [1, {horizon - 1}] so that no episode ends and auto-resets")
    task = backends.task
    ref_state, state = backends.start(jax.random.PRNGKey(seed))
    random_actions = np.random.default_rng(seed).uniform(-1.0, 1.0, (steps, backends.reference.action_size))
    script = scripted.POLICIES[task]
    ref_rows, rows, actions = {}, {}, []
    _record(task, ref_state, ref_rows)
    _record(task, state, rows)
    for t in range(steps):
        action = random_actions[t] if policy == "random" else np.asarray(script(ref_state.obs), np.float64)
        actions.append(action)
        ref_state = backends.reference.step(ref_state, action)
        state = backends.step(state, jnp.asarray(action, jnp.float32))
        _record(task, ref_state, ref_rows)
        _record(task, state, rows)
    stack = lambda rows: {name: np.stack(values) for name, values in rows.items()}
    return ParityTrace(task, policy, np.asarray(actions, np.float32), backends.names, stack(ref_rows), stack(rows))


def scripted_closed_loop(backends: Backends, steps: int = 200, seed: int = 0, hold: int | None = None
                         ) -> np.ndarray:
    """Per-step success flags of the scripted policy driving the compared backend closed-loop from robosuite's
    start: ``steps`` of them, or fewer where ``hold`` is given and the task has stayed solved for the last ``hold``
    steps (a slow backend need not step on once that is shown)."""
    policy = jax.jit(scripted.POLICIES[backends.task])
    _, state = backends.start(jax.random.PRNGKey(seed))
    succeeded = []
    for _ in range(steps):
        state = backends.step(state, policy(state.obs))
        succeeded.append(float(state.metrics["success"]))
        if hold and len(succeeded) >= hold and min(succeeded[-hold:]) == 1.0:
            break
    return np.asarray(succeeded)


def report(trace: ParityTrace, rows: int = 10) -> str:
    """A printable summary (max/mean difference per quantity) and ``rows`` evenly spaced steps."""
    errors = {k: v for k, v in trace.errors().items() if k in UNITS}
    ref, other = trace.names
    lines = [f"parity {trace.task}, {trace.policy} actions, {len(trace.actions)} steps "
             f"({ref} vs {other}; success {ref} {trace.reference['success'].max():.0f}, "
             f"{other} {trace.compared['success'].max():.0f})",
             f"{'quantity':<10}{'max':>12}{'mean':>12}  unit"]
    for name, err in errors.items():
        scale, unit = UNITS[name]
        lines.append(f"{name:<10}{scale * err.max():>12.4g}{scale * err.mean():>12.4g}  {unit}")
    header = "step" + "".join(f"{(name + ' ' + UNITS[name][1]).strip():>14}" for name in errors)
    lines += ["", header]
    for t in np.unique(np.linspace(0, len(trace.actions), rows + 1).astype(int)):
        lines.append(f"{t:>4}" + "".join(f"{UNITS[n][0] * e[t]:>14.4g}" for n, e in errors.items()))
    return "\n".join(lines)


def plot(trace: ParityTrace, path: pathlib.Path) -> None:
    """Per-step differences (top) and both backends' object height (bottom), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for name, err in trace.errors().items():
        if name in UNITS:
            scale, unit = UNITS[name]
            top.plot(scale * err, label=f"{name} ({unit})" if unit else name)
    top.set_yscale("symlog", linthresh=1e-4)
    top.set_ylabel(f"|{trace.names[0]} - {trace.names[1]}|")
    top.legend(ncol=3, fontsize=8)
    top.set_title(f"{trace.task}: parity under {trace.policy} actions")
    for backend, values in zip(trace.names, (trace.reference, trace.compared)):
        bottom.plot(values["object"][:, 2], label=f"{backend} object z")
        bottom.plot(values["eef"][:, 2], "--", label=f"{backend} eef z")
    bottom.set_xlabel("control step")
    bottom.set_ylabel("height (m)")
    bottom.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> ParityTrace:
    from dspear_jax import compile_cache  # the command line's, not the library's

    compile_cache.enable()
    parser = argparse.ArgumentParser(prog="python -m envs.parity", description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", required=True, choices=("Lift", "Door"), help="task")
    parser.add_argument("--steps", type=int, default=200, help="control steps to compare")
    parser.add_argument("--backend", choices=COMPARED, default="mjx", help="the backend compared with robosuite")
    parser.add_argument("--policy", choices=POLICIES, default="random", help="where the actions come from")
    parser.add_argument("--seed", type=int, default=0, help="reset key and random-action seed")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/parity"),
                        help="directory for the PNG and the .npz of per-step arrays")
    args = parser.parse_args(argv)
    trace = run(Backends(args.env, backend=args.backend), args.steps, args.policy, args.seed)
    print(report(trace))
    args.out.mkdir(parents=True, exist_ok=True)
    suffix = "" if args.backend == "mjx" else f"_{args.backend}"
    stem = args.out / f"parity_{args.env}_{args.policy}_seed{args.seed}{suffix}"
    plot(trace, stem.with_suffix(".png"))
    np.savez(stem.with_suffix(".npz"), actions=trace.actions,
             **{f"{trace.names[0]}_{k}": v for k, v in trace.reference.items()},
             **{f"{trace.names[1]}_{k}": v for k, v in trace.compared.items()})
    print(f"wrote {stem}.png and {stem}.npz")
    return trace


if __name__ == "__main__":
    main()
