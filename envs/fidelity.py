"""Task-level fidelity gates: does a backend step robosuite's task as a policy meets it?

    python -m envs.fidelity --task Lift --backend mujoco [--physics OVERRIDES] [--starts 10]
                            [--policy FILE ...] [--gates transfer,scripted,stress] [--reference REPORT.json]
                            [--out FILE.json]

A few random steps can agree while the task does not: uniform random actions almost never touch the objects,
and a scene can throw a cube at the gripper's first squeeze or jam a latch that robosuite's opens. So each gate
plays whole behaviours from the *same starts* on robosuite (the reference) and on the compared backend
("mujoco": ``envs.native``; "mjx": batched in JAX): robosuite resets from ``start_key(i)`` and the compared backend
``reset_to``'s the state it reached (joints, object, Door's placement), as the parity harness does.

- ``transfer``: a learned policy's deterministic return over one episode from each start; the compared mean must
  be within ``TRANSFER_TOLERANCE`` (10%) of robosuite's, or within the policy's own noise floor where that is
  wider: robosuite is played again with the action at one step nudged by a hair (``TRANSFER_NUDGES``), and where
  a policy's episodes are chaotic (a slip on the handle decides the return) robosuite's own mean moves by more
  than 10%. The tolerance is ``FLOOR_Z`` times the root mean square of those nudged gaps, at least 10% and at most
  ``TRANSFER_CAP`` (30%), so a broken scene (a thrown cube: -86%) fails whatever the policy.
- ``scripted``: ``envs.scripted``'s policy; it must succeed on the compared backend at every start where it
  succeeds in robosuite.
- ``stress``: probes that press on the contacts (grasp and shake the cube, push it off the table, yank the door's
  handle); the peak object speed over the starts on the compared backend must stay within ``SPEED_FACTOR`` (2x)
  of robosuite's (plus ``SPEED_SLACK``), and a cube pushed off the table must come to rest on the floor.
- In every gate a diverged step (``metrics["diverged"]``: a non-finite or too fast state that the env restarted)
  is a failure, whatever the return: a restart must not hide a physics fault.

Every play records, per start, the return, success, diverged steps and the largest object speed (Lift: the cube's
linear and angular speed; Door: the hinge's and the handle's angular speed), all read from observations, so the
three backends are measured by one rule. ``--reference REPORT.json`` takes robosuite's plays from an earlier report
of the task instead of playing robosuite again (most of a Door report's time); the slow tests check that robosuite
still plays the committed reports' plays.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from envs import scripted
from envs.scene import CONTROL_DT, PhysicsConfig

GATES = ("transfer", "scripted", "stress")
COMPARED = ("mujoco", "mjx")
TRANSFER_TOLERANCE = 0.10  # relative difference of mean returns
# (step, size): robosuite replayed with ``size`` added to every dimension of the action at ``step``; the spread of
# those means is the policy's noise floor (Door's seed-0 policy: -13.7% for +1e-4 at step 0, over 10 starts)
TRANSFER_NUDGES = ((0, 1e-4), (0, -1e-4), (1, 1e-4))
FLOOR_Z, TRANSFER_CAP = 2.0, 0.30  # tolerance = FLOOR_Z x the nudged gaps' RMS, within [TOLERANCE, CAP]
SPEED_FACTOR, SPEED_SLACK = 2.0, 0.05  # compared max speed <= factor * robosuite's + slack (m/s or rad/s)
SCRIPTED_STEPS = 300
TRANSFER_STEPS = 500  # one whole episode (the paper's horizon)
PROBE_STEPS = 160
FLOOR_REST = (0.015, 0.03)  # the pushed cube's centre height (m) once it rests on the floor (half-size 0.02-0.022)


def start_key(i: int) -> jax.Array:
    """The reset key of start ``i`` (robosuite's placement and joint noise are seeded from it)."""
    return jax.random.PRNGKey(i)


# ----- observation readings (layout: envs.scripted) ---------------------------------------------------------
def _quat_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    dot = np.clip(np.abs(np.sum(q1 * q2, axis=-1)), 0.0, 1.0)
    return 2.0 * np.arccos(dot)


def object_speeds(task: str, obs: np.ndarray) -> np.ndarray:
    """Per control step of an observation sequence ``obs[T, ...]``: the largest object speed between rows t-1 and
    t (Lift: the cube's linear m/s and angular rad/s; Door: the hinge's and handle's rad/s), ``[T - 1]``."""
    obs = np.asarray(obs, np.float64)
    if task == "Lift":
        linear = np.linalg.norm(np.diff(obs[:, 0:3], axis=0), axis=-1)
        angular = _quat_angle(obs[1:, 3:7], obs[:-1, 3:7])
        return np.maximum(linear, angular) / CONTROL_DT
    return np.abs(np.diff(obs[:, [6, 13]], axis=0)).max(axis=-1) / CONTROL_DT


# ----- probes: stateless in the observation, with the step index for their phases ------------------------------
TABLE_TOP = 0.8  # m: robosuite's Lift table top (its arena's table_offset)


def shake(obs: jax.Array, t: jax.Array) -> jax.Array:
    """Lift: the scripted grasp and lift, then, once the cube is off the table, shake it at full speed while
    holding it closed (the squeeze at which a weak contact solve throws the cube)."""
    base = scripted.lift(obs)
    lifted = obs[2] > TABLE_TOP + 0.08
    direction = jnp.where((t // 3) % 2 == 0, 1.0, -1.0)
    move = jnp.array([direction, -direction, 0.3 * direction])
    return jnp.where(lifted, jnp.concatenate([move, jnp.ones(1)]), base)


def push_off(obs: jax.Array, t: jax.Array) -> jax.Array:
    """Lift: to 6 cm behind the cube (its −y side) at its height, gripper closed, then push it along +y at full
    speed past the table's edge (0.4 m from its centre); it falls 0.8 m and must come to rest on the floor. Once
    the cube has fallen the arm holds still."""
    to_cube = obs[7:10]  # cube - eef
    behind = to_cube - jnp.array([0.0, 0.06, 0.0])
    aligned = jnp.linalg.norm(behind[:2]) < 0.01
    approach = scripted.move_by(jnp.where(aligned, behind, behind + jnp.array([0.0, 0.0, 0.08])))
    # behind the cube in line with it, at its height, up to touching it: push (the phase needs no memory)
    pushing = (jnp.abs(to_cube[0]) < 0.015) & (jnp.abs(to_cube[2]) < 0.015) & (to_cube[1] > 0.02) & (
        to_cube[1] < 0.07)
    push = jnp.array([scripted.move_by(to_cube[0]), 1.0, scripted.move_by(to_cube[2])])
    fallen = obs[2] < TABLE_TOP - 0.1
    move = jnp.where(fallen, jnp.zeros(3), jnp.where(pushing, push, approach))
    return jnp.concatenate([move, jnp.ones(1)])


def yank(obs: jax.Array, t: jax.Array) -> jax.Array:
    """Door: the scripted hook and press, then, once the handle has turned, full-speed jerks in alternating
    directions with the gripper closed on the handle."""
    base = scripted.door(obs)
    hooked = jnp.abs(obs[13]) > 0.3
    phase = (t // 2) % 4
    move = jnp.array([[1.0, 1.0, -1.0], [-1.0, 1.0, 1.0], [1.0, -1.0, 1.0], [-1.0, -1.0, -1.0]])[phase]
    return jnp.where(hooked, jnp.concatenate([move, jnp.ones(1)]), base)


PROBES = dict(Lift=(("shake", shake), ("push_off", push_off)), Door=(("yank", yank),))


def scripted_act(task: str):
    """The task's scripted policy as a probe-shaped ``act(obs, t)``."""
    policy = scripted.POLICIES[task]
    return lambda obs, t: policy(obs)


def learned_act(pi):
    """A policy file's deterministic actor as ``act(obs, t)``."""
    return lambda obs, t: pi.apply(pi.params, obs)


def nudged(act, step: int, size: float):
    """``act`` with ``size`` added to every dimension of its action at ``step``."""
    return lambda obs, t: act(obs, t) + jnp.where(t == step, size, 0.0)


# ----- playing the same starts on each backend ------------------------------------------------------------------
@dataclasses.dataclass
class Play:
    """One behaviour from each start on one backend.

    Fields:
      returns: float[starts], the summed reward over the played steps (to the first ``done``).
      success: bool[starts], whether the task's success flag was ever set.
      diverged: int[starts], diverged steps (the env restarted there; play stops at the first).
      max_speed: float[starts], the largest object speed (``object_speeds``) before any restart.
      final_obs: float[starts, obs]: the last observation before any restart.
    """

    returns: np.ndarray
    success: np.ndarray
    diverged: np.ndarray
    max_speed: np.ndarray
    final_obs: np.ndarray

    @classmethod
    def from_summary(cls, summary: dict) -> "Play":
        """A play read back from ``summary()`` (a report's JSON); ``final_obs`` is not kept there."""
        returns = np.asarray(summary["returns"], np.float64)
        return cls(returns, np.asarray(summary["success"], bool), np.asarray(summary["diverged"], np.int64),
                   np.asarray(summary["max_speed"], np.float64), np.full((returns.size, 0), np.nan))

    def take(self, starts) -> "Play":
        """The play at these start indices only."""
        idx = np.asarray(list(starts))
        return Play(*(getattr(self, f.name)[idx] for f in dataclasses.fields(self)))

    def summary(self) -> dict:
        return dict(returns=self.returns.tolist(), mean_return=float(self.returns.mean()),
                    success=self.success.astype(int).tolist(), diverged=self.diverged.tolist(),
                    max_speed=self.max_speed.tolist())


def _play_rows(task: str, obs_rows: list[np.ndarray], rewards, successes, diverged, dones) -> tuple:
    """Cut one episode's records at its first done (a diverged step ends it too)."""
    rewards, dones = np.asarray(rewards, np.float64), np.asarray(dones, bool)
    end = int(np.argmax(dones)) + 1 if dones.any() else len(rewards)
    obs = np.stack(obs_rows[:end + 1])  # rows 0..end; row end is the done step's final obs
    speeds = object_speeds(task, obs)
    return (rewards[:end].sum(), bool(np.max(successes[:end]) > 0), int(np.sum(diverged[:end])),
            float(speeds.max()) if speeds.size else 0.0, obs[-1])


def _host_play(task: str, env, starts, reset, act, steps: int) -> Play:
    """Play ``act(obs, t)`` for ``steps`` from each start on a host env (robosuite or one native env)."""
    act = jax.jit(act)
    rows = []
    for i in starts:
        state = reset(i)
        obs_rows, rewards, successes, diverged, dones = [np.asarray(state.obs)], [], [], [], []
        for t in range(steps):
            state = env.step(state, np.asarray(act(jnp.asarray(state.obs), t), np.float64))
            obs_rows.append(np.asarray(state.info["final_obs"]))
            rewards.append(float(state.reward))
            successes.append(float(state.metrics["success"]))
            diverged.append(float(state.metrics["diverged"]))
            dones.append(bool(state.done))
            if state.done:
                break
        rows.append(_play_rows(task, obs_rows, rewards, successes, diverged, dones))
    return _collect(rows)


def _collect(rows) -> Play:
    returns, success, diverged, speed, final = zip(*rows)
    return Play(np.array(returns), np.array(success), np.array(diverged), np.array(speed), np.stack(final))


class Reference:
    """robosuite itself on one task: the starts (its resets from ``start_key``) and plays from them."""

    def __init__(self, task: str):
        from envs.robosuite_env import RobosuiteEnv

        self.task, self.env = task, RobosuiteEnv(task)
        self._starts: dict[int, tuple] = {}

    def start_state(self, i: int) -> tuple:
        """robosuite's physics state at start ``i``: (qpos, qvel, key, placement), computed once."""
        if i not in self._starts:
            self.env.reset(start_key(i))
            sim = self.env.raw.sim
            self._starts[i] = (np.array(sim.data.qpos), np.array(sim.data.qvel), start_key(i), self.env.placement())
        return self._starts[i]

    def play(self, starts, act, steps: int) -> Play:
        """``act`` from each start in robosuite itself (its reset from ``start_key(i)`` is the start)."""
        return _host_play(self.task, self.env, starts, lambda i: self.env.reset(start_key(i)), act, steps)


def recorded(report: dict, name: str, starts=None) -> tuple[Play, list[Play]]:
    """robosuite's play of case ``name`` in a report of ``run_gates`` and its plays under ``TRANSFER_NUDGES`` (none
    for a case without them), at ``starts`` (None: all of the report's): robosuite's plays without playing
    robosuite again (the slow tests check that robosuite still plays a committed report's plays)."""
    gate = report["gates"].get(name)
    starts = range(report["starts"]) if starts is None else starts
    if gate is None or max(starts) >= report["starts"]:
        raise ValueError(f"the reference report of {report['task']} has no robosuite play of {name!r} on starts "
                         f"{min(starts)}-{max(starts)}; play robosuite (no reference report)")
    nudges = [(p["step"], p["size"]) for p in gate.get("robosuite_nudged", [])]
    if nudges and nudges != list(TRANSFER_NUDGES):
        raise ValueError(f"the reference report's nudges {nudges} are not TRANSFER_NUDGES {TRANSFER_NUDGES}; "
                         "play robosuite (no reference report)")
    return (Play.from_summary(gate["robosuite"]).take(starts),
            [Play.from_summary(p).take(starts) for p in gate.get("robosuite_nudged", [])])


class Compared:
    """The task on ``backend`` ("mujoco" or "mjx") with ``physics`` overrides, started from robosuite's states."""

    def __init__(self, task: str, backend: str, physics: str = ""):
        from envs import make

        if backend not in COMPARED:
            raise ValueError(f"unknown compared backend {backend!r}; valid: {', '.join(COMPARED)}")
        self.task, self.backend, self.physics = task, backend, PhysicsConfig.parse(physics, engine=backend)
        if backend == "mujoco":
            self.env = make(task, backend="mujoco", n=1, physics=self.physics).single()
        else:
            self.env = make(task, backend="mjx", physics=self.physics)
            # One compiled step for every play: MJX's step is what takes minutes to compile on a CPU, the behaviours
            # beside it are small. Batched over the starts on an accelerator; one start at a time on a CPU, where
            # XLA runs the vmapped step's while loops and gathers so slowly that ten starts took over an hour a
            # play (the unbatched step: 67 ms, ~6 minutes a play of 10 x 500 steps; benchmarks/NOTES.md §33).
            self._batched = jax.default_backend() != "cpu"
            batch = jax.vmap if self._batched else (lambda f: f)
            self._step, self._reset_to = jax.jit(batch(self.env.step)), jax.jit(batch(self.env.reset_to))

    def play(self, states: list[tuple], act, steps: int) -> Play:
        """``act`` from each of robosuite's ``states`` (MJX: all of them as one batch on an accelerator, one after
        another on a CPU)."""
        if self.backend == "mujoco":
            return _host_play(self.task, self.env, range(len(states)), lambda j: self.env.reset_to(*states[j]),
                              act, steps)
        return self._mjx_play(states, act, steps)

    def _mjx_play(self, states, act, steps: int) -> Play:
        if self._batched:
            first, *columns = self._mjx_records(states, jax.jit(jax.vmap(act, in_axes=(0, None))), steps)
        else:  # each start alone, unbatched; the starts joined on the batch's axis
            policy = jax.jit(act)
            one = [self._mjx_records([s], policy, steps) for s in states]
            first, *columns = (np.concatenate(arrays, axis=min(i, 1)) for i, arrays in enumerate(zip(*one)))
        obs, rewards, successes, diverged, dones = columns
        rows = [_play_rows(self.task, [first[e], *obs[:, e]], rewards[:, e], successes[:, e], diverged[:, e],
                           dones[:, e]) for e in range(len(states))]
        return _collect(rows)

    def _mjx_records(self, states, policy, steps: int) -> list[np.ndarray]:
        """``policy`` played from ``states`` (a batch, or one start unbatched): the first observations [E, obs]
        and each step's final observations, rewards, successes, diverged flags and dones [steps, E, ...]."""
        def starts(values):
            return jnp.stack(values) if self._batched else values[0]

        placements = [s[3] for s in states]
        placement = ({k: starts([jnp.asarray(p[k], jnp.float32) for p in placements]) for k in placements[0]}
                     if placements[0] else None)
        state = self._reset_to(starts([jnp.asarray(s[0], jnp.float32) for s in states]),
                               starts([jnp.asarray(s[1], jnp.float32) for s in states]),
                               starts([s[2] for s in states]), placement)
        first, records = np.asarray(state.obs), []
        for t in range(steps):
            state = self._step(state, policy(state.obs, t))
            records.append([np.asarray(x) for x in (state.info["final_obs"], state.reward,
                                                     state.metrics["success"], state.metrics["diverged"],
                                                     state.done)])
        columns = [first, *(np.stack(column) for column in zip(*records))]
        if self._batched:
            return columns
        return [columns[0][None], *(c[:, None] for c in columns[1:])]


# ----- the gates ------------------------------------------------------------------------------------------------
def _gap(reference: Play, other: Play) -> float:
    ref = float(reference.returns.mean())
    return (float(other.returns.mean()) - ref) / max(abs(ref), 1e-9)


def transfer_gate(reference: Play, compared: Play, nudged_plays=()) -> dict:
    """The compared mean return within the tolerance of robosuite's, no diverged step. The tolerance is
    TRANSFER_TOLERANCE, widened to FLOOR_Z x the RMS of robosuite's own gaps under ``nudged_plays`` (robosuite
    played again with ``TRANSFER_NUDGES``) up to TRANSFER_CAP: a gap robosuite makes against itself is noise."""
    floor = float(np.sqrt(np.mean([_gap(reference, p) ** 2 for p in nudged_plays]))) if nudged_plays else 0.0
    tolerance = min(max(TRANSFER_TOLERANCE, FLOOR_Z * floor), TRANSFER_CAP)
    gap = abs(_gap(reference, compared))
    return dict(passed=bool(gap <= tolerance and not compared.diverged.any()), gap=gap, floor=floor,
                tolerance=tolerance)


def scripted_gate(reference: Play, compared: Play) -> dict:
    """Success on the compared backend wherever robosuite succeeds, and no diverged step."""
    missed = [int(i) for i in np.nonzero(reference.success & ~compared.success)[0]]
    return dict(passed=bool(not missed and not compared.diverged.any()), missed=missed)


def stress_gate(task: str, probe: str, reference: Play, compared: Play) -> dict:
    """The peak object speed over the starts within SPEED_FACTOR of robosuite's peak (plus SPEED_SLACK), no
    diverged step; after ``push_off`` every cube that left the table rests on the floor, and one at least left it
    (whether the probe's push clears the edge is chaotic: robosuite's own cube stays on the table at start 0).

    The peak over starts, not each start's: how a falling cube lands (on a face or an edge) and so how fast it
    tumbles is chaotic in the smallest difference, and robosuite's own peaks range 3.6-17 rad/s over ten starts;
    a thrown cube (tens to thousands of rad/s, or sliding metres) stands out against the peak either way."""
    peak, limit = float(compared.max_speed.max()), SPEED_FACTOR * float(reference.max_speed.max()) + SPEED_SLACK
    out = dict(passed=bool(peak <= limit and not compared.diverged.any()),
               speed_ratio=peak / max(float(reference.max_speed.max()), 1e-9))
    if probe == "push_off":
        z = compared.final_obs[:, 2]
        fell, on_floor = z < TABLE_TOP - 0.1, (z > FLOOR_REST[0]) & (z < FLOOR_REST[1])
        out.update(cube_z=z.tolist(), fell=int(fell.sum()),
                   passed=out["passed"] and bool(fell.any() and on_floor[fell].all()))
    return out


def cases(task: str, policies=(), gates=GATES) -> list[tuple]:
    """(name, act, steps, kind) of every play the gates make: one per learned policy (transfer), the scripted
    policy, the task's stress probes."""
    out = []
    if "transfer" in gates:
        out += [(f"transfer:{name}", learned_act(pi), TRANSFER_STEPS, "transfer") for name, pi in policies]
    if "scripted" in gates:
        out.append(("scripted", scripted_act(task), SCRIPTED_STEPS, "scripted"))
    if "stress" in gates:
        out += [(f"stress:{name}", probe, PROBE_STEPS, "stress") for name, probe in PROBES[task]]
    return out


def verdict(task: str, name: str, kind: str, reference: Play, compared: Play, nudged_plays=()) -> dict:
    if kind == "transfer":
        return transfer_gate(reference, compared, nudged_plays)
    if kind == "scripted":
        return scripted_gate(reference, compared)
    return stress_gate(task, name.split(":")[1], reference, compared)


def run_gates(task: str, backend: str, physics=("",), starts: int = 10, policies=(), gates=GATES,
              reference: dict | None = None, log=print) -> list[dict]:
    """Every gate asked for on ``starts`` starts, robosuite played once (or its plays read from ``reference``, a
    report of this task, ``recorded``) and the compared backend at each of the ``physics`` overrides; one
    JSON-ready report per setting, ``passed`` overall."""
    if reference is not None and reference["task"] != task:
        raise ValueError(f"the reference report is of {reference['task']}, not {task}")
    robosuite = Reference(task)
    states = [robosuite.start_state(i) for i in range(starts)]
    plays = []
    for name, act, steps, kind in cases(task, policies, gates):
        t0 = time.time()
        if reference is not None:
            ref, moved = recorded(reference, name, range(starts))
        else:
            ref = robosuite.play(range(starts), act, steps)
            moved = [robosuite.play(range(starts), nudged(act, *nudge), steps) for nudge in TRANSFER_NUDGES] \
                if kind == "transfer" else []
        plays.append((name, act, steps, kind, ref, moved, time.time() - t0))
    reports = []
    for overrides in physics:
        compared = Compared(task, backend, overrides)
        report = dict(task=task, backend=backend, physics=dataclasses.asdict(compared.physics), starts=starts,
                      gates={})
        for name, act, steps, kind, ref, moved, ref_s in plays:
            t0 = time.time()
            got = compared.play(states, act, steps)
            result = verdict(task, name, kind, ref, got, moved)
            report["gates"][name] = dict(result, robosuite=ref.summary(), compared=got.summary(),
                                         seconds=dict(robosuite=round(ref_s, 1), compared=round(time.time() - t0, 1)))
            if moved:
                report["gates"][name]["robosuite_nudged"] = [dict(p.summary(), step=step, size=size)
                                                             for p, (step, size) in zip(moved, TRANSFER_NUDGES)]
            within = f"; gap {result['gap']:.1%} of {result['tolerance']:.1%}" if kind == "transfer" else ""
            log(f"{task} {backend} [{overrides}] {name}: {'pass' if result['passed'] else 'FAIL'}{within} "
                f"(robosuite mean {ref.returns.mean():.1f}, {backend} {got.returns.mean():.1f}; "
                f"success {ref.success.sum()}/{starts} vs {got.success.sum()}/{starts}; "
                f"diverged {int(got.diverged.sum())}; max speed {ref.max_speed.max():.2f} vs "
                f"{got.max_speed.max():.2f})")
        report["passed"] = all(g["passed"] for g in report["gates"].values())
        reports.append(report)
    return reports


def main(argv=None) -> int:
    from dspear_jax import compile_cache, policy as policy_lib

    compile_cache.enable()

    parser = argparse.ArgumentParser(prog="python -m envs.fidelity", description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True, choices=("Lift", "Door"))
    parser.add_argument("--backend", choices=COMPARED, default="mujoco")
    parser.add_argument("--physics", action="append", default=None,
                        help="PhysicsConfig overrides of the compared backend ('' = its defaults); repeat to compare "
                             "settings against one robosuite play")
    parser.add_argument("--starts", type=int, default=10, help="starts 0..N-1 (robosuite's resets)")
    parser.add_argument("--policy", action="append", default=[], help="a .policy file for the transfer gate")
    parser.add_argument("--gates", default=",".join(GATES), help=f"comma-separated, of {', '.join(GATES)}")
    parser.add_argument("--reference", help="a report of this task (JSON) whose robosuite plays are used instead of "
                        "playing robosuite again (its starts and cases must cover these)")
    parser.add_argument("--out", help="write the report as JSON here")
    a = parser.parse_args(argv)
    gates = tuple(filter(None, a.gates.split(",")))
    if bad := set(gates) - set(GATES):
        parser.error(f"unknown gates {sorted(bad)}; valid: {', '.join(GATES)}")
    if a.starts < 1:
        parser.error("--starts must be >= 1")
    if a.out and os.path.exists(a.out):
        parser.error(f"--out {a.out} exists; choose another file (a report is never overwritten)")
    policies = [(path, policy_lib.load(path)) for path in a.policy]
    physics = a.physics or [""]
    reference = None
    if a.reference:  # checked against every case before anything is played
        try:
            with open(a.reference) as f:
                reference = json.load(f)[0]
            if reference["task"] != a.task:
                raise ValueError(f"it is a report of {reference['task']}, not {a.task}")
            for name, *_ in cases(a.task, policies, gates):
                recorded(reference, name, range(a.starts))
        except (OSError, ValueError, KeyError, IndexError) as err:
            parser.error(f"--reference {a.reference}: {err}")
    reports = run_gates(a.task, a.backend, physics, a.starts, policies, gates, reference)
    if a.out:
        with open(a.out, "x") as f:
            json.dump(reports, f, indent=1)
    for overrides, report in zip(physics, reports):
        print(f"{a.task} on {a.backend} [{overrides}]: {'all gates pass' if report['passed'] else 'FAILED'}")
    return 0 if all(r["passed"] for r in reports) else 1


if __name__ == "__main__":
    sys.exit(main())
