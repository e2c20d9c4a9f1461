"""The update step of every algorithm: jit/vmap, no recompiles, seed independence, the pieces it wires
together (target, priorities, IS weights, policy delay), the policy, and learning for real on a pendulum."""
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests import pendulum
from dspear_jax import algorithms, learners, losses, networks, replay
from dspear_jax.transition import Transition

OBS, ACT = 4, 2


def small(config: learners.LearnerConfig, **changes) -> learners.LearnerConfig:
    """``config`` with tiny networks and buffer, so each compile is a few seconds on CPU."""
    rc = dataclasses.replace(config.replay, capacity=256, batch_size=32, n_cv=64)
    return dataclasses.replace(config, hidden=(16, 16), replay=rc, **changes)


# Set-up runs eagerly: JAX caches each small op's executable by shape, so after the first algorithm the others'
# set-up is nearly free, where a jitted set-up would compile a new computation for every config.
def init_state(config: learners.LearnerConfig, key) -> learners.TrainState:
    return learners.init_train_state(config, OBS, ACT, key)


def filled_replay(config: learners.LearnerConfig, key) -> replay.ReplayState:
    """A full buffer of random transitions (20% terminal, 20% truncated) with spread-out stored |δ|."""
    n = config.replay.capacity
    k = jax.random.split(key, 7)
    batch = Transition(
        obs=jax.random.normal(k[0], (n, OBS)),
        action=jax.random.uniform(k[1], (n, ACT), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (n,)),
        next_obs=jax.random.normal(k[3], (n, OBS)),
        terminal=(jax.random.uniform(k[4], (n,)) < 0.2).astype(jnp.float32),
        truncated=(jax.random.uniform(k[5], (n,)) < 0.2).astype(jnp.float32),
    )
    rs = replay.add(replay.init(config.replay, jax.tree.map(lambda x: x[0], batch)), batch)
    return replay.set_priorities(rs, jnp.arange(n), jax.random.uniform(k[6], (n,), minval=0.01, maxval=2.0))


def seeds_batch(config, seeds):
    """Per-seed train states and replay states (same buffer contents) stacked on a leading seed axis."""
    def stack(trees):
        return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)

    ts = stack([init_state(config, jax.random.key(s)) for s in seeds])
    rs = stack([filled_replay(config, jax.random.key(99))] * len(seeds))
    return ts, rs, jnp.stack([jax.random.key(1000 + s) for s in seeds])


class Counted:
    """A jitted function plus a count of how often Python traced it (each trace precedes a compile)."""

    def __init__(self, fn):
        self.traces = 0

        def traced(*args):
            self.traces += 1
            return fn(*args)

        self.jitted = jax.jit(traced)

    def __call__(self, *args):
        return self.jitted(*args)


@functools.cache
def vmapped_update(name):
    return Counted(jax.vmap(learners.make_update(small(algorithms.get(name)))))


@functools.cache
def single_update(name):
    return Counted(learners.make_update(small(algorithms.get(name))))


@pytest.mark.parametrize("name", algorithms.names())
def test_update_runs_vmapped_under_jit_without_recompiling_and_seeds_differ(name):
    config = small(algorithms.get(name))
    ts, rs, keys = seeds_batch(config, (0, 1, 2))
    update = vmapped_update(name)
    ts1, rs1, metrics = update(ts, rs, keys)
    ts2, rs2, metrics2 = update(ts1, rs1, keys)
    assert update.traces == 1 and update.jitted._cache_size() == 1  # the second call reused the computation

    assert set(metrics) == {"critic_loss", "actor_loss", "alpha", "entropy", "lam", "cv",
                            "td_critic", "td_actor", "q_mean"}
    for key, value in metrics2.items():
        assert value.shape == (3,), key
        if not (key == "entropy" and config.actor == "deterministic"):
            assert jnp.all(jnp.isfinite(value)), (key, value)
    np.testing.assert_array_equal(ts2.step, [2, 2, 2])
    # Seeds differ: different initial networks and keys give different losses and parameters.
    assert len(set(np.asarray(metrics["critic_loss"]).tolist())) == 3
    kernel = jax.tree.leaves(ts2.critic_params)[0]
    assert not jnp.allclose(kernel[0], kernel[1])
    # Priorities were written back: the stored |δ| changed.
    assert not jnp.allclose(rs1.td_abs, rs.td_abs)


@pytest.mark.parametrize("name", ["dspear", "td3"])  # stochastic actor + prioritised replay; delayed deterministic
def test_one_seed_alone_equals_the_same_seed_inside_a_vmapped_batch(name):
    config = small(algorithms.get(name))
    ts, rs, keys = seeds_batch(config, (0, 1, 2))
    batched = (ts, rs, keys)
    alone = jax.tree.map(lambda x: x[1], batched)
    for _ in range(2):  # two steps, so TD3's delayed and non-delayed branches are both compared
        batched = vmapped_update(name)(*batched)[:2] + (keys,)
        alone = single_update(name)(*alone)[:2] + (alone[2],)
    # Not bit-for-bit on CPU: XLA fuses the batched matmuls differently (measured: relative 2e-7).
    want = jax.tree.map(lambda x: x[1], batched[:2])
    for got, want in zip(jax.tree.leaves(alone[:2]), jax.tree.leaves(want)):
        if jnp.issubdtype(got.dtype, jax.dtypes.prng_key):
            got, want = jax.random.key_data(got), jax.random.key_data(want)
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    assert single_update(name).traces == 1


def test_update_wires_target_priorities_weights_and_policy_delay():
    """A TD3 learner (twin critics, delay 2, target noise off so the target is deterministic) on D-SPEAR's
    prioritised replay with importance weights: every piece is recomputed here from the networks."""
    config = small(algorithms.get("td3"), target_noise=0.0)
    config = dataclasses.replace(config, replay=dataclasses.replace(
        small(algorithms.get("dspear")).replay, importance_weights=True))
    ts, rs, key = init_state(config, jax.random.key(0)), filled_replay(config, jax.random.key(1)), jax.random.key(2)
    update = jax.jit(learners.make_update(config))
    new_ts, new_rs, metrics = update(ts, rs, key)

    @jax.jit
    def recomputed(ts, new_ts, rs):
        out = replay.sample(rs, jax.random.split(key, 3)[0])  # the update draws its batches from this sub-key
        actor, critics = networks.DeterministicActor(config.hidden, ACT), networks.Critics(config.hidden, 2)
        cb, ab = out.critic, out.actor
        next_action = actor.apply(ts.target_actor_params, cb.next_obs)
        next_qs = critics.apply(ts.target_critic_params, cb.next_obs, next_action)
        target = losses.sac_target(cb.reward, cb.terminal, next_qs, 0.0, 0.0, config.gamma)
        qs = critics.apply(ts.critic_params, cb.obs, cb.action)
        critic_loss, td = losses.critic_loss(qs, target, out.critic_weight, "mse", config.huber_delta)
        # The actor loss is the weighted −Q_1 of the updated critics on the actor batch.
        q_first = critics.apply(new_ts.critic_params, ab.obs, actor.apply(ts.actor_params, ab.obs))[0]
        actor_loss = losses.deterministic_actor_loss(q_first, out.actor_weight)
        return out, critic_loss, td, actor_loss

    out, critic_loss, td, actor_loss = recomputed(ts, new_ts, rs)
    assert not jnp.allclose(out.critic_weight, 1.0) and not jnp.allclose(out.actor_weight, 1.0)
    np.testing.assert_allclose(metrics["critic_loss"], critic_loss / 2, rtol=1e-5)
    # Written back: max over the twin critics of |δ| (duplicates carry equal δ: the target is deterministic).
    np.testing.assert_allclose(new_rs.td_abs[out.critic_idx], jnp.max(jnp.abs(td), axis=0), rtol=1e-5)
    np.testing.assert_allclose(metrics["td_actor"], jnp.mean(rs.td_abs[out.actor_idx]), rtol=1e-6)
    np.testing.assert_allclose(metrics["actor_loss"], actor_loss, rtol=1e-5)

    # Policy delay 2: step 0 moves actor and targets; step 1 moves only the critics.
    def moved(a, b):
        return not all(jnp.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

    later_ts, _, _ = update(new_ts, new_rs, jax.random.key(3))
    for field in ("actor_params", "target_actor_params", "target_critic_params", "critic_params"):
        assert moved(getattr(ts, field), getattr(new_ts, field)), field
        assert moved(getattr(new_ts, field), getattr(later_ts, field)) == (field == "critic_params"), field


def test_init_train_state():
    sac = init_state(small(algorithms.get("sac")), jax.random.key(0))
    assert sac.target_actor_params is None and int(sac.step) == 0 and sac.action_size == ACT
    np.testing.assert_allclose(jnp.exp(sac.log_alpha), 1.0)
    for a, b in zip(jax.tree.leaves(sac.critic_params), jax.tree.leaves(sac.target_critic_params)):
        np.testing.assert_array_equal(a, b)
    ddpg = init_state(small(algorithms.get("ddpg")), jax.random.key(0))
    assert ddpg.log_alpha is None and ddpg.target_actor_params is not None
    assert jax.tree.leaves(ddpg.critic_params)[0].shape[0] == 1  # DDPG: a single critic


@pytest.mark.parametrize("name", ["sac", "td3"])
def test_policy_explores_and_evaluates_in_bounds(name):
    config = small(algorithms.get(name))
    ts = init_state(config, jax.random.key(0))
    act = jax.jit(learners.make_policy(config), static_argnums=3)
    obs = jax.random.normal(jax.random.key(1), (4096, OBS))
    explore = act(ts, obs, jax.random.key(2), False)
    greedy = act(ts, obs, jax.random.key(2), True)
    assert explore.shape == greedy.shape == (4096, ACT)
    assert jnp.all(jnp.abs(explore) <= 1.0) and jnp.all(jnp.abs(greedy) <= 1.0)
    np.testing.assert_array_equal(greedy, act(ts, obs, jax.random.key(3), True))  # key-independent
    if name == "sac":
        mean, _ = networks.TanhGaussianActor(config.hidden, ACT).apply(ts.actor_params, obs)
        np.testing.assert_allclose(greedy, jnp.tanh(mean), rtol=1e-6)
        assert not jnp.allclose(explore, act(ts, obs, jax.random.key(3), False))
    else:
        np.testing.assert_allclose(greedy, networks.DeterministicActor(config.hidden, ACT).apply(ts.actor_params, obs),
                                   rtol=1e-6)
        inside = jnp.all(jnp.abs(greedy) < 0.5, axis=-1)  # where clipping cannot bite, the noise is N(0, 0.1²)
        np.testing.assert_allclose(jnp.std((explore - greedy)[inside]), 0.1, rtol=0.05)


# --- Learning for real: pendulum swing-up, one compiled computation per run. -------------------------------

def pendulum_run(config: learners.LearnerConfig, steps: int, warmup: int, seed: int = 0):
    """Train for ``steps`` environment steps (the first ``warmup`` uniform-random, no updates; then one update
    per step) and return the mean return of 20 deterministic evaluation episodes after training and that of
    a uniform-random policy on the same 20 starts."""
    update, act = learners.make_update(config), learners.make_policy(config)

    def env_step(env, action):
        nxt, reward, truncated = pendulum.step(env, action)
        obs, next_obs = pendulum.observe(env), pendulum.observe(nxt)
        return nxt, Transition(obs, action, reward, next_obs, jnp.float32(0.0), truncated)

    def evaluate(policy, key):
        def episode(k):
            def body(env, k_step):
                env, tr = env_step(env, policy(pendulum.observe(env), k_step))
                return env, tr.reward
            return jax.lax.scan(body, pendulum.reset(k), jax.random.split(k, pendulum.HORIZON))[1].sum()
        return jnp.mean(jax.vmap(episode)(jax.random.split(key, 20)))

    def random_policy(obs, key):
        return jax.random.uniform(key, (pendulum.ACTION_SIZE,), minval=-1.0, maxval=1.0)

    def collect(carry, learn: bool):
        ts, rs, env, key = carry
        key, k_act, k_update, k_reset = jax.random.split(key, 4)
        action = act(ts, pendulum.observe(env), k_act, False) if learn else random_policy(None, k_act)
        nxt, tr = env_step(env, action)
        rs = replay.add(rs, jax.tree.map(lambda x: x[None], tr))
        env = jax.tree.map(lambda fresh, cont: jnp.where(tr.truncated > 0, fresh, cont), pendulum.reset(k_reset), nxt)
        if learn:
            ts, rs, _ = update(ts, rs, k_update)
        return (ts, rs, env, key), None

    @jax.jit
    def train(ts, rs, key):
        k_env, k_loop, k_eval = jax.random.split(key, 3)
        carry = (ts, rs, pendulum.reset(k_env), k_loop)
        carry, _ = jax.lax.scan(lambda c, _: collect(c, False), carry, None, warmup)
        carry, _ = jax.lax.scan(lambda c, _: collect(c, True), carry, None, steps - warmup)
        trained = carry[0]
        return evaluate(lambda obs, k: act(trained, obs, k, True), k_eval), evaluate(random_policy, k_eval)

    # Initialised outside the compiled computation: flax's init costs more to compile than to run eagerly.
    k_init, k_train = jax.random.split(jax.random.key(seed))
    example = Transition(jnp.zeros(pendulum.OBS_SIZE), jnp.zeros(pendulum.ACTION_SIZE), jnp.float32(0),
                         jnp.zeros(pendulum.OBS_SIZE), jnp.float32(0), jnp.float32(0))
    ts = learners.init_train_state(config, pendulum.OBS_SIZE, pendulum.ACTION_SIZE, k_init)
    return [float(x) for x in train(ts, replay.init(config.replay, example), k_train)]


def pendulum_config(name: str, **changes) -> learners.LearnerConfig:
    """Small networks and a faster learning rate: enough for the pendulum in a few thousand steps."""
    config = algorithms.get(name)
    rc = dataclasses.replace(config.replay, capacity=6_000, batch_size=128)
    return dataclasses.replace(config, replay=rc, hidden=(64, 64), actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3,
                               **changes)


# Returns are per 100-step episode with reward/10 (20 evaluation starts): uniform-random actions score -57 to -61.
# Measured (2-core CPU, jax 0.10.2): seed 0 D-SPEAR -14.5, SAC -13.8 after 6,000 steps, TD3 -13.6 after 8,000 (its
# delayed actor is slower: -18 to -25 at 6,000), DDPG -15.9 after 4,000; seeds 1-2 D-SPEAR -13.8/-15.0, TD3
# -14.6/-15.4.
SOLVED = -22.0


@pytest.mark.parametrize("name,steps", [("dspear", 6_000), ("sac", 6_000), ("td3", 8_000)])
def test_learner_solves_pendulum_swing_up(name, steps):
    after, random = pendulum_run(pendulum_config(name), steps=steps, warmup=1_000)
    assert after > SOLVED, (after, random)


def test_ddpg_improves_on_random_on_pendulum():
    after, random = pendulum_run(pendulum_config("ddpg"), steps=4_000, warmup=1_000)
    assert after > random + 15.0, (after, random)
