"""dspear_jax.group.Group: several algorithms' runs stepped as one environment batch give each run its result alone."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dspear_jax import algorithms, group, lanes, train
from tests.pendulum_env import PendulumEnv

ENV = PendulumEnv()
TC = train.TrainConfig(total_steps=400, warmup_steps=64, envs_per_seed=2, eval_every=100, eval_episodes=3)


def trainer(algo: str, tc: train.TrainConfig = TC, env=ENV) -> train.Trainer:
    config = algorithms.get(algo)
    config = dataclasses.replace(config, hidden=(16, 16),
                                 replay=dataclasses.replace(config.replay, batch_size=32))
    return train.make_train(config, tc, env)


TRAINERS = {"dspear": trainer("dspear"), "ddpg": trainer("ddpg")}


def sequential_evaluation(t: train.Trainer, ts, key):
    """The oracle, written apart from the library's lanes: ``eval_episodes`` deterministic episodes stepped
    ``horizon`` times after each other; (returns, per-episode mean of each metric over the alive steps)."""
    episodes = t.train_config.eval_episodes
    state = jax.vmap(t.env.reset)(jax.random.split(key, episodes))

    def one(carry, _):
        state, alive, total = carry
        state = jax.vmap(t.env.step)(state, t.act(ts, state.obs, key, True))
        return (state, alive * (1.0 - state.done), total + alive * state.reward), (state.metrics, alive)

    ones = jnp.ones(episodes)
    (_, _, returns), (metrics, was_alive) = jax.lax.scan(one, (state, ones, 0 * ones), None, length=t.env.horizon)
    return returns, jax.tree.map(lambda m: jnp.sum(m * was_alive, 0) / jnp.sum(was_alive, 0), metrics)


def init(t: train.Trainer, seeds: list[int]):
    return jax.vmap(t.init)(jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds)))


def one(tree):
    return jax.tree.map(lambda x: x[None], tree)


def only(tree):
    return jax.tree.map(lambda x: x[0], tree)


def alone_and_together(n_runs: dict[str, int], n_steps: int):
    runs = {a: init(t, list(range(10 * i, 10 * i + n_runs[a]))) for i, (a, t) in enumerate(TRAINERS.items())}
    together_group = group.Group(TRAINERS)
    together = jax.jit(together_group.train_steps, static_argnums=2)(runs, jnp.int32(0), n_steps)
    # Each algorithm alone: a group of that algorithm only, each run vmapped alone.
    alone = {a: jax.jit(jax.vmap(lambda r, s, a=a, t=t: only(group.Group({a: t}).train_steps({a: one(r)}, s, n_steps)),
                                 in_axes=(0, None)))(runs[a], jnp.int32(0))
             for a, t in TRAINERS.items()}
    alone = {a: (r[a], m[a], ret[a]) for a, (r, m, ret) in alone.items()}
    return alone, together


@pytest.mark.parametrize("n_runs", [{"dspear": 2, "ddpg": 2},
                                    pytest.param({"dspear": 1, "ddpg": 3}, marks=pytest.mark.slow)],
                         ids=["stacked", "concatenated"])  # concatenated: the same comparison, another layout
def test_warmup_steps_together_equal_each_algorithm_alone_exactly(n_runs):
    """All warm-up: actions and env resets depend on the keys alone, so actions and the physics state match bit
    for bit (observations, cos/sin of the angle, to rounding: XLA vectorises them by batch size)."""
    alone, (runs, _, returns) = alone_and_together(n_runs, TC.warmup_steps)
    for a in TRAINERS:
        run_alone, _, returns_alone = alone[a]
        np.testing.assert_array_equal(run_alone.buffer.data.action, runs[a].buffer.data.action)
        for x, y in zip(jax.tree.leaves(run_alone.env_state.physics), jax.tree.leaves(runs[a].env_state.physics)):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_allclose(run_alone.buffer.data.obs, runs[a].buffer.data.obs, rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(returns_alone[1], returns[a][1])
        assert runs[a].step.shape == (n_runs[a],)


def test_updates_together_match_each_algorithm_alone():
    """Past warm-up a few updates each: the same learners to float rounding (vmapped matmuls round differently)."""
    alone, (runs, metrics, _) = alone_and_together({"dspear": 2, "ddpg": 2}, TC.warmup_steps + 8)
    for a in TRAINERS:
        run_alone, metrics_alone, _ = alone[a]
        for x, y in zip(jax.tree.leaves(run_alone.learner.actor_params), jax.tree.leaves(runs[a].learner.actor_params)):
            np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(metrics_alone["critic_loss"], metrics[a]["critic_loss"], rtol=1e-4)
        assert float(jnp.max(jnp.abs(metrics[a]["critic_loss"]))) > 0  # updates did happen


def test_evaluate_together_equals_each_alone_and_the_sequential_oracle():
    runs = {a: init(t, [1, 2]) for a, t in TRAINERS.items()}
    keys = {a: jax.random.split(jax.random.PRNGKey(7), 2) for a in TRAINERS}
    together = group.Group(TRAINERS).evaluate({a: r.learner for a, r in runs.items()}, keys)
    for a, t in TRAINERS.items():
        oracle = jax.vmap(lambda ts, k, t=t: sequential_evaluation(t, ts, k))
        alone = group.Group({a: t}).evaluate({a: runs[a].learner}, {a: keys[a]})[a]
        for returns, metrics in (alone, oracle(runs[a].learner, keys[a])):
            np.testing.assert_allclose(returns, together[a][0], rtol=1e-5)
            np.testing.assert_allclose(metrics["upright"], together[a][1]["upright"], rtol=1e-5)
        assert together[a][0].shape == (2, TC.eval_episodes)


def test_chunk_logs_every_algorithm_batched_over_its_runs():
    runs = {a: init(t, [0, 1, 2]) for a, t in TRAINERS.items()}
    runs, done, current = jax.jit(group.Group(TRAINERS).chunk)(runs, jnp.int32(0))
    for a in TRAINERS:
        assert current[a].eval_returns.shape == (3, TC.eval_episodes)
        assert current[a].finite.shape == (3,) and bool(jnp.all(current[a].finite))
        np.testing.assert_array_equal(current[a].step, [TC.eval_every] * 3)
        np.testing.assert_array_equal(done[a].step, [0] * 3)  # no evaluation has finished yet


def test_a_chunk_summary_is_one_function_in_a_computation_and_on_the_host():
    """train.summarise and train.chunk_log: the fused computation's (jnp, iterations on axis 0) and the host loop's
    (numpy, axis 1) give one log: the metrics averaged over the updates alone, NaN for no finished episode, a run
    with a non-finite parameter flagged."""
    rng = np.random.default_rng(0)
    n_iterations, n_runs = 12, 3
    trained = np.arange(n_iterations)[:, None] >= np.array([4, 4, 12])  # run 2 never trains
    stats = ({"critic_loss": rng.normal(size=(n_iterations, n_runs)).astype(np.float32)}, trained,
             (rng.normal(size=(n_iterations, n_runs)).astype(np.float32),
              (np.arange(n_iterations)[:, None] % 5 == 4) * np.array([1.0, 1.0, 0.0], np.float32),
              np.ones((n_iterations, n_runs), np.float32)))
    params = {"w": np.ones((n_runs, 2, 2), np.float32), "b": np.array([[0.0], [np.nan], [0.0]], np.float32)}
    no_eval = np.zeros((n_runs, 2), np.float32)
    fused = jax.jit(lambda s: train.chunk_log(jnp.full(n_runs, 12), train.summarise(s, axis=0), params,
                                              no_eval, {}))(stats)
    host = train.chunk_log(np.full(n_runs, 12), train.summarise(jax.tree.map(lambda x: np.moveaxis(x, 0, 1), stats),
                                                                axis=1, xp=np), params, no_eval, {}, xp=np)
    for log in (fused, host):
        np.testing.assert_allclose(log.metrics["critic_loss"], [stats[0]["critic_loss"][4:, 0].mean(),
                                                                stats[0]["critic_loss"][4:, 1].mean(), 0.0],
                                   rtol=1e-6)
        np.testing.assert_array_equal(np.isnan(log.train_return), [False, False, True])
        np.testing.assert_array_equal(log.finite, [True, False, True])
        np.testing.assert_array_equal(log.train_diverged, [n_iterations] * n_runs)
    np.testing.assert_allclose(host.train_return, fused.train_return, rtol=1e-6)
    assert isinstance(host.train_return, np.ndarray) and isinstance(fused.train_return, jax.Array)


def test_pipelined_evaluation_equals_the_sequential_one_and_drain_finishes_the_rest():
    """K=2: 50 iterations a chunk, horizon 100, so L=2 lanes. Chunk 0's evaluation, run in a lane during chunks 1
    and 2, returns what the sequential evaluation of the policy after chunk 0 returns; drain finishes 1 and 2."""
    t = trainer("sac")
    assert t.lanes == 2
    alone = group.Group({"sac": t})  # the run alone: a group of one
    chunk = jax.jit(lambda r, s: only(tuple(d["sac"] for d in alone.chunk({"sac": one(r)}, s))))
    drain = jax.jit(lambda r: only(tuple(d["sac"] for d in alone.drain({"sac": one(r)}))))
    evaluate = jax.jit(lambda ts, k: sequential_evaluation(t, ts, k))
    run = t.init(jax.random.PRNGKey(5))
    reference, logged = {}, {}
    for c in range(3):
        run, done, current = chunk(run, jnp.int32(c * TC.eval_every))
        lane = c % t.lanes  # the lane chunk c's evaluation started in: the policy now, the lane's key
        reference[int(current.step)] = evaluate(run.learner, run.evals.key[lane])
        if int(done.step):
            logged[int(done.step)] = done
    assert list(logged) == [100]  # chunk 0's, completed at the end of chunk 2
    run, drained = drain(run)
    assert sorted(int(s) for s in drained.step) == [200, 300]
    for i in range(t.lanes):
        logged[int(drained.step[i])] = jax.tree.map(lambda x, i=i: x[i], drained)
    for step, (returns, metrics) in reference.items():
        np.testing.assert_allclose(logged[step].eval_returns, returns, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(logged[step].eval_metrics["upright"], metrics["upright"], rtol=1e-5, atol=1e-6)
        assert float(jnp.std(returns)) > 0  # distinct episodes, not one repeated
    # The learner side of each log is its own chunk's, kept while its evaluation ran.
    assert np.isfinite(float(logged[300].metrics["critic_loss"])) and float(logged[300].metrics["critic_loss"]) > 0
    run, again = drain(run)
    np.testing.assert_array_equal(again.step, [0, 0])  # drained lanes are empty


def test_reports_from_inside_a_chunk_change_nothing():
    """A chunk run as blocks of 10 iterations, the host told after each, computes what the plain scan does
    (warm-up, then updates from step 64)."""
    heard = []
    runs = {"dspear": jax.vmap(TRAINERS["dspear"].init)(jax.random.split(jax.random.PRNGKey(0), 2))}
    plain = jax.jit(group.Group({"dspear": TRAINERS["dspear"]}).chunk)(runs, jnp.int32(0))
    told = jax.jit(group.Group({"dspear": TRAINERS["dspear"]}, on_steps=heard.append, report_every=10).chunk)(
        runs, jnp.int32(0))
    jax.tree.map(np.testing.assert_array_equal, told, plain)
    assert [int(s) for s in heard] == [20, 40, 60, 80, 100]  # K = 2: 20 steps per block of 10 iterations
    with pytest.raises(ValueError, match="must divide"):
        jax.eval_shape(group.Group({"dspear": TRAINERS["dspear"]}, on_steps=print, report_every=7).chunk,
                       runs, jnp.int32(0))


def test_group_needs_one_train_config_and_one_env():
    with pytest.raises(ValueError, match="another train config or environment"):
        group.Group({"a": trainer("sac"), "b": trainer("sac", dataclasses.replace(TC, eval_episodes=2))})
    with pytest.raises(ValueError, match="another train config or environment"):
        group.Group({"a": trainer("sac"), "b": trainer("sac", env=PendulumEnv())})
    with pytest.raises(ValueError, match="no trainers"):
        group.Group({})


class CountingEnv(PendulumEnv):
    """The pendulum, counting how often its ``step`` is traced into a computation."""

    traced = 0

    def step(self, state, action):
        CountingEnv.traced += 1
        return super().step(state, action)


def test_a_chunk_of_several_algorithms_traces_one_env_step():
    """The structure the speed rests on: one (batched) env step per iteration for every algorithm, evaluation
    lanes included, and none after the iterations (before: one per algorithm, and again per evaluation)."""
    env = CountingEnv()
    three = group.Group({a: trainer(a, env=env) for a in ("dspear", "sac", "td3")})
    runs = {a: jax.eval_shape(lambda t=t: init(t, [0, 1])) for a, t in three.trainers.items()}
    CountingEnv.traced = 0
    jax.jit(three.chunk).lower(runs, jnp.int32(0))
    assert CountingEnv.traced == 1
    CountingEnv.traced = 0
    jax.jit(three.drain).lower(runs)
    assert CountingEnv.traced == 1


def test_a_done_lane_ignores_what_its_envs_do_after_its_horizon():
    t = trainer("sac")
    evals = t.init(jax.random.PRNGKey(0)).evals  # every lane empty: done
    evals = evals.replace(steps=evals.steps.at[0].set(0), alive=evals.alive.at[0].set(1.0))  # lane 0 running
    nan = evals.env_state.replace(reward=jnp.full_like(evals.env_state.reward, jnp.nan),
                                  metrics={m: jnp.full_like(v, jnp.nan) for m, v in evals.env_state.metrics.items()})
    out = lanes.advance(evals, nan, t.env.horizon)
    assert bool(jnp.all(jnp.isnan(out.total[0])))  # a running lane counts its step
    for field in (out.total, out.alive_steps, out.metric_sums["upright"]):
        np.testing.assert_array_equal(field[1:], 0.0)  # done lanes: untouched
    np.testing.assert_array_equal(out.steps, [1] + [t.env.horizon] * (t.lanes - 1))


class PendulumWithEmptyArrays(PendulumEnv):
    """The pendulum whose state, like MJX's, carries zero-size arrays (MJX data has several)."""

    def reset(self, key):
        state = super().reset(key)
        return state.replace(info={**state.info, "empty": jnp.zeros((3, 0))})

    def step(self, state, action):
        state = super().step(state, action)
        return state.replace(info={**state.info, "empty": jnp.zeros((3, 0))})


def test_a_chunk_with_lanes_handles_zero_size_state_arrays():
    """Regression: joining the lanes to the training envs reshaped with -1, undefined for a zero-size array, so
    the fused computation could not even be traced for MJX Lift (found by --dry-run)."""
    env = PendulumWithEmptyArrays()
    t = trainer("dspear", env=env)
    runs = {"dspear": init(t, [0, 1])}
    runs, _, log = jax.jit(group.Group({"dspear": t}).chunk)(runs, jnp.int32(0))
    assert runs["dspear"].env_state.info["empty"].shape == (2, TC.envs_per_seed, 3, 0)
    assert runs["dspear"].evals.env_state.info["empty"].shape == (2, t.lanes, TC.eval_episodes, 3, 0)
    assert np.all(np.asarray(log["dspear"].step) == TC.eval_every)


class FlaggingPendulum(PendulumEnv):
    """The pendulum reporting metrics["diverged"] = 1 wherever the action's torque is positive (a stand-in for an
    env whose simulation diverged and restarted), so the count has an oracle: the stored actions."""

    def step(self, state, action):
        out = super().step(state, action)
        return out.replace(metrics={**out.metrics, "diverged": (action[0] > 0).astype(jnp.float32)})

    def reset(self, key):
        out = super().reset(key)
        return out.replace(metrics={**out.metrics, "diverged": jnp.float32(0)})


def test_diverged_training_steps_are_counted_per_chunk():
    t = trainer("sac", env=FlaggingPendulum())
    runs = {"sac": init(t, [0, 1])}
    chunk = jax.jit(group.Group({"sac": t}).chunk)
    for start in (0, TC.eval_every):  # a warm-up chunk, then one that learns
        runs, _, current = chunk(runs, jnp.int32(start))
        actions = np.asarray(runs["sac"].buffer.data.action[:, start:start + TC.eval_every, 0])
        np.testing.assert_array_equal(current["sac"].train_diverged, (actions > 0).sum(1))
        assert 0 < current["sac"].train_diverged.min() < TC.eval_every
