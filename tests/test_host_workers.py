"""Host envs over worker processes (dspear_jax.host_workers): the same numbers as in process, clear failures, no
processes left behind. The pendulum stands in for robosuite (a module-level class: picklable for spawn)."""
import dataclasses
import multiprocessing
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dspear_jax import algorithms, host_loop, host_workers, loop, runner, train
from tests.pendulum_env import PendulumEnv

# Three runs of one env each over two workers: slices of 2 and 1 envs; 3 x 2 evaluation episodes handed out.
TC = train.TrainConfig(total_steps=300, warmup_steps=100, envs_per_seed=1, eval_every=100, eval_episodes=2)


def sac():
    c = algorithms.get("sac")
    return {"sac": dataclasses.replace(c, hidden=(16, 16), replay=dataclasses.replace(c.replay, batch_size=16))}


class DyingPendulum(PendulumEnv):
    """Its worker process exits with status 7 at the first step."""

    def step(self, state, action):
        os._exit(7)


class FailingPendulum(PendulumEnv):
    def step(self, state, action):
        raise ValueError("the pendulum broke\nsecond line")


class Still:
    """A policy of no torque (module-level: picklable for the workers)."""

    def act(self, obs):
        return np.zeros(1, np.float32)


def no_children_left():
    assert multiprocessing.active_children() == []


def test_workers_train_and_evaluate_exactly_as_in_process():
    """Env stepping is deterministic given the actions, and an episode depends on its policy and key alone, so 2
    workers log what one process logs, bit for bit (training returns, updates, evaluation returns and metrics)."""
    logs = {}
    for workers in (0, 2):
        stepped = runner.HostSteppedRunner(sac(), TC, PendulumEnv, seeds=[0, 1, 2], workers=workers)
        logs[workers] = loop.train(stepped).logs["sac"]
        no_children_left()
    assert len(logs[0]) == len(logs[2]) == 3
    for alone, spread in zip(logs[0], logs[2]):
        for field in ("step", "eval_returns", "train_return", "train_diverged", "finite"):
            np.testing.assert_array_equal(getattr(spread, field), getattr(alone, field), err_msg=field)
        for name in alone.metrics:
            np.testing.assert_array_equal(spread.metrics[name], alone.metrics[name], err_msg=name)
        np.testing.assert_array_equal(spread.eval_metrics["upright"], alone.eval_metrics["upright"])
    assert np.asarray(logs[0][-1].eval_returns).shape == (3, 2)
    assert len({tuple(np.asarray(r)) for r in logs[0][-1].eval_returns}) == 3  # each run its own policy


def test_a_dying_worker_is_named_in_one_line_and_no_process_is_left():
    pool = host_workers.open_envs(DyingPendulum, [3], workers=2)
    assert isinstance(pool, host_workers.WorkerPool)
    pool.banks[0].reset(np.zeros((3, 2), np.uint32))
    with pytest.raises(host_workers.WorkerError, match=r"^host env worker \d \(pid \d+\) died \(exit code 7\)$"):
        pool.banks[0].step(np.zeros((3, 1), np.float32))
    no_children_left()


def test_a_failing_env_reports_the_error_and_train_closes_the_workers():
    stepped = runner.HostSteppedRunner(sac(), TC, FailingPendulum, seeds=[0, 1], workers=2)
    with pytest.raises(host_workers.WorkerError) as err:
        loop.train(stepped)
    assert str(err.value).startswith("host env worker 0 (pid ")
    assert str(err.value).endswith("failed: ValueError: the pendulum broke")
    no_children_left()


def test_train_closes_the_workers_when_a_callback_raises():
    def stop(report):
        raise KeyboardInterrupt

    stepped = runner.HostSteppedRunner(sac(), TC, PendulumEnv, seeds=[0, 1], workers=2)
    with pytest.raises(KeyboardInterrupt):
        loop.train(stepped, progress_fn=stop)
    no_children_left()


def test_workers_need_a_picklable_make_env():
    with pytest.raises(ValueError, match="not picklable .* not a lambda"):
        runner.HostSteppedRunner(sac(), TC, lambda: PendulumEnv(), seeds=[0], workers=2)
    with pytest.raises(ValueError, match="workers must be an int >= 0"):
        runner.HostSteppedRunner(sac(), TC, PendulumEnv, seeds=[0], workers=-1)


def test_choosing_actions_returns_no_replay():
    """Regression: the host loop's jitted action choice returned the whole RunState without donating it, so XLA
    copied every run's replay at every iteration (3.5x slower at 250,000 slots). Only keys and actions come out."""
    stepped = runner.HostSteppedRunner(sac(), TC, PendulumEnv, seeds=[0, 1], workers=0)
    try:
        runs, host = stepped.init()["sac"], stepped.host
        key, action = jax.eval_shape(host._choose["sac"], runs, runs.env_state, jnp.int32(0))
        assert key.shape == runs.key.shape and action.shape == (2, TC.envs_per_seed, PendulumEnv.action_size)
    finally:
        stepped.close()


def test_the_host_loop_opens_steps_and_closes_its_own_envs():
    """HostLoop owns its banks, one per algorithm: opened once however often asked, their states out and back in
    continue every env exactly, closed (workers ended) and opened afresh."""
    td3 = algorithms.get("td3")
    configs = {**sac(), "td3": dataclasses.replace(td3, hidden=(16, 16),
                                                   replay=dataclasses.replace(td3.replay, batch_size=16))}
    trainers = {a: train.make_train(c, TC, PendulumEnv(), host_stepped=True) for a, c in configs.items()}
    host = host_loop.HostLoop(trainers, n_runs=2, make_env=PendulumEnv, workers=2)
    try:
        host.open()
        banks = dict(host.banks)
        host.open()
        assert list(host.banks) == ["sac", "td3"] and all(host.banks[a] is banks[a] for a in banks)
        runs = host.start({a: jax.vmap(t.init)(jax.random.split(jax.random.PRNGKey(0), 2))
                           for a, t in trainers.items()}, jax.random.PRNGKey(1))
        np.testing.assert_array_equal(runs["sac"].env_state, runs["td3"].env_state)  # the same resets
        saved = host.env_states()
        actions = np.full((2, 1), 0.5, np.float32)
        expected = host.banks["sac"].step(actions).obs
        host.set_env_states(saved)
        np.testing.assert_array_equal(host.banks["sac"].step(actions).obs, expected)
        host.close()
        assert host.banks == {}
        no_children_left()
        host.open()
        host.set_env_states(saved)
        np.testing.assert_array_equal(host.banks["sac"].step(actions).obs, expected)
    finally:
        host.close()
    no_children_left()


def test_env_states_move_between_this_process_and_workers_whatever_their_count():
    """A bank's get_state in this process, set_state into 2 workers (slices of 2 and 1 envs) and back: every env
    steps on as if it had never moved. An evaluation asked to stop returns None after the episodes in play, and
    the workers answer in step afterwards."""
    moves = np.random.default_rng(0).uniform(-2, 2, (8, 3, 1)).astype(np.float32)
    here = host_workers.open_envs(PendulumEnv, [3], workers=0).banks[0]
    here.reset(np.asarray(jax.random.split(jax.random.PRNGKey(0), 3)))
    for a in moves[:3]:
        here.step(a)
    with host_workers.open_envs(PendulumEnv, [3], workers=2) as pool:
        there = pool.banks[0]
        there.reset(np.zeros((3, 2), np.uint32))
        there.set_state(here.get_state())
        for a in moves[3:6]:
            np.testing.assert_array_equal(there.step(a).obs, here.step(a).obs)
        back = host_workers.open_envs(PendulumEnv, [3], workers=0).banks[0]
        back.set_state(there.get_state())
        episodes = [(0, np.asarray(jax.random.PRNGKey(e))) for e in range(6)]
        assert there.evaluate([Still()], episodes, stop=lambda: True) is None
        for a in moves[6:]:
            expected = here.step(a).obs
            np.testing.assert_array_equal(back.step(a).obs, expected)
            np.testing.assert_array_equal(there.step(a).obs, expected)
    no_children_left()


def test_a_chunk_resumed_from_a_checkpoint_reuses_the_compiled_computations(tmp_path):
    """A chunk stopped at a safe point and continued from what a checkpoint gives back (the runs restored, the
    pending action as numpy) lowers no computation again: every argument keeps the runs' placement. It lowered two
    (``record`` among them: a learner compile per resume), the restored observations committed to the device and
    the action not, where a fresh chunk passes the reverse."""
    from jax import monitoring

    from dspear_jax import checkpoint

    lowered = []
    monitoring.register_event_duration_secs_listener(
        lambda name, secs, **kw: lowered.append(name) if "jaxpr_to_mlir_module" in name else None)
    stepped = runner.HostSteppedRunner(sac(), TC, PendulumEnv, seeds=[0, 1], workers=0)
    try:
        host = stepped.host
        runs = host.start(stepped.init(), jax.random.PRNGKey(0))["sac"]
        runs, progress = host.train_from("sac", runs, 0, 100, host_loop.Progress(),
                                         safe_point=lambda r, p: p.iterations == 3)
        assert progress.iterations == 3 and lowered  # the fresh chunk lowered its computations
        checkpoint.save(str(tmp_path / "ckpt"), runs, {})
        restored, _ = checkpoint.restore(str(tmp_path / "ckpt"), runs)
        lowered.clear()
        host.train_from("sac", restored, 0, 100, jax.device_get(progress))
        assert lowered == []
    finally:
        stepped.close()
