"""The native C MuJoCo backend (envs.native): the batch contract, auto-reset, diverged restarts, memory, parity
with robosuite within the MJX gates, training on it through the host loop; and (slow) its agreement with MJX.

No test here compiles MJX but the slow one. The Lift batch uses horizon 4 so that episodes end within a test.
"""
import dataclasses
import resource

import jax
import mujoco
import numpy as np
import pytest

import envs
from dspear_jax import algorithms, episodes, host_loop, host_workers, policy, train
from envs import native, parity
from envs.base import State
from envs.mjx_env import EnvConfig
from envs.robosuite_env import RobosuiteConfig

N, HORIZON = 3, 4
LIFT_METRICS = {"reach", "grasp", "lift", "success", "diverged"}


@pytest.fixture(scope="module")
def lift():
    return envs.make("Lift", backend="mujoco", n=N, horizon=HORIZON)


def keys(seed: int = 0, n: int = N) -> np.ndarray:
    return np.asarray(jax.random.split(jax.random.PRNGKey(seed), n))


def actions(seed: int, steps: int, n: int = N) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (steps, n, 4)).astype(np.float32)


def test_batch_contract(lift):
    obs = lift.reset(keys())
    assert obs.shape == (N, 53) and obs.dtype == np.float32 and np.isfinite(obs).all()
    assert set(lift.metrics) == LIFT_METRICS and all(v.shape == (N,) for v in lift.metrics.values())
    out = lift.step(actions(0, 1)[0])
    assert isinstance(out, State) and out.pipeline_state is None
    for value in jax.tree.leaves(out):
        assert value.dtype == np.float32 and value.shape[0] == N
    assert out.obs.shape == out.info["final_obs"].shape == (N, 53)
    np.testing.assert_array_equal(out.obs, out.info["final_obs"])  # no episode ended
    assert not out.done.any() and not out.metrics["diverged"].any() and (out.reward > 0).all()
    np.testing.assert_array_equal(lift.steps, 1)


def test_errors_say_what_to_do(lift):
    for n in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match=r"^NativeEnv: n is the number of envs in the batch, an int >= 1"):
            native.NativeEnv(lift.task, n)
    lift.reset(keys())
    with pytest.raises(ValueError, match=r"^NativeEnv.step: actions has shape \(4,\), expected \(3, 4\) \(one action"):
        lift.step(np.zeros(4))
    with pytest.raises(ValueError, match=r"^NativeEnv.reset: keys has shape \(2, 2\), expected \(3, 2\)"):
        lift.reset(keys(n=2))
    single = native.Factory("Lift", EnvConfig(horizon=HORIZON))()
    with pytest.raises(ValueError, match="cannot rewind"):
        single.step(single.reset(jax.random.PRNGKey(0)).replace(), np.zeros(4))
    with pytest.raises(ValueError, match=r"action has shape \(1, 4\), expected \(4,\)"):
        single.step(single.reset(jax.random.PRNGKey(0)), np.zeros((1, 4)))
    with pytest.raises(ValueError, match="views a batch of one env"):
        lift.single()


def test_the_horizon_truncates_and_restarts_every_env(lift):
    first = lift.reset(keys(1))
    for t, action in enumerate(actions(1, HORIZON)):
        out = lift.step(action)
        assert out.done.all() == (t == HORIZON - 1) and (out.truncated == out.done).all()
    assert not out.metrics["diverged"].any()
    assert np.abs(out.info["final_obs"] - out.obs).max() > 1e-3  # final_obs is the finished episode's, obs the next's
    np.testing.assert_array_equal(lift.steps, 0)
    # the next episodes start from sample_initial of each env's episode key, as MJX's auto-reset does
    assert not np.allclose(out.obs, first)
    assert lift.step(actions(2, 1)[0]).done.sum() == 0


def test_same_keys_same_episodes(lift):
    runs = []
    for _ in range(2):
        rows = [lift.reset(keys(7))]
        rows += [lift.step(a).obs for a in actions(3, 2 * HORIZON)]  # through an auto-reset
        runs.append(np.stack(rows))
    np.testing.assert_array_equal(runs[0], runs[1])
    twins = lift.reset(np.repeat(keys(7)[:1], N, axis=0))  # the same key in every env
    assert (twins == twins[0]).all()


def test_a_diverged_step_restarts_the_env_and_says_so(lift):
    """The cube flung at 500 m/s: that env's step is a truncation with diverged = 1, zero reward and terms, the
    last sound observation as final_obs, and a fresh episode; the other envs step on."""
    lift.reset(keys(5))
    m, data = lift.model, lift.datas[1]
    qvel = np.zeros(m.nv)
    qvel[m.jnt_dofadr[m.joint(lift.task.robosuite_env.cube.joints[0]).id]] = 500.0
    flung = lift.reset_to(1, np.array(data.qpos), qvel, jax.random.PRNGKey(5))
    out = lift.step(np.zeros((N, 4)))
    np.testing.assert_array_equal(out.metrics["diverged"], [0, 1, 0])
    np.testing.assert_array_equal(out.done, [0, 1, 0])
    np.testing.assert_array_equal(out.truncated, out.done)
    assert out.reward[1] == 0 and all(v[1] == 0 for k, v in lift.metrics.items() if k != "diverged")
    assert lift.metrics["diverged"][1] == 1
    np.testing.assert_array_equal(out.info["final_obs"][1], flung)
    assert lift.steps[1] == 0 and np.isfinite(out.obs).all()
    assert np.abs(lift.datas[1].qvel).max() == 0  # restarted at rest
    assert not lift.step(np.zeros((N, 4))).metrics["diverged"].any()


def test_an_env_costs_its_mjdata_not_a_model(lift):
    """Resident memory per env, stepped (its arena pages touched), well under 5 MB (~0.5 MB measured)."""
    def rss_bytes():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize()

    before, n = rss_bytes(), 200
    batch = native.NativeEnv(lift.task, n)
    for data in batch.datas:
        mujoco.mj_forward(batch.model, data)
        mujoco.mj_step(batch.model, data)
    per_env = (rss_bytes() - before) / n
    assert per_env < 5e6, f"{per_env / 1e6:.2f} MB per env"
    assert batch.model is lift.model  # one model for every env: no copy


@pytest.fixture(scope="module", params=["Lift", "Door"])
def backends(request):
    return parity.Backends(request.param, RobosuiteConfig(hard_reset=False), backend="mujoco")


def test_native_starts_where_robosuite_is(backends):
    """The MJX gates (tests/test_parity.py): observations to 1e-5, reward terms to 1e-6."""
    rs_state, state = backends.start(jax.random.PRNGKey(0))
    np.testing.assert_allclose(state.obs, rs_state.obs, atol=1e-5)
    assert set(state.metrics) == set(rs_state.metrics)
    for name, value in rs_state.metrics.items():
        np.testing.assert_allclose(float(state.metrics[name]), value, atol=1e-6, err_msg=name)


def test_native_tracks_robosuite_within_1cm(backends):
    """A short episode within the MJX gates: the scripted policy closed-loop on robosuite, replayed on native
    (Lift), and random actions (both)."""
    policies = ("scripted", "random") if backends.task == "Lift" else ("random",)
    for policy in policies:
        trace = parity.run(backends, steps=40, policy=policy, seed=1)
        errors = trace.errors()
        assert errors["eef"].max() < 0.01, parity.report(trace)
        assert errors["object"].max() < 0.01, parity.report(trace)


def test_scripted_lift_succeeds_on_native(backends):
    if backends.task != "Lift":
        pytest.skip("the scripted Door policy does not open the door on native "
                    "(docs/design.md, Native MuJoCo backend)")
    succeeded = parity.scripted_closed_loop(backends, steps=60)
    assert succeeded[-1] == 1.0, f"success over time: {np.nonzero(succeeded)[0]}"


def test_door_envs_keep_their_own_placement(backends):
    """Door's placement lives in the shared model: a batch of two steps exactly as each env alone."""
    if backends.task != "Door":
        pytest.skip("Lift's placement is in qpos")
    task, two_keys = backends.compared.task, keys(3, 2)
    both = native.NativeEnv(task, 2)
    both.reset(two_keys)
    assert np.abs(np.diff(both.placement["door_pos"], axis=0)).max() > 1e-3
    alone = []
    for i in range(2):
        env = native.NativeEnv(task, 1)
        env.reset(two_keys[i:i + 1])
        alone.append(env)
    for action in actions(4, 5, 2):
        together = both.step(action).obs
        apart = np.concatenate([env.step(action[i:i + 1]).obs for i, env in enumerate(alone)])
        # XLA rounds a batch of 2 and of 1 alike but not bit for bit; a wrong placement is centimetres off
        np.testing.assert_allclose(together, apart, atol=1e-5)


def test_host_loop_trains_on_a_native_batch():
    """host_loop.HostLoop over native.Factory's envs: the batch steps in one call (BatchedEnvs), evaluation plays
    single native envs; a tiny SAC run trains (updates after warm-up) and evaluates."""
    config = algorithms.get("sac")
    config = dataclasses.replace(config, hidden=(16,), replay=dataclasses.replace(config.replay, batch_size=8))
    tc = train.TrainConfig(total_steps=24, warmup_steps=12, envs_per_seed=N, eval_every=12, eval_episodes=1)
    factory = native.Factory("Lift", EnvConfig(horizon=HORIZON))
    trainer = train.make_train(config, tc, factory(), host_stepped=True)
    host = host_loop.HostLoop({"sac": trainer}, n_runs=1, make_env=factory, workers=0)
    host.open()
    try:
        assert isinstance(host.banks["sac"], host_workers.BatchedEnvs)
        runs = host.start({"sac": jax.jit(jax.vmap(trainer.init))(jax.random.PRNGKey(0)[None])},
                          jax.random.PRNGKey(1))["sac"]
        runs, metrics, (return_sum, episodes, diverged) = host.train_steps("sac", runs, 0, tc.total_steps)
        returns, eval_metrics = host.evaluate("sac", runs, tc.total_steps)
    finally:
        host.close()
    assert int(runs.step[0]) == tc.total_steps and all(np.isfinite(v).all() for v in metrics.values())
    assert int(episodes[0]) == tc.total_steps // HORIZON and float(return_sum[0]) > 0 and int(diverged[0]) == 0
    assert returns.shape == (1, 1) and np.isfinite(returns).all() and set(eval_metrics) == LIFT_METRICS


def test_batched_envs_step_a_batch_and_evaluate_single_envs():
    bank = host_workers.open_envs(native.Factory("Lift", EnvConfig(horizon=HORIZON)), [N], workers=0).banks[0]
    assert isinstance(bank, host_workers.BatchedEnvs)
    assert bank.reset(keys()).shape == (N, 53)
    assert bank.step(np.zeros((N, 4), np.float32)).obs.shape == (N, 53)
    zero = type("Zero", (), {"act": staticmethod(lambda obs: np.zeros(4, np.float32))})()
    played = bank.evaluate([zero], [(0, np.asarray(jax.random.PRNGKey(1)))])
    assert played.lengths.tolist() == [HORIZON] and set(played.metric_sums) == LIFT_METRICS


def test_evaluation_episodes_side_by_side_sum_as_each_alone():
    """A learned policy's episodes reach the cube by step 60: played side by side (one batch a policy) they sum to
    play_episode's numbers on one env each (to the last float bits that compiling the task's functions for a batch
    may change), and to the same numbers in this process and over 2 workers."""
    factory = native.Factory("Lift", EnvConfig(horizon=60))
    learned = policy.load("experiments/results/cpu_lift_30k/policies/dspear_seed0.policy")
    policies = [learned, policy.Policy(learned.actor, learned.hidden, learned.obs_size, learned.action_size,
                                       jax.tree.map(lambda x: -x, learned.params))]
    plan = [(p, key) for p in (0, 1) for key in keys(9, 3)]
    alone = [episodes.play_episode(factory(), policies[p].act, key) for p, key in plan]
    assert max(p.metric_sums["grasp"] for p in alone) > 0  # the fingers touched the cube
    played = {}
    for workers in (0, 2):
        with host_workers.open_envs(factory, [0], workers) as envs:
            played[workers] = envs.banks[0].evaluate(policies, plan)
    np.testing.assert_allclose(played[0].returns, [p.total for p in alone], rtol=1e-5)
    np.testing.assert_array_equal(played[0].lengths, [p.steps for p in alone])
    for name in LIFT_METRICS:
        np.testing.assert_allclose(played[0].metric_sums[name], [p.metric_sums[name] for p in alone], rtol=1e-5)
    for field in ("returns", "lengths"):
        np.testing.assert_array_equal(getattr(played[2], field), getattr(played[0], field), err_msg=field)


# Door's latch (a spring joint with friction loss and no armature) is where C MuJoCo's and MJX's 5-iteration Newton
# solutions differ first, by ~3e-4 rad at step 1: the observation entries it drives are left out of the gate.
LATCH_DRIVEN = {"Lift": [], "Door": [3, 4, 5, 10, 11, 12, 13]}  # handle_pos, handle_to_eef_pos, handle_qpos


@pytest.mark.slow
@pytest.mark.parametrize("task", ["Lift", "Door"])
def test_native_agrees_with_mjx_over_an_episode(task):
    """Same model, start and actions for 500 steps: the observations agree to 5e-4 (Door's latch-driven entries
    aside) over the first 10 steps, and the steps where the engines part are reported (at contact: the fingers
    closing on the cube, Lift step 37 scripted; benchmarks/results/native_twin_cpu.json). Measured: Lift 2.3e-4
    under these tests' XLA -O1 (4.9e-5 at XLA's default), Door below 1e-4: float64 C physics against float32 MJX."""
    twins = parity.Twins(task, horizon=501)
    for policy in ("scripted", "random"):
        trace = parity.run(twins, 500, policy, 0)
        diff = np.abs(trace.reference["obs"] - trace.compared["obs"])
        diff[:, LATCH_DRIVEN[task]] = 0.0
        print(task, policy, "parts (obs > 1e-4, 1e-3) at steps", trace.parting(1e-4), trace.parting(1e-3))
        assert diff[:11].max() < 5e-4, (policy, diff[:11].max(1))


def test_the_cli_trains_on_the_native_backend_and_evaluates_its_policies_there(tmp_path, capsys):
    """`--backend mujoco` end to end: the CLI trains native Lift (K = 2, 2 chunks), writes its run folder, and
    `experiments.evaluate --backend mujoco` plays the policies it wrote; auto picks it on a CPU for K > 1."""
    from experiments import cli, evaluate, resume, run_args

    assert run_args.RunArgs(envs_per_seed=1).resolved_backend() == "robosuite"
    assert run_args.RunArgs(envs_per_seed=10).resolved_backend() == "mujoco"
    out = str(tmp_path / "lift")
    flags = ["--env", "Lift", "--algo", "sac", "--seeds", "1", "--envs-per-seed", "2", "--steps", "400", "--warmup",
             "200", "--eval-every", "200", "--eval-episodes", "1", "--hidden", "16,16", "--batch-size", "16",
             "--workers", "0", "--no-progress", "--out", out]
    assert cli.main([*flags]) == 0  # auto: mujoco here
    config = resume.saved_args(out)
    assert config.backend == "auto" and json_backend(out) == "mujoco"
    capsys.readouterr()
    assert evaluate.main([out, "--backend", "mujoco", "--episodes", "1", "--workers", "1"]) == 0
    assert "mujoco sac seed 0: mean return" in capsys.readouterr().out


def json_backend(run_dir: str) -> str:
    from experiments import rundir

    return rundir.read_config(run_dir)["backend"]


def test_an_arm_stretched_to_a_singular_pose_gets_finite_torques():
    """Regression: constant saturated actions drive the arm to stretched, near-singular poses, where the undamped
    float32 operational-space inverse gave NaN torques and C MuJoCo reported "Nan, Inf or huge value in CTRL" (MJX
    steps such torques into a non-finite state). envs.osc.spd_inverse now damps near-singular inputs. With the
    damping off (osc.CONDITIONING = 0), under the tests' XLA -O1, envs 3, 4, 1 and 7 got the warning first at steps
    127, 131, 175 and 198 (`python -m benchmarks.singular_poses`, benchmarks/results/singular_poses_cpu_O1.json);
    with it, none in 500 steps."""
    actions = np.array([[1, 1, 1, 1], [1, 0, 0, 0], [-1, 0, 0, 0], [0, 1, 0, 0], [0, -1, 0, 0], [0, 0, 1, 0],
                        [0, 0, -1, 1], [1, 1, -1, -1]], np.float32)
    env = envs.make("Lift", backend="mujoco", n=len(actions))
    env.reset(np.asarray(jax.random.split(jax.random.PRNGKey(0), len(actions))))
    diverged = sum(int(np.sum(env.step(actions).metrics["diverged"])) for _ in range(200))
    bad = [int(d.warning[mujoco.mjtWarning.mjWARN_BADCTRL].number) for d in env.datas]
    assert bad == [0] * len(actions) and diverged == 0, (bad, diverged)


def test_a_batch_continues_exactly_from_its_saved_state(lift):
    """get_state (pickled, as a checkpoint keeps it) then set_state into another batch: the next steps are the
    ones the batch itself takes, bit for bit, across an episode's auto-reset (steps 4 and 8 end episodes)."""
    import pickle

    moves = actions(5, 10)
    lift.reset(keys(2))
    for a in moves[:3]:
        lift.step(a)
    saved = pickle.loads(pickle.dumps(lift.get_state()))
    other = native.NativeEnv(lift.task, N)
    other.reset(keys(9))  # other episodes, all replaced
    other.set_state(saved)
    for a in moves[3:]:
        mine, theirs = lift.step(a), other.step(a)
        jax.tree.map(np.testing.assert_array_equal, theirs, mine)
        for name, value in lift.metrics.items():
            np.testing.assert_array_equal(other.metrics[name], value, err_msg=name)
    with pytest.raises(ValueError, match=r"^NativeEnv.set_state: 2 env states for a batch of 3"):
        other.set_state(saved[:2])
