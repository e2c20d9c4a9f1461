"""experiments.evaluate: a run's exported policies alone, played in the backend asked for (either backend's run in
either backend), in this process and over worker processes."""
import os
import shutil

import jax
import numpy as np
import pytest

from dspear_jax import checkpoint, policy
from dspear_jax.episodes import evaluation_keys, play_episode
from experiments import cli, evaluate, resume, rundir
from tests import pendulum_env
from tests.pendulum_env import READ_RUN_FLAGS, PendulumEnv, cli_main_on_pendulum


@pytest.fixture(autouse=True)
def pendulum(monkeypatch):
    # Picklable: host env workers build it too. The pendulum stands in for every task and backend.
    monkeypatch.setattr(cli, "make_env", pendulum_env.make_env)
    monkeypatch.setattr(evaluate, "make_env", pendulum_env.make_env)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, str]:
    """A run of each training backend, which the tests below only read (or copy)."""
    out = {}
    for backend in ("mjx", "robosuite"):
        out[backend] = str(tmp_path_factory.mktemp("runs") / backend)
        workers = ["--workers", "1"] if backend == "robosuite" else []
        assert cli_main_on_pendulum([*READ_RUN_FLAGS, "--backend", backend, *workers, "--out", out[backend]]) == 0
    return out


def greedy_returns(path: str, seed: int, episodes: int) -> list[float]:
    """The oracle: one exported policy played episode by episode on the host with the evaluation's resets."""
    pi = policy.load(path)
    return [float(play_episode(PendulumEnv(), pi.act, key)[0]) for key in evaluation_keys(seed, episodes)]


@pytest.mark.parametrize("trained", ["mjx", "robosuite"])
@pytest.mark.parametrize("backend", ["mjx", "robosuite"])
def test_a_run_of_either_backend_is_evaluated_in_either_from_its_policy_files_alone(trained, backend, runs, tmp_path,
                                                                                    capsys):
    """Regression: evaluate rebuilt the runner and restored the whole checkpoint (replay included) to
    read actor parameters, and evaluated in the training env (--backend mjx on a CPU-trained run failed)."""
    run = str(tmp_path / "run")
    shutil.copytree(runs[trained], run)
    shutil.rmtree(rundir.checkpoint_dir(run))  # the policies alone must do
    assert not checkpoint.exists(rundir.checkpoint_dir(run))
    capsys.readouterr()
    assert evaluate.main([run, "--backend", backend, "--episodes", "2", "--workers", "1"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith(f"{backend} ")]
    assert [line.split(":")[0] for line in lines] == [f"{backend} {a} seed {s}" for a in ("dspear", "td3")
                                                      for s in (0, 1)]
    for line, (a, s) in zip(lines, [(a, s) for a in ("dspear", "td3") for s in (0, 1)]):
        played = [float(r) for r in line.split(": ", 2)[2].split(", ")]
        expected = greedy_returns(os.path.join(run, "policies", f"{a}_seed{s}.policy"), s, 2)
        assert played == pytest.approx(expected, abs=0.006), (a, s)  # printed to 2 decimals
    assert os.path.exists(os.path.join(run, rundir.ROBOSUITE_CSV)) == (backend == "robosuite")


def test_host_evaluation_is_the_same_over_workers_as_in_process(runs):
    """The host-env evaluation (the pendulum stands in for robosuite) spread over 2 fresh processes gives exactly
    the returns one process does, each seed its own policy's."""
    policies = rundir.read_policies(runs["mjx"])
    assert [(p.meta["algorithm"], p.meta["seed"]) for p in policies] == [(a, s) for a in ("dspear", "td3")
                                                                         for s in (0, 1)]
    alone = evaluate.host_returns(policies, PendulumEnv, 2, workers=1)
    spread = evaluate.host_returns(policies, PendulumEnv, 2, workers=2)
    assert len(alone) == 4 and all(len(r) == 2 for r in alone)
    assert spread == alone
    assert len({tuple(r) for r in alone}) == 4  # four policies, four different sets of returns


def test_a_policy_file_is_evaluated_alone_and_acts_as_its_checkpoint(runs, capsys):
    out = runs["mjx"]
    assert sorted(os.listdir(os.path.join(out, "policies"))) == [f"{a}_seed{s}.policy" for a in ("dspear", "td3")
                                                                 for s in (0, 1)]
    # The file's actor is the checkpoint's learner's (restored through the runner that wrote it).
    args = resume.saved_args(out)
    runner = cli.restoring_runner(args, rundir.resume_state(out))
    restored, _ = checkpoint.restore(rundir.checkpoint_dir(out), runner.template())
    learner = jax.tree.map(lambda x: x[1], restored["td3"].learner)
    obs = np.random.default_rng(0).normal(size=(5, PendulumEnv.observation_size)).astype(np.float32)
    path = os.path.join(out, "policies", "td3_seed1.policy")
    np.testing.assert_allclose(policy.load(path).act(obs),
                               runner.trainers["td3"].act(learner, obs, jax.random.PRNGKey(0), True), atol=1e-6)
    capsys.readouterr()
    assert evaluate.main([path, "--episodes", "2", "--workers", "1"]) == 0
    assert f"mean return {np.mean(greedy_returns(path, 1, 2)):.2f}" in capsys.readouterr().out


def test_a_folder_without_policies_is_refused_in_one_line(tmp_path, capsys):
    assert evaluate.main([str(tmp_path), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "no policies" in err and "not a run directory" in err


def test_a_runs_policies_play_its_recorded_physics_on_its_engine_and_the_other_engines_defaults_there():
    """An MJX run recorded before MJX's default became 10 / 8 plays on MJX at its recorded 10 / 50 (a changed default
    never changes its scene); on C MuJoCo at C MuJoCo's defaults with its --physics over them (MJX's 8 line-search
    trips throw C MuJoCo's cube); robosuite simulates with its own."""
    import dataclasses

    from envs.scene import PhysicsConfig

    recorded = dataclasses.asdict(PhysicsConfig())  # 10 / 50, as table/lift-dspear recorded it
    config = {"args": {"physics": "iterations=20"}, "backend": "mjx", "physics": recorded}
    assert evaluate.run_physics(config, "mjx") == PhysicsConfig() != PhysicsConfig.for_engine("mjx")
    assert evaluate.run_physics(config, "mujoco") == PhysicsConfig(iterations=20)
    assert evaluate.run_physics(config, "robosuite") is None
    older = {"args": {"physics": "iterations=20"}, "backend": "mjx"}  # no record: its flag over the defaults
    assert evaluate.run_physics(older, "mjx") == PhysicsConfig.for_engine("mjx", iterations=20)
    robosuites = {"args": {"physics": ""}, "backend": "robosuite", "physics": None}
    assert evaluate.run_physics(robosuites, "mujoco") == PhysicsConfig()
    with pytest.raises(ValueError, match="no_such_setting"):
        evaluate.run_physics({**config, "physics": {**recorded, "no_such_setting": 1}}, "mjx")
