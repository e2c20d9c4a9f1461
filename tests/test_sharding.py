"""Runs split over a 4-device mesh (forced host devices) give the results of the same runs on one device."""
import csv
import os
import subprocess
import sys
import textwrap

import pytest

from experiments import cli
from tests.pendulum_env import cli_main_on_pendulum

ROOT = os.path.dirname(os.path.dirname(__file__))
FLAGS = ["--seeds", "4", "--algo", "sac", "--steps", "800", "--warmup", "400", "--eval-every", "400",
         "--eval-episodes", "2", "--hidden", "32,32", "--batch-size", "32", "--no-progress", "--backend", "mjx"]

SCRIPT = textwrap.dedent("""
    import sys
    import jax
    from dspear_jax import runner
    from experiments import cli
    from tests.pendulum_env import PendulumEnv

    cli.make_env = lambda name, backend, physics=None: PendulumEnv()
    real_chunk = runner.FusedRunner.chunk

    def chunk(self, runs, start_step, *rest):
        leaf = jax.tree.leaves(runs)[0]
        print("devices holding the runs:", len(leaf.sharding.device_set), flush=True)
        return real_chunk(self, runs, start_step, *rest)

    runner.FusedRunner.chunk = chunk
    sys.exit(cli.main(sys.argv[1:]))
""")


def rows(run_dir):
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def one_device(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("sharding") / "one")
    assert cli_main_on_pendulum(["--out", out, *FLAGS]) == 0
    return rows(out)


def four_devices(out, *flags):
    env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4",
           "PYTHONPATH": ROOT}
    proc = subprocess.run([sys.executable, "-c", SCRIPT, "--out", out, *FLAGS, *flags], cwd=ROOT, env=env,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout, rows(out)


def assert_same_runs(a, b):
    assert [(r["step"], r["seed"]) for r in a] == [(r["step"], r["seed"]) for r in b]
    # The first chunk is warm-up: uniform-random actions from each run's keys, so the training returns match
    # exactly; the evaluation of the initial policies to float32 rounding of the matmuls.
    first_chunk = [r for r in a if r["step"] == a[0]["step"]]
    for ra, rb in zip(first_chunk, b):
        assert ra["train_return"] == rb["train_return"]
        assert float(ra["eval_return"]) == pytest.approx(float(rb["eval_return"]), rel=1e-3)
    # After 400 updates: the same learning, up to rounding differences of partitioned and whole computations, which
    # compound over updates (a run on the wrong device, or a seed's key on another run, is off by far more).
    for ra, rb in zip(a[len(first_chunk):], b[len(first_chunk):]):
        for key in ("critic_loss", "q_mean", "alpha"):
            assert float(ra[key]) == pytest.approx(float(rb[key]), rel=2e-2, abs=1e-3), (key, ra["seed"])


@pytest.mark.slow  # the padded test below makes the same comparison on the same mesh, for 3 of these 4 seeds
def test_four_device_mesh_equals_one_device(one_device, tmp_path):
    stdout, four = four_devices(str(tmp_path / "four"))
    assert "devices holding the runs: 4" in stdout
    assert_same_runs(one_device, four)


def test_seeds_are_padded_to_fill_every_device_and_the_padding_is_dropped(one_device, tmp_path):
    stdout, three = four_devices(str(tmp_path / "three"), "--seeds", "3")
    assert "devices holding the runs: 4" in stdout  # 3 seeds + 1 padding run, one per device
    assert {r["seed"] for r in three} == {"0", "1", "2"}
    assert_same_runs([r for r in one_device if r["seed"] != "3"], three)


@pytest.mark.slow
def test_devices_flag_takes_the_first_n_devices(tmp_path):
    stdout, _ = four_devices(str(tmp_path / "two"), "--devices", "2")
    assert "devices holding the runs: 2" in stdout


def test_bad_devices_flag_fails_cleanly(capsys):
    assert cli.main(["--devices", "99", "--backend", "mjx", "--no-progress"]) == 2
    assert "--devices 99" in capsys.readouterr().err
