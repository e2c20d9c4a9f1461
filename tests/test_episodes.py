"""dspear_jax.episodes: the evaluation-key rules, a host env's deterministic episode, a JAX env's batch of them."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from dspear_jax import episodes
from tests.pendulum_env import PendulumEnv


def rows(keys) -> list[list[int]]:
    return np.asarray(keys).tolist()


def test_each_evaluator_s_key_rule():
    """The fused lanes split their key, the host loop counts from its chunk's step and the run's index, a policy
    file's evaluation from its seed: the keys committed results were made with."""
    key = jax.random.PRNGKey(7)
    assert rows(episodes.evaluation_keys(key, 3)) == rows(jax.random.split(key, 3))
    assert rows(jax.jit(lambda k: episodes.evaluation_keys(k, 3))(key)) == rows(jax.random.split(key, 3))
    step = 245_000  # 1_000_003 * (step + 1) passes 2**32
    assert rows(episodes.evaluation_keys(2, 3, step=step)) == [
        rows(jax.random.PRNGKey(1_000_003 * (step + 1) + 1_000 * 2 + e)) for e in range(3)]
    assert rows(episodes.evaluation_keys(4, 2)) == [rows(jax.random.PRNGKey(10_000 * 4 + e)) for e in range(2)]


@struct.dataclass
class Tick:
    """A state of ``Ticker``: obs is the step count."""

    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict


class Ticker:
    """A JAX env whose episode is done at step ``last`` (reward 1 a step, metric 2), NaN after: what ends an
    episode, and that nothing after its end is counted."""

    horizon = 6
    observation_size = action_size = 1
    last = 3

    def reset(self, key):
        return Tick(obs=jnp.zeros(1), reward=jnp.float32(0), done=jnp.float32(0), metrics={"m": jnp.float32(0)})

    def step(self, state, action):
        t = state.obs[0] + 1
        after = t > self.last
        return Tick(obs=state.obs + 1, reward=jnp.where(after, jnp.nan, 1.0 + 0 * action[0]),
                    done=(t >= self.last).astype(jnp.float32), metrics={"m": jnp.where(after, jnp.nan, 2.0)})


def test_a_host_episode_yields_each_state_and_stops_at_done_or_its_steps():
    env, act = Ticker(), lambda obs: np.zeros(1, np.float32)
    played = list(episodes.play(env, act, None))
    assert [int(s.obs[0]) for s, _ in played] == [0, 1, 2, 3]  # the reset, then up to the done step
    assert [p.steps for _, p in played] == [0, 1, 2, 3]
    whole = episodes.play_episode(env, act, None)
    assert (whole.total, whole.steps, whole.metric_sums) == (3.0, 3, {"m": 6.0})
    assert whole.total.dtype == np.float32 and whole.metric_sums["m"].dtype == np.float32
    assert [p.steps for _, p in episodes.play(env, act, None, steps=2)] == [0, 1, 2]
    assert [p.steps for _, p in episodes.play(env, act, None, steps=0)] == [0]


def test_a_host_episode_sums_in_float32_step_by_step():
    env = PendulumEnv()
    act = lambda obs: np.tanh(np.asarray(obs)[:1] * 3).astype(np.float32)  # noqa: E731
    states = [s for s, _ in episodes.play(env, act, jax.random.PRNGKey(3))][1:]
    total = np.float32(0)
    for s in states:
        total = np.float32(total + np.float32(float(s.reward)))
    played = episodes.play_episode(env, act, jax.random.PRNGKey(3))
    assert played.steps == len(states) == env.horizon and played.total == total


def test_a_jax_batch_plays_each_episode_as_the_host_does():
    """play_batch's episodes are play_episode's, one at a time (to float rounding: vmapped), each summed to its
    first done and nothing after (Ticker's NaN)."""
    env = PendulumEnv()
    w = jnp.asarray([[0.5], [-1.0], [0.2]])
    keys = episodes.evaluation_keys(5, 3)
    batch = jax.jit(lambda k: episodes.play_batch(env, lambda obs: jnp.tanh(obs @ w), k))(keys)
    alone = [episodes.play_episode(env, lambda obs: np.asarray(jnp.tanh(obs @ w)), k) for k in keys]
    np.testing.assert_allclose(batch.total, [p.total for p in alone], rtol=1e-5)
    np.testing.assert_allclose(batch.metric_sums["upright"], [p.metric_sums["upright"] for p in alone])
    np.testing.assert_array_equal(batch.alive_steps, [p.steps for p in alone])

    ticks = episodes.play_batch(Ticker(), lambda obs: jnp.zeros_like(obs), jnp.zeros((2, 2), jnp.uint32))
    np.testing.assert_array_equal(ticks.total, [3.0, 3.0])
    np.testing.assert_array_equal(ticks.alive_steps, [3.0, 3.0])
    np.testing.assert_array_equal(ticks.alive, [0.0, 0.0])
    np.testing.assert_array_equal(episodes.means(ticks)["m"], [2.0, 2.0])


class TickerBatch:
    """A host batch env of ``n`` tickers: env e's episode is done at step ``keys[e][1] % 4 + 1``, rewards
    obs-driven actions, then restarts with NaN reward and metric: what ends each episode of a lockstep, and that
    nothing after its end is counted."""

    horizon = 6

    def __init__(self, n: int):
        self.n = n

    def reset(self, keys):
        self.last = np.asarray(keys)[:, 1] % 4 + 1
        self.t, self.ended = np.zeros(self.n), np.zeros(self.n, bool)
        return self.t[:, None].astype(np.float32)

    def step(self, actions):
        self.t += 1
        done = (self.t >= self.last) & ~self.ended
        reward = np.where(self.ended, np.nan, actions[:, 0] + self.t).astype(np.float32)
        metric = np.where(self.ended, np.nan, 2 * self.t).astype(np.float32)
        self.ended |= done
        return Tick(obs=self.t[:, None].astype(np.float32), reward=reward, done=done.astype(np.float32),
                    metrics={"m": metric})


class TickerAlone:
    """One ``TickerBatch`` env behind the State contract that ``play_episode`` steps."""

    horizon = TickerBatch.horizon

    def reset(self, key):
        self.batch = TickerBatch(1)
        obs = self.batch.reset(np.asarray(key)[None])
        return Tick(obs=obs[0], reward=np.float32(0), done=np.float32(0), metrics={})

    def step(self, state, action):
        out = self.batch.step(np.asarray(action)[None])
        return Tick(obs=out.obs[0], reward=out.reward[0], done=out.done[0], metrics={"m": out.metrics["m"][0]})


def test_a_lockstep_plays_each_episode_as_play_episode_does():
    """Episodes of their own policies and lengths side by side: each one's sums, steps and dtypes are those of
    play_episode alone, nothing after its first done counted (the NaNs), and the batch stops once all are done."""
    keys = [np.array([0, k], np.uint32) for k in (0, 2, 1, 3)]  # done at steps 1, 3, 2, 4
    acts = [lambda obs, w=w: np.asarray([w * obs[0]], np.float32) for w in (0.5, -1.0, 0.25, 2.0)]
    batch = TickerBatch(4)
    together = episodes.play_lockstep(batch, acts, keys)
    alone = [episodes.play_episode(TickerAlone(), act, key) for act, key in zip(acts, keys)]
    assert [p.steps for p in together] == [1, 3, 2, 4] and batch.t[0] == 4
    assert together == alone
    assert all(p.total.dtype == np.float32 and p.metric_sums["m"].dtype == np.float32 for p in together)
    with pytest.raises(ValueError, match="one policy and one key per env"):
        episodes.play_lockstep(TickerBatch(3), acts, keys)
