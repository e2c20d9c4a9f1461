"""experiments.evaluate on runs of either backend, in this process and over worker processes."""
import os

import numpy as np
import pytest

from experiments import cli, evaluate, render
from tests import pendulum_env
from tests.pendulum_env import PendulumEnv, cli_main_on_pendulum

SMALL = ["--steps", "400", "--warmup", "200", "--eval-every", "200", "--eval-episodes", "2", "--hidden", "16,16",
         "--batch-size", "16", "--no-progress", "--seeds", "2", "--algo", "dspear,sac"]


@pytest.fixture(autouse=True)
def pendulum(monkeypatch):
    monkeypatch.setattr(cli, "make_env", pendulum_env.make_env)  # picklable: host env workers build it too


@pytest.fixture(scope="module")
def mjx_run(tmp_path_factory) -> str:
    """One fused run the tests below only read (evaluate --backend mjx writes nothing into it)."""
    out = str(tmp_path_factory.mktemp("runs") / "mjx")
    assert cli_main_on_pendulum([*SMALL, "--backend", "mjx", "--out", out]) == 0
    return out


@pytest.mark.parametrize("backend", ["robosuite", "mjx"])
def test_evaluate_reads_a_run_of_either_backend(backend, tmp_path, capsys, request):
    """Regression: evaluate rebuilt every run's program with the fused (mjx) layout, so a run trained on the CPU's
    default host-stepped backend could never be read back."""
    if backend == "mjx":
        out = request.getfixturevalue("mjx_run")
    else:
        out = str(tmp_path / backend)
        assert cli_main_on_pendulum([*SMALL, "--backend", backend, "--out", out]) == 0
    assert evaluate.main([out, "--backend", "mjx"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("mjx ")]
    assert sorted(line.split(":")[0] for line in lines) == [f"mjx {a} seed {s}" for a in ("dspear", "sac")
                                                           for s in (0, 1)]
    assert all(np.isfinite(float(line.rsplit(" ", 1)[1])) for line in lines)


def test_host_evaluation_is_the_same_over_workers_as_in_process(mjx_run):
    """The host-env evaluation (the pendulum stands in for robosuite) spread over 2 fresh processes gives exactly
    the returns one process does, each seed its own policy's."""
    _, program, runs, _ = evaluate.load_policies(mjx_run)
    pairs = [(label, algo, first + i, i) for label, (algo, first) in program.groups.items() for i in (0, 1)]
    alone = evaluate.host_returns(program, runs, pairs, PendulumEnv, 2, workers=1)
    spread = evaluate.host_returns(program, runs, pairs, PendulumEnv, 2, workers=2)
    assert len(alone) == 4 and all(len(r) == 2 for r in alone)
    assert spread == alone
    assert len({tuple(r) for r in alone}) == 4  # four policies, four different sets of returns


def test_a_run_exports_its_policies_and_evaluate_plays_one(mjx_run, monkeypatch, capsys):
    """Every run writes policies/<label>_seed<s>.policy; the loaded actor acts as the checkpoint's, and evaluate
    plays the file alone with the seeds of that seed's evaluation."""
    import jax

    import envs
    from dspear_jax import host_workers, policy

    out = mjx_run
    assert sorted(os.listdir(os.path.join(out, "policies"))) == [f"{a}_seed{s}.policy" for a in ("dspear", "sac")
                                                                 for s in (0, 1)]
    _, program, runs, _ = evaluate.load_policies(out)
    learner = jax.tree.map(lambda x: x[1], runs["sac"].learner)
    obs = np.random.default_rng(0).normal(size=(5, PendulumEnv.observation_size)).astype(np.float32)
    loaded = policy.load(os.path.join(out, "policies", "sac_seed1.policy"))
    np.testing.assert_allclose(loaded.act(obs), program.trainers["sac"].act(learner, obs, jax.random.PRNGKey(0), True),
                               atol=1e-6)
    monkeypatch.setattr(envs, "make", lambda name, backend="robosuite", **kw: PendulumEnv())
    capsys.readouterr()
    assert evaluate.main([os.path.join(out, "policies", "sac_seed1.policy"), "--episodes", "2"]) == 0
    printed = capsys.readouterr().out
    greedy = jax.jit(lambda obs: program.trainers["sac"].act(learner, obs, jax.random.PRNGKey(0), True))
    expected = [float(host_workers.play_episode(PendulumEnv(), greedy, render.episode_key(1, e))[0]) for e in (0, 1)]
    assert f"mean return {np.mean(expected):.2f}" in printed
