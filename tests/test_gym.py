"""The gymnasium front end (envs.gym): registration, check_env, seeding, truncation, MJXVectorEnv autoreset.

robosuite carries the fast tests. MJX compiles for minutes on a CPU, so its tests are ``slow`` and share one
module-scoped env (two compiles: reset and step); the vector env's SAME_STEP autoreset is checked fast on the
pure-JAX pendulum of tests/pendulum_env.py and, ``slow`` (a vmapped MJX step compiles for 10+ minutes on a
CPU), on MJX Lift itself.
"""
import subprocess
import sys
import warnings

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import envs
from envs.gym import GymEnv, MJXVectorEnv, seed_key
from tests.pendulum_env import PendulumEnv

SIZES = {"Lift": 53, "Door": 57}
LIFT_METRICS = {"reach", "grasp", "lift", "success"}
# check_env's only complaint: observations are unbounded (velocities), as in gymnasium's own MuJoCo envs
UNBOUNDED = {"WARN: A Box observation space minimum value is -infinity. This is probably too low.",
             "WARN: A Box observation space maximum value is infinity. This is probably too high."}


def gym_id(task):
    return envs.GYM_IDS[task]


def checked(env):
    """Run check_env on the unwrapped env; return gymnasium's warnings (``WARN: ...``) other than UNBOUNDED.

    Others are left out: tracing MJX's box-box collision warns "overflow encountered in cast" (its
    ``finfo(float64).max`` cast to float32), which is MuJoCo's, not the env's."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    messages = {str(w.message).replace("\x1b[33m", "").replace("\x1b[0m", "") for w in caught}
    return {m for m in messages if m.startswith("WARN:")} - UNBOUNDED


def assert_spaces(env, task, num_envs=None):
    shape = lambda *s: s if num_envs is None else (num_envs, *s)
    obs_space = env.observation_space
    assert isinstance(obs_space, gymnasium.spaces.Box) and obs_space.shape == shape(SIZES[task])
    assert obs_space.dtype == np.float32
    act = env.action_space
    assert isinstance(act, gymnasium.spaces.Box) and act.shape == shape(4) and act.dtype == np.float32
    assert np.all(act.low == -1) and np.all(act.high == 1)


@pytest.fixture(scope="module")
def robosuite_envs():
    made = {task: gymnasium.make(gym_id(task), backend="robosuite", hard_reset=False) for task in SIZES}
    yield made
    for env in made.values():
        env.close()


# ----- registration ------------------------------------------------------------------------------
def test_import_registers_both_ids_idempotently_without_heavy_imports():
    code = """if True:
        import importlib, sys, warnings
        warnings.simplefilter("error")  # a second registration would warn "Overriding environment"
        import envs
        importlib.reload(envs)
        envs._register_gymnasium()
        import gymnasium
        for name, env_id in envs.GYM_IDS.items():
            spec = gymnasium.spec(env_id)
            assert spec.entry_point == "envs.gym:GymEnv", spec
            assert spec.vector_entry_point == "envs.gym:MJXVectorEnv", spec
            assert spec.max_episode_steps == 500 and spec.kwargs == {"task": name}, spec
        heavy = [m for m in ("jax", "mujoco", "robosuite", "flax", "envs.gym") if m in sys.modules]
        assert not heavy, heavy
    """
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    assert envs.GYM_IDS == {"Lift": "dspear/Lift-v0", "Door": "dspear/Door-v0"}


def test_max_episode_steps_is_both_backends_horizon():
    from envs.mjx_env import EnvConfig
    from envs.robosuite_env import RobosuiteConfig

    assert envs.GYM_MAX_EPISODE_STEPS == EnvConfig().horizon == RobosuiteConfig().horizon == 500


def test_seed_key_is_prngkey_and_keeps_large_seeds_apart():
    for seed in (0, 7, 2**32 - 1):
        np.testing.assert_array_equal(seed_key(seed), jax.random.PRNGKey(seed))
    assert not np.array_equal(seed_key(2**32), seed_key(0))  # PRNGKey(2**32) is PRNGKey(0) with x64 off
    for bad in (-1, 2**64, 1.5):
        with pytest.raises(ValueError, match="seed must be an int"):
            seed_key(bad)


# ----- one env on robosuite ----------------------------------------------------------------------
@pytest.mark.parametrize("task", ["Lift", "Door"])
def test_robosuite_env_passes_check_env(task, robosuite_envs):
    env = robosuite_envs[task]
    assert isinstance(env.unwrapped, GymEnv) and env.unwrapped.backend == "robosuite"
    assert env.spec.max_episode_steps == 500 and env.unwrapped.render_mode is None
    assert_spaces(env, task)
    assert checked(env) == set()
    obs, info = env.reset(seed=0)
    assert obs.shape == (SIZES[task],) and obs.dtype == np.float32 and info == {}
    obs, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
    assert type(reward) is float and terminated is False and truncated is False
    assert obs.shape == (SIZES[task],) and obs.dtype == np.float32 and "success" in info


@pytest.mark.parametrize("task", ["Lift", "Door"])
def test_same_seed_same_first_observation(task, robosuite_envs):
    env = robosuite_envs[task]
    a, _ = env.reset(seed=3)
    later_a, _ = env.reset()  # the next episode of seed 3
    b, _ = env.reset(seed=3)
    later_b, _ = env.reset()
    other, _ = env.reset(seed=4)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(later_a, later_b)
    assert np.abs(a[:3] - other[:3]).max() > 1e-3  # another object placement
    assert np.abs(a[:3] - later_a[:3]).max() > 1e-3


@pytest.mark.slow  # 500 robosuite steps: 20-40 s on a 2-core CPU
def test_truncation_at_step_500_not_terminated_and_no_backend_reset(robosuite_envs):
    env = robosuite_envs["Lift"]
    env.reset(seed=1)
    env.action_space.seed(1)
    ends = []
    for t in range(1, 501):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert terminated is False
        if truncated:
            ends.append(t)
    assert ends == [500]
    state = env.unwrapped.state  # the backend ran on: no auto-reset behind gymnasium's back
    assert float(state.done) == 0 and int(state.info["steps"]) == 500
    np.testing.assert_array_equal(obs, state.obs)


def test_bad_input_raises_one_line_value_errors(robosuite_envs):
    cases = [
        (lambda: gymnasium.make(gym_id("Lift"), backend="mujoco"), "backend='mjx' or backend='robosuite'"),
        (lambda: gymnasium.make(gym_id("Lift"), backend="robosuite", horizon=100), "max_episode_steps=N"),
        (lambda: gymnasium.make(gym_id("Lift"), backend="robosuite", render_mode="human"), "render_mode must be None"),
        (lambda: gymnasium.make_vec(gym_id("Lift"), num_envs=2, backend="robosuite"), "vectorization_mode='sync'"),
        (lambda: MJXVectorEnv(2, max_episode_steps=0), "max_episode_steps must be"),
        (lambda: robosuite_envs["Lift"].reset(seed=0, options={"x": 1}), "no options"),
    ]
    env = robosuite_envs["Door"]
    env.reset(seed=0)
    cases += [(lambda a=a: env.step(a), r"action must have shape \(4,\)") for a in (np.zeros(3), np.zeros((1, 4)))]
    for make, match in cases:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # gymnasium.make warns about the render mode before the env refuses it
            with pytest.raises(ValueError, match=match) as error:
                make()
        assert "\n" not in str(error.value)


# ----- the vector env on a cheap pure-JAX env ----------------------------------------------------
def test_vector_env_same_step_autoreset_on_pendulum():
    """SAME_STEP, step for step against the pendulum's own jitted step (its horizon: 100 steps)."""
    n, seed, horizon = 2, 5, PendulumEnv.horizon
    core = PendulumEnv()
    vec = MJXVectorEnv.from_env(core, n)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert vec.observation_space.shape == (n, 3) and vec.action_space.shape == (n, 1)
    obs, info = vec.reset(seed=seed)
    assert obs.shape == (n, 3) and obs.dtype == np.float32 and info == {}

    reset, step = jax.jit(core.reset), jax.jit(core.step)
    states = [reset(jax.random.fold_in(seed_key(seed + i), 0)) for i in range(n)]  # GymEnv's reset(seed=seed + i)
    np.testing.assert_allclose(obs, np.stack([s.obs for s in states]), atol=1e-6)
    actions = np.array([[0.5], [-1.0]], np.float32)
    for t in range(1, horizon + 3):
        obs, rewards, terminated, truncated, info = vec.step(actions)
        states = [step(s, jnp.asarray(a)) for s, a in zip(states, actions)]
        assert obs.shape == (n, 3) and rewards.shape == (n,) and rewards.dtype == np.float64
        assert terminated.shape == truncated.shape == (n,) and not terminated.any()
        np.testing.assert_allclose(obs, np.stack([s.obs for s in states]), atol=1e-5)
        np.testing.assert_allclose(rewards, [float(s.reward) for s in states], atol=1e-5)
        if t != horizon:
            assert not truncated.any() and "final_obs" not in info and "final_info" not in info
            assert info["_upright"].all()
            np.testing.assert_array_equal(info["upright"], [float(s.metrics["upright"]) for s in states])
            continue
        # the truncating step: row i already starts the next episode; the finished one is in final_*
        assert truncated.all() and info["_final_obs"].all() and info["_final_info"].all()
        final = np.stack([s.info["final_obs"] for s in states])
        np.testing.assert_allclose(info["final_obs"], final, atol=1e-5)
        assert info["final_obs"].shape == (n, 3) and np.abs(info["final_obs"] - obs).max() > 1e-3
        np.testing.assert_array_equal(info["final_info"]["upright"], [float(s.metrics["upright"]) for s in states])
        assert info["final_info"]["_upright"].all() and not info["_upright"].any()
        np.testing.assert_array_equal(info["upright"], 0)
    with pytest.raises(ValueError, match=r"actions \(one row per env\) must have shape \(2, 1\)"):
        vec.step(np.zeros(2, np.float32))


# ----- MJX (slow: minutes of compiling on a CPU) -------------------------------------------------
@pytest.fixture(scope="module")
def mjx_lift():
    env = gymnasium.make(gym_id("Lift"), backend="mjx")
    yield env
    env.close()


@pytest.mark.slow
@pytest.mark.timeout(1800)  # 2 (compile cache warm) to 10 (cold) minutes on a 2-core CPU: reset and step compile
def test_mjx_lift_passes_check_env_and_is_seeded(mjx_lift):
    env = mjx_lift
    assert isinstance(env.unwrapped, GymEnv) and env.unwrapped.backend == "mjx"
    assert env.spec.max_episode_steps == 500
    assert_spaces(env, "Lift")
    assert checked(env) == set()
    a, info = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    c, _ = env.reset(seed=12)
    assert a.shape == (53,) and a.dtype == np.float32 and info == {}
    np.testing.assert_array_equal(a, b)
    assert np.abs(a[:3] - c[:3]).max() > 1e-3
    obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0, 0.5, -1.0], np.float32))
    assert obs.shape == (53,) and type(reward) is float and terminated is False and truncated is False
    assert set(info) == LIFT_METRICS and all(type(v) is float for v in info.values())
    assert float(env.unwrapped.state.done) == 0 and int(env.unwrapped.state.info["steps"]) == 1


@pytest.mark.slow
@pytest.mark.timeout(3600)  # 12 to 17 minutes on a 2-core CPU: the vmapped step compiles
def test_mjx_vector_env_from_make_vec(mjx_lift):
    """gymnasium.make_vec builds MJXVectorEnv; 2 envs, episodes of 2 steps (a vmapped MJX step compiles for 10+
    minutes on a CPU)."""
    vec = gymnasium.make_vec(gym_id("Lift"), num_envs=2, max_episode_steps=2)
    assert isinstance(vec, MJXVectorEnv) and vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert_spaces(vec, "Lift", num_envs=2)
    obs, _ = vec.reset(seed=20)
    assert obs.shape == (2, 53) and obs.dtype == np.float32
    for i in range(2):  # row i is the single env's reset(seed=20 + i)
        np.testing.assert_allclose(obs[i], mjx_lift.reset(seed=20 + i)[0], atol=1e-6)
    actions = np.array([[1.0, 0.0, 0.0, 1.0], [-1.0, 0.0, 0.0, -1.0]], np.float32)
    obs1, rewards, terminated, truncated, info = vec.step(actions)
    assert obs1.shape == (2, 53) and rewards.shape == (2,) and not terminated.any() and not truncated.any()
    assert "final_obs" not in info and info["_success"].all() and set(LIFT_METRICS) <= set(info)
    obs2, rewards, terminated, truncated, info = vec.step(actions)
    assert truncated.tolist() == [True, True] and not terminated.any() and rewards.shape == (2,)
    assert info["final_obs"].shape == (2, 53) and info["_final_obs"].all() and not info["_success"].any()
    assert np.abs(info["final_obs"][:, :3] - obs2[:, :3]).max(1).min() > 1e-3  # new cube placements
    assert set(LIFT_METRICS) <= set(info["final_info"]) and info["final_info"]["_success"].all()
    vec.close()
