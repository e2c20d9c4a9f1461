"""Parity harness: the MJX env against robosuite itself, one state and one action sequence.

    python -m envs.parity --env Lift --steps 200 [--policy random|scripted] [--seed 0] [--out DIR]

Both backends start from the same state (robosuite resets, MJX ``reset_to`` robosuite's qpos, qvel
and, for Door, the door placement robosuite keeps in its model), then take the same actions:
``random`` draws them uniformly in [-1, 1] with a fixed seed; ``scripted`` runs ``envs.scripted``
closed-loop on robosuite and replays those actions open-loop on MJX. Per step it compares, read from
each backend's observation: end-effector position, object position (Lift: cube; Door: handle), the
Door's hinge and latch angles, arm joint angles, and the reward. Prints a summary and a few rows,
writes a PNG of the per-step differences and the raw arrays (.npz) into ``--out``.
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


class Backends:
    """One task on both backends, with MJX's ``reset_to`` and ``step`` jitted once for every run."""

    def __init__(self, task: str, robosuite_config: RobosuiteConfig = RobosuiteConfig(), **mjx_config):
        self.task = task
        self.robosuite = RobosuiteEnv(task, robosuite_config)
        self.mjx = make(task, backend="mjx", **mjx_config)
        self.mjx_reset_to = jax.jit(self.mjx.reset_to)
        self.mjx_step = jax.jit(self.mjx.step)

    def start(self, key: jax.Array):
        """robosuite's reset from ``key``, and MJX started from the state it reached."""
        rs_state = self.robosuite.reset(key)
        sim = self.robosuite.raw.sim
        mjx_state = self.mjx_reset_to(np.array(sim.data.qpos), np.array(sim.data.qvel), key,
                                      self.robosuite.placement())
        return rs_state, mjx_state


@dataclasses.dataclass(frozen=True)
class ParityTrace:
    """Per-step records of one parity run; row 0 is the common start, row t the state after action t.

    Fields:
      task: "Lift" or "Door".
      policy: "random" or "scripted".
      actions: float32[steps, 4], the actions both backends took.
      robosuite, mjx: quantity -> array[steps + 1, ...]: ``observe``'s quantities plus ``obs``,
        ``reward`` (0 at row 0) and ``success``.
    """

    task: str
    policy: str
    actions: np.ndarray
    robosuite: dict[str, np.ndarray]
    mjx: dict[str, np.ndarray]

    def errors(self) -> dict[str, np.ndarray]:
        """Per-step difference of each quantity: Euclidean for positions, max-abs for angles and obs."""
        out = {}
        for name in self.robosuite:
            diff = np.abs(self.robosuite[name] - self.mjx[name])
            out[name] = np.linalg.norm(diff, axis=-1) if name in ("eef", "object") else (
                diff.max(axis=-1) if diff.ndim == 2 else diff)
        return out


def _record(task: str, state, rows: dict[str, list]) -> None:
    obs = np.asarray(state.obs, np.float64)
    values = dict(observe(task, obs), obs=obs, reward=np.float64(state.reward),
                  success=np.float64(state.metrics["success"]))
    for name, value in values.items():
        rows.setdefault(name, []).append(value)


def run(backends: Backends, steps: int, policy: str = "random", seed: int = 0) -> ParityTrace:
    """Start both backends from one state and take ``steps`` identical actions (see module doc)."""
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; valid: {', '.join(POLICIES)}")
    horizon = min(backends.robosuite.config.horizon, backends.mjx.config.horizon)
    if not 0 < steps < horizon:
        raise ValueError(f"steps must be in [1, {horizon - 1}] so that no episode ends and auto-resets")
    task = backends.task
    rs_state, mjx_state = backends.start(jax.random.PRNGKey(seed))
    random_actions = np.random.default_rng(seed).uniform(-1.0, 1.0, (steps, backends.robosuite.action_size))
    script = scripted.POLICIES[task]
    rs_rows, mjx_rows, actions = {}, {}, []
    _record(task, rs_state, rs_rows)
    _record(task, mjx_state, mjx_rows)
    for t in range(steps):
        action = random_actions[t] if policy == "random" else np.asarray(script(rs_state.obs), np.float64)
        actions.append(action)
        rs_state = backends.robosuite.step(rs_state, action)
        mjx_state = backends.mjx_step(mjx_state, jnp.asarray(action, jnp.float32))
        _record(task, rs_state, rs_rows)
        _record(task, mjx_state, mjx_rows)
    stack = lambda rows: {name: np.stack(values) for name, values in rows.items()}
    return ParityTrace(task, policy, np.asarray(actions, np.float32), stack(rs_rows), stack(mjx_rows))


def scripted_closed_loop(backends: Backends, steps: int = 200, seed: int = 0) -> np.ndarray:
    """Per-step success flags of the scripted policy driving MJX closed-loop from robosuite's start."""
    policy = jax.jit(scripted.POLICIES[backends.task])
    _, state = backends.start(jax.random.PRNGKey(seed))
    succeeded = []
    for _ in range(steps):
        state = backends.mjx_step(state, policy(state.obs))
        succeeded.append(float(state.metrics["success"]))
    return np.asarray(succeeded)


def report(trace: ParityTrace, rows: int = 10) -> str:
    """A printable summary (max/mean difference per quantity) and ``rows`` evenly spaced steps."""
    errors = {k: v for k, v in trace.errors().items() if k in UNITS}
    lines = [f"parity {trace.task}, {trace.policy} actions, {len(trace.actions)} steps "
             f"(robosuite vs MJX; success robosuite {trace.robosuite['success'].max():.0f}, "
             f"mjx {trace.mjx['success'].max():.0f})",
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
    top.set_ylabel("|robosuite - MJX|")
    top.legend(ncol=3, fontsize=8)
    top.set_title(f"{trace.task}: parity under {trace.policy} actions")
    for backend, values in (("robosuite", trace.robosuite), ("MJX", trace.mjx)):
        bottom.plot(values["object"][:, 2], label=f"{backend} object z")
        bottom.plot(values["eef"][:, 2], "--", label=f"{backend} eef z")
    bottom.set_xlabel("control step")
    bottom.set_ylabel("height (m)")
    bottom.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> ParityTrace:
    parser = argparse.ArgumentParser(prog="python -m envs.parity", description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", required=True, choices=("Lift", "Door"), help="task")
    parser.add_argument("--steps", type=int, default=200, help="control steps to compare")
    parser.add_argument("--policy", choices=POLICIES, default="random", help="where the actions come from")
    parser.add_argument("--seed", type=int, default=0, help="reset key and random-action seed")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/parity"),
                        help="directory for the PNG and the .npz of per-step arrays")
    args = parser.parse_args(argv)
    trace = run(Backends(args.env), args.steps, args.policy, args.seed)
    print(report(trace))
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / f"parity_{args.env}_{args.policy}_seed{args.seed}"
    plot(trace, stem.with_suffix(".png"))
    np.savez(stem.with_suffix(".npz"), actions=trace.actions,
             **{f"robosuite_{k}": v for k, v in trace.robosuite.items()},
             **{f"mjx_{k}": v for k, v in trace.mjx.items()})
    print(f"wrote {stem}.png and {stem}.npz")
    return trace


if __name__ == "__main__":
    main()
