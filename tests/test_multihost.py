"""Two processes (jax.distributed on localhost) run one computation over their devices' mesh: the same results as one
process on one device, process 0 alone writing, and a resume across processes. The fast test splits two tiny runs
over one device per process; the slow ones split four over two devices per process and resume."""
import csv
import os
import socket
import subprocess
import sys
import tempfile
import textwrap

import jax
import pytest

from experiments import run_args
from tests.pendulum_env import cli_main_on_pendulum

ROOT = os.path.dirname(os.path.dirname(__file__))
TINY = ["--seeds", "2", "--algo", "sac", "--steps", "200", "--warmup", "100", "--eval-every", "100",
        "--eval-episodes", "1", "--hidden", "8,8", "--batch-size", "8", "--no-progress", "--backend", "mjx"]
FLAGS = ["--seeds", "4", "--algo", "sac", "--steps", "800", "--warmup", "400", "--eval-every", "400",
         "--eval-episodes", "2", "--hidden", "32,32", "--batch-size", "32", "--no-progress", "--backend", "mjx"]

SCRIPT = textwrap.dedent("""
    import os, sys
    import jax
    from dspear_jax import checkpoint
    from experiments import cli
    from tests.pendulum_env import PendulumEnv

    cli.make_env = lambda name, backend, physics=None: PendulumEnv()
    real_save = checkpoint.save

    def save(*args, **kwargs):  # STOP_AFTER_FIRST_SAVE: every process dies right after the first checkpoint
        real_save(*args, **kwargs)
        if os.environ.get("STOP_AFTER_FIRST_SAVE"):
            os._exit(0)

    checkpoint.save = save
    status = cli.main(sys.argv[1:])
    print("process", jax.process_index(), "of", jax.process_count(), "devices", len(jax.devices()), flush=True)
    sys.exit(status)
""")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def two_processes(args, stop_after_first_save=False, devices_per_process=2):
    """Launch the CLI in two processes of ``devices_per_process`` CPU devices each; return their (returncode, stdout,
    stderr). They share the suite's compilation cache."""
    flags = os.environ.get("XLA_FLAGS", "")
    if devices_per_process > 1:
        flags += f" --xla_force_host_platform_device_count={devices_per_process}"
    env = {**os.environ, "XLA_FLAGS": flags.strip(), "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir,
           "PYTHONPATH": ROOT, "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{free_port()}", "JAX_NUM_PROCESSES": "2"}
    env.pop("STOP_AFTER_FIRST_SAVE", None)
    if stop_after_first_save:
        env["STOP_AFTER_FIRST_SAVE"] = "1"
    files = [(tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")) for _ in range(2)]  # no pipe can fill
    procs = [subprocess.Popen([sys.executable, "-c", SCRIPT, *args, "--distributed"], cwd=ROOT,
                              env={**env, "JAX_PROCESS_ID": str(i)}, stdout=out, stderr=err, text=True)
             for i, (out, err) in enumerate(files)]
    results = []
    for proc, (out, err) in zip(procs, files):
        proc.wait(timeout=900)
        out.seek(0), err.seek(0)
        results.append((proc.returncode, out.read(), err.read()))
    return results


def rows(run_dir):
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        return list(csv.DictReader(f))


def check_processes(results, devices):
    for code, _, err in results:
        assert code == 0, err[-3000:]
    assert sorted(out.split("process ")[-1].split()[0] for _, out, _ in results) == ["0", "1"]
    assert all(f"of 2 devices {devices}" in out for _, out, _ in results)


@pytest.mark.slow  # two launches of two processes each (~65 CPU-s); multi-process machines are not lent now
def test_two_processes_of_one_device_split_two_runs_and_match_one_process(tmp_path):
    one, spread = str(tmp_path / "one"), str(tmp_path / "spread")
    assert cli_main_on_pendulum(["--out", one, *TINY]) == 0
    check_processes(two_processes(["--out", spread, *TINY], devices_per_process=1), devices=2)
    a, b = rows(one), rows(spread)
    assert [(r["step"], r["seed"]) for r in a] == [(r["step"], r["seed"]) for r in b] and len(a) == 4
    for ra, rb in zip(a[:2], b[:2]):  # the warm-up chunk, as tests/test_sharding.py explains
        assert ra["train_return"] == rb["train_return"]
        assert float(ra["eval_return"]) == pytest.approx(float(rb["eval_return"]), rel=1e-3)
    assert sorted(os.listdir(spread)) == sorted(os.listdir(one))  # process 1 wrote nothing of its own


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("multihost")
    one, spread = str(base / "one"), str(base / "spread")
    assert cli_main_on_pendulum(["--out", one, *FLAGS]) == 0
    return dict(one=one, spread=spread, full=two_processes(["--out", spread, *FLAGS]))


@pytest.mark.slow  # two-process launches (~80 s on 2 cores); the tiny test above keeps the split fast
def test_two_processes_split_the_runs_over_four_devices_and_match_one_device(runs):
    check_processes(runs["full"], devices=4)
    a, b = rows(runs["one"]), rows(runs["spread"])
    assert [(r["step"], r["seed"]) for r in a] == [(r["step"], r["seed"]) for r in b]
    for ra, rb in zip(a[:4], b[:4]):  # the warm-up chunk, as tests/test_sharding.py explains
        assert ra["train_return"] == rb["train_return"]
        assert float(ra["eval_return"]) == pytest.approx(float(rb["eval_return"]), rel=1e-3)
    for name in ("config.json", "table.md", "curves.png"):
        assert os.path.exists(os.path.join(runs["spread"], name)), name


@pytest.mark.slow  # two more two-process launches; the fast test above covers the split itself
def test_a_multi_process_run_stopped_and_resumed_equals_the_uninterrupted_one(runs, tmp_path):
    resumed = str(tmp_path / "resumed")
    stopped = two_processes(["--out", resumed, *FLAGS], stop_after_first_save=True)
    continued = two_processes(["--resume", resumed, "--no-progress"])
    for code, _, err in stopped + continued:
        assert code == 0, err[-3000:]
    assert rows(resumed) == rows(runs["spread"])


def test_distributed_refuses_host_stepped_envs():
    with pytest.raises(run_args.UsageError, match="--backend mjx"):
        run_args.RunArgs(distributed=True, backend="robosuite").validate()
