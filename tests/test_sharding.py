"""Runs split over a 4-device mesh (forced host devices) give the results of the same runs on one device."""
import csv
import os
import subprocess
import sys
import textwrap

import pytest

from experiments import cli
from tests.pendulum_env import PendulumEnv

ROOT = os.path.dirname(os.path.dirname(__file__))
FLAGS = ["--seeds", "4", "--algo", "sac", "--steps", "800", "--warmup", "400", "--eval-every", "400",
         "--eval-episodes", "2", "--hidden", "32,32", "--batch-size", "32", "--no-progress", "--backend", "mjx"]

SCRIPT = textwrap.dedent("""
    import sys
    import jax
    from experiments import cli
    from tests.pendulum_env import PendulumEnv

    cli.make_env = lambda name, backend: PendulumEnv()
    real_chunk = cli.Program.chunk

    def chunk(self, runs, start_step):
        leaf = jax.tree.leaves(runs)[0]
        print("devices holding the runs:", len(leaf.sharding.device_set), flush=True)
        return real_chunk(self, runs, start_step)

    cli.Program.chunk = chunk
    sys.exit(cli.main(sys.argv[1:]))
""")


def rows(run_dir):
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        return list(csv.DictReader(f))


def test_four_device_mesh_equals_one_device(tmp_path, monkeypatch):
    one, four = str(tmp_path / "one"), str(tmp_path / "four")
    monkeypatch.setattr(cli, "make_env", lambda name, backend: PendulumEnv())
    assert cli.main(["--out", one, *FLAGS]) == 0
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "PYTHONPATH": ROOT}
    proc = subprocess.run([sys.executable, "-c", SCRIPT, "--out", four, *FLAGS], cwd=ROOT, env=env,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "devices holding the runs: 4" in proc.stdout
    a, b = rows(one), rows(four)
    assert [(r["step"], r["seed"]) for r in a] == [(r["step"], r["seed"]) for r in b]
    # The first chunk is warm-up: uniform-random actions from each run's keys, so the training returns match
    # exactly; the evaluation of the initial policies to float32 rounding of the matmuls. (Later chunks are not
    # compared: once updates run, rounding differences between partitioned and whole programs compound.)
    for ra, rb in zip(a[:4], b[:4]):
        assert ra["train_return"] == rb["train_return"]
        assert float(ra["eval_return"]) == pytest.approx(float(rb["eval_return"]), rel=1e-3)
