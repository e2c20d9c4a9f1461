"""Host environments (robosuite) of the host-stepped loop, in this process or spread over worker processes.

This module owns where host envs run, and in which process their deterministic evaluation episodes are played
(each one as ``dspear_jax.episodes.play_episode`` plays it; a policy's episodes on envs that batch side by side,
``episodes.play_lockstep``, to the same sums). Its user opens its envs with ``open_envs(make_env,
sizes, workers)``: bank b (one algorithm's runs × K training envs, flat, run-major) holds ``sizes[b]`` envs behind
``reset``, ``step``, ``evaluate``, ``get_state`` and ``set_state`` (``HostEnvs``, ``LocalEnvs``' methods).

- ``workers`` ≤ 1 (``InProcess``): every env in this process, stepped one after another; or, where ``make_env`` also
  has ``make_batch(n)`` (``envs.native.Factory``), each bank as one batched env stepped in one call
  (``BatchedEnvs``), its evaluation episodes side by side on batches too.
- ``workers`` = N ≥ 2 (``WorkerPool``): N processes. Worker w owns the w-th contiguous slice of every bank's
  envs (``np.array_split``; a batch factory's slice as one batch) and its evaluation envs. Per step the host
  sends each worker its slice of the actions and joins the slices back in order, over one Pipe per worker (a
  step's payload is a few hundred bytes: a round trip costs ~0.1 ms, benchmarks/NOTES.md §12, against ~10–30 ms
  of robosuite). Evaluation episodes go one at a time to whichever worker is free (each holds every run's policy
  of that evaluation), so the workers stay busy whatever the split and the host hears every finished episode;
  where the envs batch, each policy's episodes go as one group.

Workers are started with multiprocessing's "spawn" context, never fork: the host runs JAX, whose threads a
forked child would inherit in an unknown state. So ``make_env`` travels pickled (a module-level function or
class, or a ``functools.partial`` of one; not a lambda), and a worker imports only what unpickling it,
``dspear_jax.policy`` and ``dspear_jax.episodes`` need, with JAX forced onto the CPU first (the policies are small
MLPs; a GPU is the host's). A worker ignores Ctrl-C and SIGTERM (they reach a whole process group): the host stops
cleanly, then closes it.

A bank's state (``get_state``) is a list of one picklable entry per env, in env order: what continues each
env's episode exactly (``set_state``), in this process or in workers, whatever their count. An env with a
``get_state(state)``/``set_state(saved)`` pair (robosuite, which keeps its simulator to itself) provides its entry;
a JAX env's State is its own entry.

Every reset reseeds the env, so an episode's result depends on its policy and reset key alone: the same
episodes give the same returns in any process and order (tests/test_host_workers.py).
"""
from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import pickle
import signal
from typing import TYPE_CHECKING, Any, Callable, NamedTuple, Protocol, Sequence

import numpy as np

if TYPE_CHECKING:
    from envs.base import State  # a step of n host envs: ``envs.base.State`` with numpy leaves of leading axis n


class Evaluation(NamedTuple):
    """Deterministic episodes, float32[episodes] each (summed step by step in float32, as the logs keep them)."""

    returns: np.ndarray
    lengths: np.ndarray
    metric_sums: dict[str, np.ndarray]  # each env metric summed over the episode's steps


class HostEnvs(Protocol):
    """One bank of host envs: what ``host_loop.HostLoop`` steps and evaluates one algorithm's runs with."""

    def reset(self, keys: np.ndarray) -> np.ndarray: ...

    def step(self, actions: np.ndarray) -> State: ...

    def evaluate(self, policies: Sequence[Any], episodes: Sequence[tuple[int, np.ndarray]],
                 on_episode: Callable[[int, int], None] | None = None,
                 stop: Callable[[], bool] | None = None) -> Evaluation | None: ...

    def get_state(self) -> list: ...

    def set_state(self, states: list) -> None: ...


class WorkerError(RuntimeError):
    """A worker process failed or died; the message (one line) names it."""


def _f32(x) -> np.ndarray:
    return np.asarray(x, np.float32)


def _stack(states) -> State:
    """n envs' States as one of the batch (float32): what the learner reads of a step, no ``pipeline_state``."""
    from envs.base import State  # here: a worker imports JAX only once it has put it on the CPU (``_serve``)

    stack = lambda f: np.stack([_f32(f(s)) for s in states])  # noqa: E731
    return State(pipeline_state=None, obs=stack(lambda s: s.obs), reward=stack(lambda s: s.reward),
                 done=stack(lambda s: s.done), truncated=stack(lambda s: s.truncated),
                 info={"final_obs": stack(lambda s: s.info["final_obs"])},
                 metrics={"diverged": stack(lambda s: s.metrics.get("diverged", 0.0))})


def _evaluation(results: Sequence) -> Evaluation:
    """``episodes.Played`` results as one ``Evaluation``."""
    n = len(results)
    returns, lengths, sums = np.zeros(n, np.float32), np.zeros(n, np.float32), {}
    for i, (total, steps, metric_sums) in enumerate(results):
        returns[i], lengths[i] = total, steps
        for name, value in metric_sums.items():
            sums.setdefault(name, np.zeros(n, np.float32))[i] = value
    return Evaluation(returns, lengths, sums)


class LocalEnvs:
    """``n`` host envs and the evaluation envs (made at their first episodes), in this process: the serial path,
    and each worker's share. ``evaluate`` plays ``episodes`` [(index into ``policies``, reset key)] in order, one
    policy's consecutive episodes side by side where ``make_env`` makes batches (``episode_groups``);
    ``on_episode(played, episodes)`` hears each, and where ``stop()`` turns true it starts no further episode and
    returns None (evaluation envs start every episode afresh, so a stopped evaluation is simply played again)."""

    def __init__(self, make_env: Callable[[], Any], n: int):
        self.make_env = make_env
        self.envs = [make_env() for _ in range(n)]
        self.states: list | None = None
        self.eval_env = None
        self.eval_batches: dict[int, Any] = {}  # batch size -> a batch env of the evaluation's episodes

    def reset(self, keys: np.ndarray) -> np.ndarray:
        self.states = [env.reset(key) for env, key in zip(self.envs, keys)]
        return np.stack([_f32(s.obs) for s in self.states])

    def step(self, actions: np.ndarray) -> State:
        self.states = [env.step(s, a) for env, s, a in zip(self.envs, self.states, actions)]
        return _stack(self.states)

    def play(self, acts: Sequence[Callable], keys: Sequence) -> list:
        """Episode e of ``acts[e]`` from ``keys[e]``, each summed (``episodes.Played``): side by side on one batch
        env where ``make_env`` makes batches (``episodes.play_lockstep``, the same sums), else one after another."""
        from dspear_jax import episodes  # here: it imports JAX, which a worker loads once it is on the CPU

        if batches(self.make_env):
            if len(keys) not in self.eval_batches:
                self.eval_batches[len(keys)] = self.make_env.make_batch(len(keys))
            return episodes.play_lockstep(self.eval_batches[len(keys)], acts, keys)
        if self.eval_env is None:
            self.eval_env = self.make_env()
        return [episodes.play_episode(self.eval_env, act, key) for act, key in zip(acts, keys)]

    def evaluate(self, policies, episodes, on_episode=None, stop=None) -> Evaluation | None:
        results: list = [None] * len(episodes)
        played = 0
        for group in episode_groups(episodes, batches(self.make_env)):
            sums = self.play([policies[episodes[i][0]].act for i in group], [episodes[i][1] for i in group])
            for i, summed in zip(group, sums):
                results[i] = summed
                played += 1
                if on_episode:
                    on_episode(played, len(episodes))
            if stop and stop() and played < len(episodes):  # polled after every group, the last's too
                return None
        return _evaluation(results)

    def get_state(self) -> list:
        if self.states is None:
            raise ValueError("get_state: reset the envs first (they have no episodes yet)")
        import jax  # only for a JAX env's State, whose arrays are fetched to numpy

        return [env.get_state(s) if hasattr(env, "get_state") else jax.device_get(s)
                for env, s in zip(self.envs, self.states)]

    def set_state(self, states: list) -> None:
        if len(states) != len(self.envs):
            raise ValueError(f"set_state: {len(states)} env states for {len(self.envs)} envs; pass get_state() of "
                             "as many envs")
        self.states = [env.set_state(s) if hasattr(env, "set_state") else s for env, s in zip(self.envs, states)]

    def close(self) -> None:
        self.envs, self.states, self.eval_env, self.eval_batches = [], None, None, {}


class BatchedEnvs(LocalEnvs):
    """``n`` envs as one batched env, ``make_env.make_batch(n)`` (its ``reset(keys[n]) -> obs[n]`` and
    ``step(actions[n]) -> State``), with ``LocalEnvs``' evaluation on a single env from ``make_env()``."""

    def __init__(self, make_env: Callable[[], Any], n: int):
        super().__init__(make_env, 0)
        self.batch = make_env.make_batch(n)

    def reset(self, keys: np.ndarray) -> np.ndarray:
        return self.batch.reset(keys)

    def step(self, actions: np.ndarray) -> State:
        return self.batch.step(actions)

    def get_state(self) -> list:
        return self.batch.get_state()

    def set_state(self, states: list) -> None:
        self.batch.set_state(states)

    def close(self) -> None:
        super().close()
        self.batch = None


def batches(make_env: Callable[[], Any]) -> bool:
    """Whether ``make_env`` also makes batch envs (``make_batch(n)``: ``envs.native.Factory``)."""
    return hasattr(make_env, "make_batch")


def local_envs(make_env: Callable[[], Any], n: int) -> LocalEnvs:
    """``n`` envs in this process: one batch where ``make_env`` makes batches, else one by one."""
    return BatchedEnvs(make_env, n) if n and batches(make_env) else LocalEnvs(make_env, n)


def episode_groups(episodes: Sequence[tuple[int, Any]], together: bool) -> list[list[int]]:
    """The indices of ``episodes`` [(policy index, key)] in the groups played as one: each run of one policy's
    consecutive episodes where ``together`` (envs that batch), else each episode alone. A group is never split by
    the number of workers: a batch env's numbers can differ with its size in the last float bit, so an
    evaluation's numbers stay those of its episodes, however many processes play them."""
    groups: list[list[int]] = []
    for i, (p, _) in enumerate(episodes):
        if together and groups and episodes[groups[-1][-1]][0] == p:
            groups[-1].append(i)
        else:
            groups.append([i])
    return groups


class _Closing:
    banks: list

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class InProcess(_Closing):
    """Every bank's envs in this process (``open_envs`` with ``workers`` ≤ 1)."""

    def __init__(self, make_env: Callable[[], Any], sizes: Sequence[int]):
        self.banks = [local_envs(make_env, n) for n in sizes]

    def close(self) -> None:
        for bank in self.banks:
            bank.close()


def picklable(make_env: Callable[[], Any]) -> bytes:
    """``make_env`` pickled for the workers, or a one-line ValueError saying what to pass instead."""
    try:
        return pickle.dumps(make_env)
    except Exception as err:  # PicklingError, AttributeError (a local object), TypeError: all "not picklable"
        raise ValueError(f"host env workers build their envs from a pickled make_env, and {make_env!r} is not "
                         f"picklable ({type(err).__name__}); pass a module-level function or class, or a "
                         "functools.partial of one, not a lambda or closure") from None


def _serve(conn, recipe: bytes, sizes: list[int]) -> None:
    """A worker: build its envs, then answer the host's requests until "close" or until the host is gone."""
    for stop in (signal.SIGINT, signal.SIGTERM):  # they reach the whole process group; the host closes us
        signal.signal(stop, signal.SIG_IGN)
    os.environ["JAX_PLATFORMS"] = "cpu"  # before anything imports JAX (unpickling make_env may)
    try:
        import jax

        jax.config.update("jax_platforms", "cpu")  # in case it was imported before (by the main module)
        make_env = pickle.loads(recipe)
        banks = [local_envs(make_env, n) for n in sizes]
        player, policies = LocalEnvs(make_env, 0), []
        while True:
            try:
                command, bank, payload = conn.recv()
            except EOFError:  # the host is gone
                return
            if command == "close":
                return
            if command == "reset":
                reply = banks[bank].reset(payload)
            elif command == "step":
                reply = banks[bank].step(payload)
            elif command == "get_state":
                reply = banks[bank].get_state()
            elif command == "set_state":
                reply = banks[bank].set_state(payload)
            elif command == "policies":
                policies, reply = payload, None
            else:  # "episodes": [(policy index, reset key)], played together (LocalEnvs.play)
                reply = player.play([policies[p].act for p, _ in payload], [key for _, key in payload])
            conn.send(("ok", reply))
    except Exception as err:
        message = (str(err).strip().splitlines() or [""])[0][:300]
        try:
            conn.send(("error", f"{type(err).__name__}: {message}"))
        except OSError:
            pass


class WorkerPool(_Closing):
    """``workers`` spawned processes holding every bank's envs, worker w the w-th contiguous slice of each
    (``open_envs`` with ``workers`` ≥ 2). A worker that fails or dies closes the pool and raises a
    ``WorkerError`` naming it; ``close`` (or leaving a ``with`` block) ends every worker."""

    def __init__(self, make_env: Callable[[], Any], sizes: Sequence[int], workers: int):
        if workers < 2:
            raise ValueError(f"WorkerPool: workers must be >= 2 (fewer: InProcess), got {workers}")
        recipe, self._batches = picklable(make_env), batches(make_env)
        context = multiprocessing.get_context("spawn")
        # bounds[b][w]: worker w's slice of bank b.
        self._bounds = [[(int(ix[0]), int(ix[-1]) + 1) if len(ix) else (0, 0)
                         for ix in np.array_split(np.arange(n), workers)] for n in sizes]
        self._conns, self._procs = [], []
        for w in range(workers):
            host_end, worker_end = context.Pipe()
            proc = context.Process(target=_serve, args=(worker_end, recipe, [b[w][1] - b[w][0] for b in self._bounds]),
                                   name=f"host-env-worker-{w}", daemon=True)
            proc.start()
            worker_end.close()  # the worker's end lives in the worker alone, so its death reads as EOF here
            self._conns.append(host_end)
            self._procs.append(proc)
        self.banks = [_PoolBank(self, b) for b in range(len(sizes))]

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def _fail(self, w: int, why: str):
        proc = self._procs[w]
        if why == "died":
            proc.join(5)
            code = proc.exitcode
            why = f"died ({f'killed by signal {-code}' if code is not None and code < 0 else f'exit code {code}'})"
        message = f"host env worker {w} (pid {proc.pid}) {why}"
        self.close()
        raise WorkerError(message)

    def _send(self, w: int, message) -> None:
        try:
            self._conns[w].send(message)
        except OSError:
            self._fail(w, "died")

    def _recv(self, w: int):
        try:
            status, value = self._conns[w].recv()
        except (EOFError, OSError):
            self._fail(w, "died")
        if status == "error":
            self._fail(w, f"failed: {value}")
        return value

    def _scatter(self, bank: int, command: str, array: np.ndarray | list | None) -> list:
        """Each worker's slice of ``array`` (None: nothing) to it, then the replies in worker (so env) order."""
        busy = [(w, lo, hi) for w, (lo, hi) in enumerate(self._bounds[bank]) if hi > lo]
        for w, lo, hi in busy:
            self._send(w, (command, bank, None if array is None else array[lo:hi]))
        return [self._recv(w) for w, _, _ in busy]

    def reset(self, bank: int, keys: np.ndarray) -> np.ndarray:
        return np.concatenate(self._scatter(bank, "reset", np.asarray(keys)))

    def step(self, bank: int, actions: np.ndarray) -> State:
        import jax  # the host's, already loaded: joins the workers' States leaf by leaf

        return jax.tree.map(lambda *parts: np.concatenate(parts), *self._scatter(bank, "step", actions))

    def get_state(self, bank: int) -> list:
        return [state for part in self._scatter(bank, "get_state", None) for state in part]

    def set_state(self, bank: int, states: list) -> None:
        if len(states) != self._bounds[bank][-1][1]:
            raise ValueError(f"set_state: {len(states)} env states for {self._bounds[bank][-1][1]} envs; pass "
                             "get_state() of as many envs")
        self._scatter(bank, "set_state", list(states))

    def evaluate(self, policies, episodes, on_episode=None, stop=None) -> Evaluation | None:
        """``LocalEnvs.evaluate``'s episodes, each group (``episode_groups``: a policy's episodes side by side where
        the envs batch, each episode alone otherwise) on whichever worker is free; results in ``episodes``' order
        (None where ``stop()`` turned true: the groups in play are finished first, so the pipes stay in step)."""
        workers = range(len(self._conns))
        for w in workers:
            self._send(w, ("policies", None, list(policies)))
        for w in workers:
            self._recv(w)
        queue = episode_groups(episodes, self._batches)[::-1]
        busy: dict[int, list[int]] = {}  # worker -> the episodes it plays
        results: list = [None] * len(episodes)

        def hand_out(w):
            if queue and not stopped:
                group = queue.pop()
                self._send(w, ("episodes", None, [episodes[i] for i in group]))
                busy[w] = group

        stopped = False
        for w in workers:
            hand_out(w)
        done = 0
        while busy:
            for conn in multiprocessing.connection.wait([self._conns[w] for w in busy]):
                w = self._conns.index(conn)
                for i, summed in zip(busy.pop(w), self._recv(w)):
                    results[i] = summed
                    done += 1
                    if on_episode:
                        on_episode(done, len(episodes))
                stopped = stopped or bool(stop and done < len(episodes) and stop())
                hand_out(w)
        return None if stopped else _evaluation(results)

    def close(self) -> None:
        """End every worker (asked first, killed after 5 s: workers ignore SIGTERM); idempotent."""
        for conn, proc in zip(self._conns, self._procs):
            if proc.is_alive():
                try:
                    conn.send(("close", None, None))
                except OSError:
                    pass
        for proc in self._procs:
            proc.join(5)
            if proc.is_alive():
                proc.kill()
                proc.join(5)
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []


class _PoolBank:
    """One bank of a ``WorkerPool`` behind ``HostEnvs``' methods."""

    def __init__(self, pool: WorkerPool, bank: int):
        self.pool, self.bank = pool, bank

    def reset(self, keys):
        return self.pool.reset(self.bank, keys)

    def step(self, actions):
        return self.pool.step(self.bank, actions)

    def evaluate(self, policies, episodes, on_episode=None, stop=None):
        return self.pool.evaluate(policies, episodes, on_episode, stop)

    def get_state(self):
        return self.pool.get_state(self.bank)

    def set_state(self, states):
        self.pool.set_state(self.bank, states)


def open_envs(make_env: Callable[[], Any], sizes: Sequence[int], workers: int) -> InProcess | WorkerPool:
    """Host envs: bank b of ``sizes[b]`` envs made by ``make_env``, in this process (``workers`` ≤ 1)
    or spread over ``workers`` spawned processes (``make_env`` must then be picklable). Close it when done."""
    return WorkerPool(make_env, sizes, workers) if workers > 1 else InProcess(make_env, sizes)
