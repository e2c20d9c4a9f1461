"""The fused training computation on the real MJX Lift env, built and lowered the way every GPU call builds it.

The other fused tests stand a JAX pendulum in for the task; this one goes through ``envs/mjx_env.py``, the group's
one batched env step with the evaluation lanes, and the drain, at toy sizes (1 algorithm, 1 seed, K = 2, an 8-unit
network): ``--dry-run`` traces and lowers the chunk and the drain without compiling them (about 75 s of CPU on a
2-core machine, almost all of it tracing MJX under vmap).
"""
import pytest

from experiments import cli

TOY = ["--env", "Lift", "--algo", "sac", "--seeds", "1", "--envs-per-seed", "2", "--steps", "40", "--warmup", "8",
       "--eval-every", "20", "--eval-episodes", "1", "--hidden", "8", "--batch-size", "8", "--backend", "mjx"]


@pytest.mark.slow  # ~150 CPU-s of compiling; run it (pytest -m slow) before any GPU call, with the program's DRY_RUN
def test_the_fused_mjx_lift_computation_builds_and_lowers(tmp_path, capsys):
    out = str(tmp_path / "lift")
    assert cli.main([*TOY, "--out", out, "--dry-run"]) == 0
    printed = capsys.readouterr().out
    assert "backend: fused (environment inside the compiled computation)" in printed
    # K = 2 training envs and, for a 500-step horizon over 10 iterations a chunk, 50 lanes of 1 episode
    assert "env batch: {'training': 2, 'evaluation_lanes': 50, 'total': 52}" in printed
    assert "lowered s: " in printed
