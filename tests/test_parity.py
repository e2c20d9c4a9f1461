"""Parity gates of issue 4: the MJX envs against robosuite itself (envs.parity).

MJX compiles for minutes on a CPU (tests/conftest.py keeps a persistent compilation cache). Each task's
jitted functions are built once per module and shared by its tests.
"""
import jax
import numpy as np
import pytest

from envs import parity
from envs.robosuite_env import RobosuiteConfig


# Door slow: its MJX compile is the suite's dearest (~150 CPU-s); test_envs_mjx keeps MJX Door fast, and the
# slow fidelity gates play MJX Door against robosuite on every start
@pytest.fixture(scope="module", params=["Lift", pytest.param("Door", marks=pytest.mark.slow)])
def backends(request):
    return parity.Backends(request.param, RobosuiteConfig(hard_reset=False))


def test_reset_to_reproduces_robosuites_observation_and_reward_terms(backends):
    """Observations to 1e-5; the reward terms of the state (what its shaped reward is made of) to 1e-6."""
    rs_state, mjx_state = backends.start(jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(mjx_state.obs), rs_state.obs, atol=1e-5)
    assert float(mjx_state.reward) == float(rs_state.reward) == 0.0
    assert set(mjx_state.metrics) == set(rs_state.metrics)
    for name, value in rs_state.metrics.items():
        np.testing.assert_allclose(float(mjx_state.metrics[name]), value, atol=1e-6, err_msg=name)


def test_random_actions_track_robosuite_within_1cm(backends):
    trace = parity.run(backends, steps=50, policy="random", seed=1)
    errors = trace.errors()
    print(parity.report(trace, rows=5))
    assert errors["eef"].max() < 0.01, parity.report(trace)
    assert errors["object"].max() < 0.01, parity.report(trace)


def test_scripted_policy_succeeds_on_mjx(backends):
    """The scripted policy (shown to succeed in robosuite by test_robosuite_env) also succeeds on MJX within 200
    steps and stays successful for 20 (1 s). Seen: Lift from step 38. Door failed to stay open while its latch tip
    was a cylinder: MJX's capsule-cylinder distance missed the frame post, so the door swung past the latch at step
    80 and fell back (robosuite opens it at 106; envs/scene.py's LATCH_TIP)."""
    succeeded = parity.scripted_closed_loop(backends, steps=200, hold=20)
    assert np.all(succeeded[-20:] == 1.0), f"success over time: {np.nonzero(succeeded)[0]}"


def test_harness_cli_writes_plot_and_arrays(backends, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(parity, "Backends", lambda task, **options: backends)  # reuse the compiled pair
    parity.main(["--env", backends.task, "--steps", "3", "--out", str(tmp_path)])
    assert "eef" in capsys.readouterr().out
    stem = tmp_path / f"parity_{backends.task}_random_seed0"
    assert stem.with_suffix(".png").stat().st_size > 0
    with np.load(stem.with_suffix(".npz")) as arrays:
        assert arrays["mjx_eef"].shape == arrays["robosuite_eef"].shape == (4, 3)


def test_run_rejects_runs_that_would_auto_reset(backends):
    with pytest.raises(ValueError, match="auto-resets"):
        parity.run(backends, steps=500)
    with pytest.raises(ValueError, match="random, scripted"):
        parity.run(backends, steps=5, policy="zero")
