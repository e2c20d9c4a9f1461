"""The robosuite check path on its own: sizes, GymWrapper order, truncation, seeding, reset_to, make."""
import subprocess
import sys

import jax
import numpy as np
import pytest

import envs
from envs import scripted
from envs.robosuite_env import OBS_KEYS, RobosuiteConfig, RobosuiteEnv


@pytest.fixture(scope="module")
def lift():
    return RobosuiteEnv("Lift", RobosuiteConfig(hard_reset=False))


@pytest.fixture(scope="module")
def door():
    return RobosuiteEnv("Door", RobosuiteConfig(hard_reset=False))


def test_make_rejects_unknown_names_and_backends():
    with pytest.raises(ValueError, match="Lift, Door"):
        envs.make("Stack", backend="robosuite")
    with pytest.raises(ValueError, match="mjx, mujoco, robosuite"):
        envs.make("Lift", backend="bullet")


@pytest.mark.parametrize("backend, cls, absent", [
    ("robosuite", "RobosuiteEnv", ("mujoco.mjx", "envs.mjx_env", "envs.lift")),
    ("mjx", "Lift", ("envs.robosuite_env", "envs.parity")),
])
def test_make_imports_only_its_backend(backend, cls, absent):
    code = (f"import sys, envs; env = envs.make('Lift', backend='{backend}'); "
            f"assert type(env).__name__ == '{cls}', type(env); "
            f"loaded = [m for m in {absent!r} if m in sys.modules]; assert not loaded, loaded")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]


@pytest.mark.parametrize("name, size", [("Lift", 53), ("Door", 57)])
def test_sizes(name, size, lift, door):
    env = dict(Lift=lift, Door=door)[name]
    state = env.reset(jax.random.PRNGKey(0))
    assert env.observation_size == size and state.obs.shape == (size,) and state.obs.dtype == np.float32
    assert env.action_size == 4


@pytest.mark.parametrize("name", ["Lift", "Door"])
def test_observation_is_gymwrappers_flattening(name, lift, door):
    from robosuite.wrappers import GymWrapper

    env = dict(Lift=lift, Door=door)[name]
    wrapper = GymWrapper(env.raw)  # resets the raw env: build it before ours resets
    assert tuple(wrapper.keys) == OBS_KEYS
    state = env.reset(jax.random.PRNGKey(1))
    for action in np.random.default_rng(0).uniform(-1, 1, (3, 4)):
        state = env.step(state, action)
    obs_dict = env.raw._get_observations()
    np.testing.assert_array_equal(state.obs, wrapper._flatten_obs(obs_dict).astype(np.float32))
    # the layout that envs.scripted and envs.parity slice by
    p = scripted.PROPRIO[name]
    np.testing.assert_allclose(state.obs[p + scripted.EEF_POS:][:3], obs_dict["robot0_eef_pos"], atol=1e-6)
    np.testing.assert_allclose(state.obs[p + scripted.GRIPPER_QPOS:][:2], obs_dict["robot0_gripper_qpos"], atol=1e-6)
    first = "cube_pos" if name == "Lift" else "door_pos"
    np.testing.assert_allclose(state.obs[:3], obs_dict[first], atol=1e-6)
    if name == "Door":
        np.testing.assert_allclose(state.obs[[6, 13]], [obs_dict["hinge_qpos"], obs_dict["handle_qpos"]], atol=1e-6)


def test_horizon_truncates_not_terminates_and_auto_resets():
    env = RobosuiteEnv("Lift", RobosuiteConfig(horizon=3, hard_reset=False))
    state = env.reset(jax.random.PRNGKey(0))
    for step in range(1, 4):
        previous, state = state, env.step(state, np.zeros(4))
        assert state.done == (step == 3) and state.truncated == (step == 3)
    # the finished step's observation is kept; obs already starts the next episode
    assert int(state.info["steps"]) == 0
    assert not np.allclose(state.info["final_obs"], state.obs)
    np.testing.assert_allclose(state.info["final_obs"][:3], previous.obs[:3], atol=0.01)
    state = env.step(state, np.zeros(4))  # robosuite would refuse a step after done
    assert state.done == 0 and int(state.info["steps"]) == 1


def test_reset_is_seeded_by_the_key_and_leaves_numpys_rng_alone():
    env = RobosuiteEnv("Lift")  # robosuite's default hard reset re-samples the cube size too
    np.random.seed(123)
    expected = np.random.get_state()[1].copy()
    a = env.reset(jax.random.PRNGKey(7))
    size_a = np.array(env.raw.cube.size)
    b = env.reset(jax.random.PRNGKey(7))
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(size_a, env.raw.cube.size)
    c = env.reset(jax.random.PRNGKey(8))
    assert np.abs(c.obs[:3] - a.obs[:3]).max() > 1e-3  # another cube placement
    np.testing.assert_array_equal(np.random.get_state()[1], expected)


def test_reset_to_replays_a_trajectory(lift):
    """reset_to the state a reset reached, the same actions give the same trajectory (controller rebuilt)."""
    actions = np.random.default_rng(3).uniform(-1, 1, (10, 4))
    state = lift.reset(jax.random.PRNGKey(2))
    qpos, qvel = lift.raw.sim.data.qpos.copy(), lift.raw.sim.data.qvel.copy()
    first = [state.obs]
    for action in actions:
        state = lift.step(state, action)
        first.append(state.obs)
    state = lift.reset_to(qpos, qvel, jax.random.PRNGKey(2))
    again = [state.obs]
    for action in actions:
        state = lift.step(state, action)
        again.append(state.obs)
    np.testing.assert_allclose(np.array(again), np.array(first), atol=1e-5)


def test_step_refuses_a_stale_state(lift):
    state = lift.reset(jax.random.PRNGKey(0))
    lift.step(state, np.zeros(4))
    with pytest.raises(ValueError, match="cannot rewind"):
        lift.step(state, np.zeros(4))


@pytest.mark.parametrize("name, steps", [("Lift", 200), ("Door", 200)])
def test_scripted_policy_succeeds_in_robosuite(name, steps, lift, door):
    env = dict(Lift=lift, Door=door)[name]
    policy = jax.jit(scripted.POLICIES[name])
    state = env.reset(jax.random.PRNGKey(0))
    for _ in range(steps):
        state = env.step(state, np.asarray(policy(state.obs)))
    assert state.metrics["success"] == 1.0, state.metrics


def test_an_episode_continues_exactly_in_another_env_from_its_saved_state():
    """get_state/set_state (a checkpoint's): robosuite's whole episode (sim, the hard reset's cube size, controller,
    clock) rebuilt in another env; the next steps, across the horizon's auto-reset, are the first env's bit for bit."""
    import pickle

    first, second = (RobosuiteEnv("Lift", RobosuiteConfig(horizon=6)) for _ in range(2))
    moves = np.random.default_rng(4).uniform(-1, 1, (10, 4))
    state = first.reset(jax.random.PRNGKey(5))
    for action in moves[:4]:
        state = first.step(state, action)
    other = second.set_state(pickle.loads(pickle.dumps(first.get_state(state))))
    np.testing.assert_array_equal(second.raw.cube.size, first.raw.cube.size)
    assert int(other.info["steps"]) == 4
    for action in moves[4:]:
        state, other = first.step(state, action), second.step(other, action)
        np.testing.assert_array_equal(other.obs, state.obs)
        assert (other.reward, other.done, other.metrics) == (state.reward, state.done, state.metrics)
    with pytest.raises(ValueError, match="started by reset_to cannot be replayed"):
        first.get_state(first.reset_to(first.raw.sim.data.qpos.copy(), first.raw.sim.data.qvel.copy(),
                                       jax.random.PRNGKey(0)))
