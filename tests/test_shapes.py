"""Shape and dtype checks at the public boundaries: one clear ValueError at trace time, nothing at run time."""
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dspear_jax import losses, replay
from dspear_jax.transition import Transition

OBS, ACT, B = 53, 4, 8


def example():
    return Transition(obs=jnp.zeros(OBS), action=jnp.zeros(ACT), reward=jnp.float32(0), next_obs=jnp.zeros(OBS),
                      terminal=jnp.float32(0), truncated=jnp.float32(0))


def batch(k, obs=None):
    return Transition(obs=jnp.zeros((k, OBS)) if obs is None else obs, action=jnp.zeros((k, ACT)),
                      reward=jnp.zeros(k), next_obs=jnp.zeros((k, OBS)), terminal=jnp.zeros(k),
                      truncated=jnp.zeros(k))


def empty():
    return replay.init(replay.ReplayConfig(capacity=64, batch_size=B), example())


def raises(message):
    return pytest.raises(ValueError, match="^" + re.escape(message))


@pytest.mark.parametrize("jit", [False, True])
def test_add_rejects_a_transposed_batch(jit):
    add = jax.jit(replay.add) if jit else replay.add
    with raises(f"replay.add: transitions.obs has shape ({OBS}, {B}), expected (batch, {OBS})"):
        add(empty(), batch(B, obs=jnp.zeros((OBS, B))))
    with raises("replay.add: transitions['obs'] has shape (3,), expected (batch, 3)"):
        add(replay.init(replay.ReplayConfig(capacity=8, batch_size=2), {"obs": jnp.zeros(3)}), {"obs": jnp.zeros(3)})


def test_add_rejects_leaves_with_different_batch_sizes():
    with raises("replay.add: transitions.reward has 7 rows, transitions.obs has 8"):
        replay.add(empty(), batch(B).replace(reward=jnp.zeros(B - 1)))


@pytest.mark.parametrize("jit", [False, True])
def test_set_priorities_rejects_mismatched_idx_and_td_abs(jit):
    set_priorities = jax.jit(replay.set_priorities) if jit else replay.set_priorities
    state = replay.add(empty(), batch(B))
    idx = jnp.arange(B)
    with raises(f"replay.set_priorities: td_abs has shape ({B}, 1), expected ({B},)"):
        set_priorities(state, idx, jnp.ones((B, 1)))
    with raises(f"replay.set_priorities: idx has shape (1, {B}), expected (batch,)"):
        set_priorities(state, idx[None], jnp.ones((1, B)))
    with raises("replay.set_priorities: idx has dtype float32, expected an integer dtype"):
        set_priorities(state, idx.astype(jnp.float32), jnp.ones(B))
    with raises("replay.set_priorities: td_abs has dtype int32, expected a float dtype"):
        set_priorities(state, idx, jnp.ones(B, jnp.int32))


def test_sample_rejects_a_batch_of_keys():
    state = replay.add(empty(), batch(B))
    with raises("replay.sample: key has shape (2,), expected () (one key; vmap sample to draw with several)"):
        replay.sample(state, jax.random.split(jax.random.key(0)))
    with raises("replay.sample: key has shape (2, 2), expected (2,) (one key; vmap sample to draw with several)"):
        replay.sample(state, jax.random.split(jax.random.PRNGKey(0)))
    with raises("replay.sample: key has dtype float32, expected a PRNG key"):
        replay.sample(state, jnp.zeros(2))


@pytest.mark.parametrize("jit", [False, True])
def test_losses_reject_mismatched_shapes(jit):
    wrap = jax.jit if jit else (lambda f: f)
    qs, target, weight = jnp.zeros((2, B)), jnp.zeros(B), jnp.ones(B)
    critic_loss = wrap(lambda q, t, w: losses.critic_loss(q, t, w, "huber", 0.1))
    with raises(f"losses.critic_loss: target has shape ({B}, 1), expected ({B},)"):
        critic_loss(qs[:1], target[:, None], weight)  # one critic (DDPG): [1, B] - [B, 1] broadcasts to [B, B]
    with raises(f"losses.critic_loss: qs has shape ({B},), expected (n, B)"):
        critic_loss(qs[0], target, weight)
    with raises(f"losses.critic_loss: weight has shape ({B - 1},), expected ({B},)"):
        critic_loss(qs, target, weight[1:])
    with raises(f"losses.sac_target: terminal has shape ({B}, 1), expected ({B},)"):
        wrap(lambda r, d: losses.sac_target(r, d, qs, jnp.zeros(B), 0.2, 0.99))(target, target[:, None])
    with raises(f"losses.sac_target: next_qs has shape ({B}, 2), expected (n, {B})"):
        wrap(lambda q: losses.sac_target(target, target, q, jnp.zeros(B), 0.2, 0.99))(qs.T)
    with raises(f"losses.sac_actor_loss: log_prob has shape ({B}, 1), expected ({B},)"):
        wrap(losses.sac_actor_loss)(qs, jnp.zeros((B, 1)), jnp.float32(0.2), weight)
    with raises(f"losses.deterministic_actor_loss: weight has shape ({B}, 1), expected ({B},)"):
        wrap(losses.deterministic_actor_loss)(qs[0], weight[:, None])
    with raises("losses.temperature_loss: log_alpha has shape (1,), expected ()"):
        wrap(lambda a: losses.temperature_loss(a, jnp.zeros(B), -1.0, weight))(jnp.zeros(1))


def test_correct_calls_work_under_jit():
    state = replay.add(empty(), batch(B))

    @jax.jit
    def step(state, key):
        state = replay.add(state, batch(B))
        out = replay.sample(state, key)
        next_qs = jnp.stack([out.critic.reward, out.critic.reward + 1.0])
        target = losses.sac_target(out.critic.reward, out.critic.terminal, next_qs, 0.0, 0.0, 0.99)
        loss, td = losses.critic_loss(next_qs, target, out.critic_weight, "huber", 0.1)
        state = replay.set_priorities(state, out.critic_idx, jnp.max(jnp.abs(td), axis=0))
        actor = losses.sac_actor_loss(next_qs, out.actor.reward, jnp.float32(0.2), out.actor_weight)
        alpha = losses.temperature_loss(jnp.float32(0.0), out.actor.reward, -1.0, out.actor_weight)
        return state, loss + actor + alpha + losses.deterministic_actor_loss(next_qs[0], out.actor_weight)

    new, loss = step(state, jax.random.key(0))
    assert int(new.size) == 2 * B and np.isfinite(float(loss))
    # A raw uint32 key and a vmapped batch of states pass the checks too.
    replay.sample(new, jax.random.PRNGKey(0))
    stacked = jax.tree.map(lambda *x: jnp.stack(x), new, new)
    jax.jit(jax.vmap(replay.sample))(stacked, jax.random.split(jax.random.key(1), 2))


# ----- the environment step boundary -------------------------------------------------------------
# A wrong action is one env's action transposed, batched without vmap, or missing the action axis.
BAD_ACTIONS = [((ACT, 1), f"({ACT}, 1)"), ((1, ACT), f"(1, {ACT})"), ((2, ACT), f"(2, {ACT})"), ((), "()"),
               ((ACT - 1,), f"({ACT - 1},)")]


@pytest.fixture(scope="module")
def mjx_lift():
    from envs.lift import Lift

    env = Lift(horizon=3)
    return env, jax.eval_shape(env.reset, jax.random.key(0))  # abstract: nothing compiles or runs


@pytest.mark.parametrize("shape, got", BAD_ACTIONS)
def test_mjx_step_rejects_a_wrong_action_shape_at_trace_time(mjx_lift, shape, got):
    env, state = mjx_lift
    with raises(f"Lift.step: action has shape {got}, expected ({ACT},) (one env's action; vmap step over a batch"):
        jax.eval_shape(env.step, state, jax.ShapeDtypeStruct(shape, jnp.float32))


class PastTheCheck(Exception):
    """Raised by the first thing ``step`` does after its action check: the check let the action through."""


def test_mjx_step_lets_one_action_through_alone_and_under_vmap(mjx_lift, monkeypatch):
    env, state = mjx_lift

    def stop(placement):
        raise PastTheCheck  # stop the trace before the physics (tracing a step takes ~30 s on 2 cores)

    monkeypatch.setattr(env, "episode_model", stop)
    with pytest.raises(PastTheCheck):
        jax.eval_shape(env.step, state, jax.ShapeDtypeStruct((ACT,), jnp.float32))
    states = jax.tree.map(lambda x: jax.ShapeDtypeStruct((2,) + x.shape, x.dtype), state)
    with pytest.raises(PastTheCheck):
        jax.eval_shape(jax.vmap(env.step), states, jax.ShapeDtypeStruct((2, ACT), jnp.float32))
    with raises(f"Lift.step: action has shape (1, {ACT}), expected ({ACT},)"):  # vmap over a batch of batches
        jax.eval_shape(jax.vmap(env.step), states, jax.ShapeDtypeStruct((2, 1, ACT), jnp.float32))


@pytest.fixture(scope="module")
def robosuite_lift():
    from envs.robosuite_env import RobosuiteConfig, RobosuiteEnv

    return RobosuiteEnv("Lift", RobosuiteConfig(hard_reset=False))


@pytest.mark.parametrize("shape, got", BAD_ACTIONS)
def test_robosuite_step_rejects_a_wrong_action_shape(robosuite_lift, shape, got):
    env = robosuite_lift
    state = env.reset(jax.random.PRNGKey(0))
    with raises(f"RobosuiteEnv.step: action has shape {got}, expected ({ACT},) (one env's action"):
        env.step(state, np.zeros(shape))
    assert int(env.step(state, np.zeros(ACT)).info["steps"]) == 1  # refused before robosuite: the state still steps
