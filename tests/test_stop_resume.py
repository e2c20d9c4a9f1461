"""Host-stepped runs through the CLI, stopped and resumed: killed at several moments (in process, an exception
raised at that moment stands in for SIGKILL: nothing of ours runs after it; tests/test_train.py SIGKILLs the CLI
itself), then SIGTERM and Ctrl-C (SIGINT) to a CLI in a process of its own. Every resumed run logs the
uninterrupted run's rows exactly.

Robosuite's and the native task's episodes are cut to ``HORIZON`` steps here, so the kills land within training
episodes, within evaluation episodes and after checkpoints within chunks.
"""
import csv
import os
import signal
import subprocess
import sys
import time

import pytest

from dspear_jax import checkpoint, host_loop, host_workers
from experiments import cli
from tests import sigkill
from tests.pendulum_env import cli_main_on_pendulum

HORIZON = 20
TINY = ["--env", "Lift", "--seeds", "1", "--steps", "100", "--warmup", "32", "--eval-every", "50", "--eval-episodes",
        "1", "--batch-size", "16", "--hidden", "16,16", "--workers", "0", "--no-progress"]
BACKEND_FLAGS = {"robosuite": ["--backend", "robosuite"],  # the default CPU job's backend: one env per seed
                 "mujoco": ["--backend", "mujoco", "--envs-per-seed", "2"]}  # a batch of 2 native envs


def short_robosuite(name, backend, physics=None):
    """``experiments.tasks.make_env`` with ``HORIZON``-step episodes."""
    import envs

    return envs.make(name, backend=backend, horizon=HORIZON)


def short_native(name, physics=None):
    """``experiments.tasks.native_factory`` with ``HORIZON``-step episodes."""
    from envs.mjx_env import EnvConfig
    from envs.native import Factory

    return Factory(name, EnvConfig(horizon=HORIZON))


def use_short_episodes(patch: pytest.MonkeyPatch) -> None:
    patch.setattr(cli, "make_env", short_robosuite)
    patch.setattr(cli, "native_factory", short_native)


@pytest.fixture(autouse=True)
def short_episodes(monkeypatch):
    use_short_episodes(monkeypatch)


def rows(run_dir, name="metrics.csv"):
    with open(os.path.join(run_dir, name), newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """backend -> the run folder of the uninterrupted run (checkpoints at chunk ends only)."""
    made = {}

    def run(backend):
        if backend not in made:
            out = str(tmp_path_factory.mktemp(backend) / "whole")
            with pytest.MonkeyPatch.context() as patch:
                use_short_episodes(patch)
                assert cli.main([*TINY, *BACKEND_FLAGS[backend], "--checkpoint-minutes", "0", "--out", out]) == 0
            made[backend] = out
        return made[backend]

    return run


class Killed(BaseException):
    """Stands in for SIGKILL: nothing after it runs (BaseException: no ``except Exception`` swallows it)."""


class TickingClock:
    """host_loop's ``time``: each reading a second after the last (about 3 an iteration), so the checkpoints within
    a chunk (every 60 * --checkpoint-minutes s) come at the same iterations on any machine."""

    def __init__(self):
        self.now = 0.0

    def monotonic(self):
        self.now += 1.0
        return self.now


# Each launch dies at the n-th call of this launch of "step" (a training step of the envs) or "play" (an evaluation
# episode): mid-chunk after a checkpoint there, during the evaluation, just after the chunk's end; the last launch
# runs to the end.
KILLS = [("step", 20), ("play", 1), ("step", 6)]


# mujoco slow: tests/test_native.py continues a native batch exactly from its saved state (fast)
@pytest.mark.parametrize("backend", ["robosuite", pytest.param("mujoco", marks=pytest.mark.slow)])
def test_a_host_run_killed_at_several_moments_resumes_to_the_uninterrupted_rows(backend, uninterrupted, tmp_path,
                                                                                monkeypatch):
    """Checkpoints within chunks every 8 iterations (--checkpoint-minutes 0.4 on the ticking clock); killed at each
    of KILLS and resumed with --resume each time: the finished run's metrics.csv and eval_episodes.csv are the
    uninterrupted run's, row for row. (In this process throughout: a native evaluation played in a worker process
    differs from this process's in the last float32 bit, resumed or not; tests/test_host_workers.py moves env
    states between this process and workers.)"""
    monkeypatch.setattr(host_loop, "time", TickingClock())
    out = str(tmp_path / "killed")
    calls = {}
    for cls in (host_workers.LocalEnvs, host_workers.BatchedEnvs):
        for method, what in (("step", "step"), ("play", "play")):
            real = cls.__dict__.get(method)
            if real is None:
                continue

            def counted(self, *args, real=real, what=what):
                calls[what] = calls.get(what, 0) + 1
                if calls[what] == kill[1] and what == kill[0]:
                    raise Killed(what)
                return real(self, *args)

            monkeypatch.setattr(cls, method, counted)
    resumed_from = []
    resume = ["--resume", out, "--checkpoint-minutes", "0.4", "--no-progress", "--workers", "0"]
    for kill in KILLS:
        calls.clear()
        with pytest.raises(Killed):
            cli.main(resume if resumed_from else
                     [*TINY, *BACKEND_FLAGS[backend], "--checkpoint-minutes", "0.4", "--out", out])
        host = checkpoint.read_host(os.path.join(out, "checkpoint"))
        resumed_from.append((host["chunks_done"], host.get("chunk_steps")))
    kill = ("never", 0)
    assert cli.main(resume) == 0
    # (chunks done, steps of the next chunk done): within chunk 1 after 16 steps per run, after 48 (the last
    # checkpoint before chunk 1's evaluation), at chunk 1's end (chunk 2 had no checkpoint within yet)
    k = 2 if backend == "mujoco" else 1
    assert resumed_from == [(0, 16 * k), (0, 48), (1, None)], resumed_from
    whole = uninterrupted(backend)
    assert rows(out) == rows(whole)
    assert rows(out, "eval_episodes.csv") == rows(whole, "eval_episodes.csv")


def cli_main_with_short_episodes(argv) -> int:
    """``experiments.cli.main(argv)`` on ``HORIZON``-step episodes (for a CLI in a process of its own)."""
    with pytest.MonkeyPatch.context() as patch:
        use_short_episodes(patch)
        return cli.main(argv)


def checkpointed_within_chunk_1(out) -> bool:
    """The run's newest complete checkpoint was saved within its first chunk."""
    try:
        host = checkpoint.read_host(os.path.join(out, "checkpoint"))
    except OSError:  # none yet, or a save renamed it away while we looked
        return False
    return host["chunks_done"] == 0 and bool(host.get("chunk_steps"))


# What the run folder shows at each moment a real SIGKILL lands (the run is killed the first time it does): just
# after a checkpoint within chunk 1, while a later checkpoint is being written, between that save's renames.
SIGKILL_MOMENTS = {
    "after a checkpoint within a chunk": checkpointed_within_chunk_1,
    "mid checkpoint save": lambda out: os.path.isdir(os.path.join(out, "checkpoint.saving")),
    "between the checkpoint's renames": lambda out: os.path.isdir(os.path.join(out, "checkpoint.old")),
}


@pytest.mark.slow  # fast: the in-process kills above reach the same states at fixed moments
def test_the_default_cpu_job_sigkilled_at_several_moments_resumes_to_the_uninterrupted_rows(uninterrupted, tmp_path):
    """The default CPU job's backend (robosuite, one env per seed, tiny sizes) in a CLI process of its own, SIGKILLed
    the first time its folder shows each of SIGKILL_MOMENTS (nothing of ours runs after a SIGKILL), resumed each
    time: the finished run logs the uninterrupted run's rows."""
    import jax

    out = str(tmp_path / "killed")
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir}
    every = ["--checkpoint-minutes", "0.003"]  # a checkpoint at every safe point 0.2 s after the last
    killed = sigkill.kill_at_moments_and_resume(
        "tests.test_stop_resume:cli_main_with_short_episodes", out, [*TINY, *BACKEND_FLAGS["robosuite"], *every,
                                                                     "--out", out],
        ["--resume", out, "--no-progress", "--workers", "0", *every], SIGKILL_MOMENTS, env)
    assert killed[:2] == ["after a checkpoint within a chunk", "mid checkpoint save"], killed
    whole = uninterrupted("robosuite")
    assert rows(out) == rows(whole)
    assert rows(out, "eval_episodes.csv") == rows(whole, "eval_episodes.csv")


PENDULUM_HOST = ["--seeds", "2", "--algo", "dspear", "--steps", "800", "--warmup", "200", "--eval-every", "400",
                 "--eval-episodes", "2", "--hidden", "32,32", "--batch-size", "32", "--no-progress", "--backend",
                 "robosuite"]  # the pendulum stepped on the host, as robosuite would be


def test_sigterm_and_ctrl_c_stop_a_cli_run_cleanly_and_it_resumes_exactly(tmp_path):
    """A CLI run (the pendulum on the host) in a session of its own, signalled as a job manager's stop or a
    terminal's Ctrl-C signals it, the whole process group, each time just after a checkpoint in a chunk's first half:
    SIGTERM with 2 env workers (exit 143; the workers ignore it and hand over their envs' states), then, resumed
    in this process, SIGINT (exit 130). Each stop prints one line (the step, what was kept, the --resume command),
    no traceback, and writes the report once there is an evaluation; the run resumed to its end (in this process)
    logs the uninterrupted run's rows."""
    import jax

    whole = str(tmp_path / "whole")
    assert cli_main_on_pendulum([*PENDULUM_HOST, "--workers", "0", "--out", whole]) == 0
    out, ckpt = str(tmp_path / "stopped"), str(tmp_path / "stopped" / "checkpoint")
    launch = [sys.executable, "-c", "import sys; from tests.pendulum_env import cli_main_on_pendulum; "
              "sys.exit(cli_main_on_pendulum(sys.argv[1:]))"]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def where():
        """(chunks done, steps of the next chunk done) of the newest checkpoint, None before the first."""
        return (lambda h: (h["chunks_done"], h.get("chunk_steps")))(checkpoint.read_host(ckpt)) \
            if checkpoint.exists(ckpt) else None

    resume = ["--resume", out, "--checkpoint-minutes", "0.005", "--workers", "0"]
    for sig, argv in ((signal.SIGTERM, [*PENDULUM_HOST, "--workers", "2", "--checkpoint-minutes", "0.005", "--out",
                                        out]), (signal.SIGINT, resume)):
        before = where()
        proc = subprocess.Popen(launch + argv, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, start_new_session=True)
        while proc.poll() is None:
            now = where()
            if now not in (before, None) and now[1] is not None and now[1] <= 200 and (
                    sig != signal.SIGINT or os.path.exists(os.path.join(out, "metrics.csv"))):
                os.killpg(proc.pid, sig)
                signalled = time.monotonic()
                break
            time.sleep(0.01)
        stdout, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 128 + sig, stderr[-3000:]
        assert time.monotonic() - signalled < 60  # seconds, here; the machine is shared
        assert "Traceback" not in stdout + stderr, stderr[-3000:]
        stopped = [line for line in stderr.splitlines() if line.startswith("stopped by")]
        assert len(stopped) == 1 and stopped[0].startswith(f"stopped by {signal.Signals(sig).name} at step "), stderr
        assert "with the host envs' states" in stopped[0] and stopped[0].endswith(
            f"continue with python -m experiments.lift --resume {out}"), stopped[0]
        steps = int(stopped[0].split(" at step ")[1].split(" ")[0].replace(",", ""))
        chunks, within = where()
        assert chunks * 400 + (within or 0) == steps  # checkpointed where it stopped (here: at the next iteration)
        if sig == signal.SIGINT:
            assert "report written" in stopped[0]
            for name in ("table.md", "curves.png"):
                assert os.path.getsize(os.path.join(out, name)) > 0, name
    assert cli_main_on_pendulum(resume) == 0  # to its end in this process: one Python start-up fewer
    assert rows(out) == rows(whole)
    assert rows(out, "eval_episodes.csv") == rows(whole, "eval_episodes.csv")


def test_a_checkpoint_without_host_env_states_resumes_with_new_episodes_and_says_so(tmp_path, capsys):
    """A host-stepped checkpoint of an older version (no host_state.pkl) still resumes: new training episodes,
    and a one-line note on stderr saying so."""
    out = str(tmp_path / "older")
    flags = [a if a != "800" else "400" for a in PENDULUM_HOST]
    assert cli_main_on_pendulum([*flags, "--workers", "0", "--out", out]) == 0
    os.remove(os.path.join(out, "checkpoint", checkpoint.HOST_STATE_FILE))
    capsys.readouterr()
    assert cli_main_on_pendulum(["--resume", out, "--steps", "800", "--no-progress", "--workers", "0"]) == 0
    notes = [line for line in capsys.readouterr().err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "holds no host env states" in notes[0] and "new training episodes" in notes[0]
    assert [int(r["step"]) for r in rows(out)] == [400, 400, 800, 800]
