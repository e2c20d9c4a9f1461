"""Training through the CLI, on the pure-JAX pendulum: outputs, resume, seeds, errors, K > 1, table."""
import csv
import dataclasses
import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from dspear_jax import algorithms, checkpoint, loop, policy, runner
from dspear_jax.episodes import evaluation_keys, play_episode
from envs.scene import PhysicsConfig
from experiments import cli, evaluate, report, resume, run_args, rundir
from tests import pendulum_env, sigkill
from tests.pendulum_env import PendulumEnv, cli_main_on_pendulum

SMALL = ["--steps", "1200", "--warmup", "200", "--eval-every", "400", "--eval-episodes", "2",
         "--hidden", "32,32", "--batch-size", "32", "--no-progress", "--backend", "mjx"]
# --backend mjx: the fused computation, with the JAX pendulum standing in for MJX; "robosuite" drives it on the host.


@pytest.fixture(autouse=True)
def pendulum(monkeypatch):
    monkeypatch.setattr(cli, "make_env", pendulum_env.make_env)  # picklable: host env workers build it too


def rows(run_dir, name="metrics.csv"):
    with open(os.path.join(run_dir, name), newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("runs") / "reference")
    assert cli_main_on_pendulum(["--seeds", "2", "--algo", "dspear", "--out", out, *SMALL]) == 0
    return out


def test_smoke_run_writes_every_output(reference_run):
    for name in ("config.json", "metrics.csv", "eval_episodes.csv", "table.md", "curves.png", "stability.png"):
        assert os.path.getsize(os.path.join(reference_run, name)) > 0, name
    assert any(f.startswith("events") for f in os.listdir(os.path.join(reference_run, "tb")))
    # config.json names the replay the run allocated (its 1,200 steps), not the registry's placeholder
    config = json.load(open(os.path.join(reference_run, "config.json")))
    assert "capacity=1200," in config["algorithms"]["dspear"]
    # and the simulation settings the run resolved (an MJX run: MJX's defaults), not only its --physics overrides ("")
    assert config["physics"]["iterations"] == 10 and config["physics"]["ls_iterations"] == 8
    assert checkpoint.exists(os.path.join(reference_run, "checkpoint"))
    metrics = rows(reference_run)
    assert [(int(r["step"]), int(r["seed"])) for r in metrics] == [(s, i) for s in (400, 800, 1200) for i in (0, 1)]
    for key in ("eval_return", "critic_loss", "actor_loss", "alpha", "entropy", "lam", "cv", "td_critic",
                "td_actor", "q_mean"):
        assert all(np.isfinite(float(r[key])) for r in metrics), key
    assert len(rows(reference_run, "eval_episodes.csv")) == 3 * 2 * 2
    assert "| dspear (ours) | dspear (paper) |" in open(os.path.join(reference_run, "table.md")).read()
    timing = rows(reference_run, "timing.csv")
    assert [int(r["step"]) for r in timing] == [400, 800, 1200]
    for r in timing:  # 2 logged runs x 400 steps per chunk
        assert float(r["seed_env_steps_per_s"]) == pytest.approx(800 / float(r["chunk_s"]), rel=0.01)
        assert 0 <= float(r["compile_s"]) <= float(r["chunk_s"])
    # The first chunk prepares the computation (here from the suite's compilation cache at the least: tracing,
    # lowering, loading); the second runs what is compiled.
    assert float(timing[0]["compile_s"]) > 0.05 and float(timing[1]["compile_s"]) < 0.05
    # Seeds differ.
    assert metrics[-1]["critic_loss"] != metrics[-2]["critic_loss"]


def kill_on_third_chunk_then_resume(out, flags, monkeypatch, chunk: int = 3):
    """Run until chunk number ``chunk`` starts, die there (after ``chunk`` - 1 checkpoints), then --resume to the
    end."""
    calls = []
    reals = {cls: cls.chunk for cls in (runner.FusedRunner, runner.HostSteppedRunner)}
    for cls, real in reals.items():
        def dies_on_that_chunk(self, runs, start_step, on_step=None, safe=None, real_chunk=real):
            calls.append(start_step)
            if len(calls) == chunk:
                raise KeyboardInterrupt("killed")
            return real_chunk(self, runs, start_step, on_step, safe)

        monkeypatch.setattr(cls, "chunk", dies_on_that_chunk)
    with pytest.raises(KeyboardInterrupt):
        cli.main(["--out", out, *flags])
    for cls, real in reals.items():
        monkeypatch.setattr(cls, "chunk", real)
    assert not checkpoint.exists(os.path.join(out, "checkpoint")) if chunk == 1 else \
        checkpoint.read_host(os.path.join(out, "checkpoint"))["chunks_done"] == chunk - 1
    assert cli.main(["--resume", out, "--no-progress"]) == 0


def test_resume_equals_uninterrupted(reference_run, tmp_path, monkeypatch):
    out = str(tmp_path / "resumed")
    kill_on_third_chunk_then_resume(out, ["--seeds", "2", "--algo", "dspear", *SMALL], monkeypatch)
    assert rows(out) == rows(reference_run)
    assert rows(out, "eval_episodes.csv") == rows(reference_run, "eval_episodes.csv")
    assert [r["step"] for r in rows(out, "timing.csv")] == ["400", "800", "1200"]  # re-timed chunk not doubled


def test_a_run_killed_before_its_first_checkpoint_resumes_from_step_0(reference_run, tmp_path, monkeypatch):
    """Only config.json was written: --resume starts it again with its saved flags (no --overwrite needed)."""
    out = str(tmp_path / "early")
    kill_on_third_chunk_then_resume(out, ["--seeds", "2", "--algo", "dspear", *SMALL], monkeypatch, chunk=1)
    assert rows(out) == rows(reference_run)
    assert rows(out, "eval_episodes.csv") == rows(reference_run, "eval_episodes.csv")


class SlowClock:
    """``time`` for the runner and the sweep: every chunk takes 30 s (each perf_counter reading is 30 s after the
    last) and no time passes between chunks (monotonic stands still), whatever the machine's speed."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        self.now += 30.0
        return self.now

    def monotonic(self):
        return 0.0


def test_time_budget_stops_checkpointed_and_resume_equals_uninterrupted(reference_run, tmp_path, monkeypatch,
                                                                          capsys):
    # A budget of one second: the first chunk always runs, the next would end past the budget.
    monkeypatch.setattr(loop, "time", SlowClock())
    out = str(tmp_path / "budget")
    flags = ["--seeds", "2", "--algo", "dspear", *SMALL, "--checkpoint-every", "5", "--out", out]
    assert cli.main([*flags, "--time-budget", str(1 / 60)]) == cli.STOPPED
    assert "stopped by --time-budget at step 400 of 1,200" in capsys.readouterr().err
    assert json.load(open(os.path.join(out, "checkpoint", "host.json")))["chunks_done"] == 1  # saved on stopping
    # ... with each seed's policy of that checkpoint beside it
    stopped = [policy.load(os.path.join(out, rundir.POLICY_DIR, rundir.policy_filename("dspear", s))) for s in (0, 1)]
    assert [p.meta["steps"] for p in stopped] == [400, 400]
    # Chunk 1's evaluation runs during chunk 2 (lanes.EvalLanes): nothing is logged but its timing yet.
    assert not os.path.exists(os.path.join(out, "metrics.csv")) and len(rows(out, "timing.csv")) == 1
    assert cli.main(["--resume", out, "--no-progress"]) == 0
    assert rows(out) == rows(reference_run)


def test_a_budget_stop_with_drain_on_stop_logs_every_chunk_run_and_resumes_as_uninterrupted(reference_run, tmp_path,
                                                                                             monkeypatch):
    monkeypatch.setattr(loop, "time", SlowClock())
    out = str(tmp_path / "drained")
    flags = ["--seeds", "2", "--algo", "dspear", *SMALL, "--checkpoint-every", "5", "--out", out]
    # 45 s holds a 30 s chunk but not a chunk and the drain after it (one chunk's evaluations in flight, lag 1):
    # the run stops after its first chunk, so that the drain ends inside the budget.
    assert cli.main([*flags, "--time-budget", str(45 / 60), "--drain-on-stop"]) == cli.STOPPED
    # Chunk 1's evaluation, in flight when the budget stopped the run, was finished and logged.
    assert rows(out) == rows(reference_run)[:2]
    assert rows(out, "eval_episodes.csv") == rows(reference_run, "eval_episodes.csv")[:4]
    assert cli.main(["--resume", out, "--no-progress"]) == 0
    assert rows(out) == rows(reference_run)  # not logged twice, none lost
    assert rows(out, "eval_episodes.csv") == rows(reference_run, "eval_episodes.csv")


def test_evaluations_in_flight_over_several_chunks_resume_and_drain(tmp_path, monkeypatch):
    """K=8: 50 iterations a chunk, so an evaluation (horizon 100) spans 2 chunks; a run killed after its second
    checkpoint (one chunk logged) and resumed logs what the uninterrupted run logs, every chunk included. The
    uninterrupted run also shows K > 1 keeping the step budget with two algorithms side by side (one
    computation for both facts: its compile is most of this test)."""
    flags = ["--seeds", "2", "--algo", "sac,ddpg", "--envs-per-seed", "8", *SMALL]
    whole, resumed = str(tmp_path / "whole"), str(tmp_path / "resumed")
    assert cli.main(["--out", whole, *flags]) == 0
    assert sorted({r["algo"] for r in rows(whole)}) == ["ddpg", "sac"]
    assert [int(r["step"]) for r in rows(whole) if r["algo"] == "sac"] == [400, 400, 800, 800, 1200, 1200]
    kill_on_third_chunk_then_resume(resumed, flags, monkeypatch)
    assert rows(resumed) == rows(whole)
    assert rows(resumed, "eval_episodes.csv") == rows(whole, "eval_episodes.csv")


def test_resume_of_a_checkpoint_with_another_layout_fails_in_one_line(reference_run, tmp_path, capsys):
    """A checkpoint whose state does not match the runner's (another version, say) is refused before orbax is
    asked to fill the template, with what to do."""
    import shutil

    out = str(tmp_path / "other")
    shutil.copytree(reference_run, out)
    host_path = os.path.join(out, "checkpoint", "host.json")
    host = json.load(open(host_path))
    json.dump({**host, "layout": "0" * 16}, open(host_path, "w"))
    assert cli.main(["--resume", out, "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "another layout" in err and "start a new run" in err and "Traceback" not in err


@pytest.mark.slow  # one run's budget stop and resume: test_time_budget_stops_checkpointed_and_resume_equals_...
def test_sweep_resumes_each_task_within_one_time_budget(tmp_path, monkeypatch):
    from experiments import sweep

    out = str(tmp_path / "sweep")
    flags = ["--envs", "Lift,Door", "--algos", "sac", "--out", out, "--seeds", "1", *SMALL]
    assert sweep.main([*flags, "--time-budget", str(1 / 60)]) == cli.STOPPED
    assert not os.path.exists(os.path.join(out, "door"))  # the budget was spent on Lift
    monkeypatch.setattr(runner, "time", __import__("time"))
    monkeypatch.setattr(sweep, "time", __import__("time"))
    launched = []
    real_main = cli.main
    monkeypatch.setattr(cli, "main", lambda argv: launched.append(argv) or real_main(argv))
    assert sweep.main([*flags, "--resume"]) == 0
    assert launched[0][:2] == ["--resume", os.path.join(out, "lift")] and launched[1][:2] == ["--env", "Door"]
    assert sweep.main([*flags, "--resume"]) == 0 and len(launched) == 2  # both finished: nothing launched
    assert [r["step"] for r in rows(os.path.join(out, "lift"))] == ["400", "800", "1200"]
    table = open(os.path.join(out, "table.md")).read()  # the run's own protocol and the published SAC beside it
    assert "Lift: 1 seed × 1,200 steps" in table and "robosuite-benchmark SAC" in table, table


@pytest.mark.slow  # the sweep's every value taking effect stays fast (the test above)
def test_replay_sweep_of_the_default_value_is_the_plain_run(reference_run, tmp_path):
    # The swept setting is an array of the replay state: one value equal to the config's gives the same computation.
    out = str(tmp_path / "one-value")
    assert cli.main(["--seeds", "2", "--algo", "dspear", "--replay-sweep", "lambda_min=0.5", "--out", out,
                     *SMALL]) == 0
    swept = rows(out)
    assert {r.pop("algo") for r in swept} == {"dspear[lambda_min=0.5]"}
    plain = rows(reference_run)
    assert {r.pop("algo") for r in plain} == {"dspear"} and swept == plain


def test_replay_sweep_runs_every_value_in_one_computation_and_each_takes_effect(tmp_path):
    out = str(tmp_path / "sweep")
    assert cli.main(["--seeds", "2", "--algo", "dspear", "--replay-sweep", "lambda_min=0.1,0.9", "--out", out,
                     *SMALL]) == 0
    metrics = rows(out)
    lam = {label: [float(r["lam"]) for r in metrics if r["algo"] == label and int(r["step"]) > 400]
           for label in ("dspear[lambda_min=0.1]", "dspear[lambda_min=0.9]")}
    assert all(len(v) == 2 * 2 for v in lam.values())  # 2 seeds × the 2 chunks with updates, per value
    assert min(lam["dspear[lambda_min=0.9]"]) >= 0.9 - 1e-6  # λ = 1 − clip(CV, 0, 1 − λ_min) ≥ λ_min
    assert max(lam["dspear[lambda_min=0.1]"]) < 0.9  # the pendulum's |δ| have CV > 0.1
    assert {r["seed"] for r in metrics} == {"0", "1"}  # every value trains the same seeds
    table = open(os.path.join(out, "table.md")).read()
    assert "dspear[lambda_min=0.1] (ours)" in table and "dspear[lambda_min=0.9] (ours)" in table


def test_one_seed_alone_equals_same_seed_in_batch(tmp_path):
    """Seed i gets the same keys alone as inside a vmapped batch (no shared or hard-coded key)."""
    # The first chunk is all warm-up: its uniform-random actions and env resets depend on the keys alone, so the
    # training returns match exactly. (After updates, vmapped matmuls round differently from unbatched ones by
    # ~1e-7 and training amplifies that chaotically; the learner tests compare single updates instead.)
    flags = ["--algo", "sac", "--steps", "800", "--warmup", "400", "--eval-every", "400", *SMALL[8:]]
    alone, batched = str(tmp_path / "alone"), str(tmp_path / "batched")
    assert cli.main(["--seeds", "1", "--seed", "3", "--out", alone, *flags]) == 0
    assert cli.main(["--seeds", "2", "--seed", "3", "--out", batched, *flags]) == 0
    a, b = rows(alone)[0], [r for r in rows(batched) if r["seed"] == "3"][0]
    assert a["train_return"] == b["train_return"]
    np.testing.assert_allclose(float(a["eval_return"]), float(b["eval_return"]), rtol=1e-3)
    other = [r for r in rows(batched) if r["seed"] == "4"][0]
    assert other["train_return"] != b["train_return"]


# slow: tests/test_stop_resume.py resumes the host path exactly through the CLI, killed at three moments
@pytest.mark.slow
@pytest.mark.parametrize("act_ahead", [False, True])
def test_host_stepped_backend_trains_and_resumes(tmp_path, monkeypatch, act_ahead):
    """The robosuite path (envs stepped on the host around jitted learner steps), with the pendulum on the host."""
    out = str(tmp_path / "host")
    host = [a if a != "mjx" else "robosuite" for a in SMALL] + (["--act-ahead"] if act_ahead else [])
    kill_on_third_chunk_then_resume(out, ["--seeds", "2", "--algo", "dspear", *host], monkeypatch)
    metrics = rows(out)
    assert [(int(r["step"]), int(r["seed"])) for r in metrics] == [(s, i) for s in (400, 800, 1200) for i in (0, 1)]
    config = json.load(open(os.path.join(out, "config.json")))
    assert config["backend"] == "robosuite" and config["physics"] is None  # robosuite simulates as it does
    episodes = rows(out, "eval_episodes.csv")
    for r in metrics:  # each logged return is the mean of that evaluation's episodes, which the host env played
        mine = [float(e["return"]) for e in episodes if (e["step"], e["seed"]) == (r["step"], r["seed"])]
        assert len(mine) == 2 and float(r["eval_return"]) == pytest.approx(np.mean(mine), rel=1e-5)
        assert np.isfinite(float(r["critic_loss"]))
    assert float(metrics[-1]["lam"]) < 1.0  # priorities were written back: the anchor ratio moved


@pytest.mark.slow  # the library's own test (test_host_workers) proves the same on the runner; this adds the CLI
def test_host_stepped_workers_log_what_one_process_logs(tmp_path):
    """--workers 2 (the default for 2 envs on 2 or more cores) against every env in this process: the same CSVs."""
    flags = ["--seeds", "2", "--algo", "sac", "--steps", "800", *[a if a != "mjx" else "robosuite" for a in SMALL[2:]]]
    for workers in ("0", "2"):
        assert cli.main([*flags, "--workers", workers, "--out", str(tmp_path / workers)]) == 0
    for name in ("metrics.csv", "eval_episodes.csv"):
        assert rows(tmp_path / "2", name) == rows(tmp_path / "0", name)
    assert [int(r["step"]) for r in rows(tmp_path / "2")] == [400, 400, 800, 800]


def test_workers_is_a_launch_flag():
    saved = run_args.RunArgs(backend="robosuite")
    assert resume.resumed(saved, dataclasses.replace(saved, resume="runs/x", workers=3)).workers == 3


class PoisonedPendulum(PendulumEnv):
    """Pendulum whose rewards turn NaN from its 6th training episode on (run step 500, inside the 2nd chunk)."""

    def reset(self, key):
        state = super().reset(key)
        return state.replace(info={**state.info, "episode": jnp.int32(0)})

    def step(self, state, action):
        episode = state.info["episode"]
        new = super().step(state, action)
        reward = jnp.where(episode >= 5, jnp.nan, new.reward)
        return new.replace(reward=reward, info={**new.info, "episode": episode + new.done.astype(jnp.int32)})


def test_non_finite_loss_stops_with_seed_step_and_quantity(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(cli, "make_env", lambda name, backend, physics=None: PoisonedPendulum())
    out = str(tmp_path / "nan")
    code = cli.main(["--seeds", "1", "--algo", "sac", "--out", out, *SMALL])
    assert code == 1
    message = capsys.readouterr().err.strip()
    assert "sac seed 0: non-finite" in message and "by step 800" in message, message
    # The last good checkpoint (after the first chunk) is kept.
    assert json.load(open(os.path.join(out, "checkpoint", "host.json")))["chunks_done"] == 1


@pytest.mark.parametrize("flags, expected", [
    (["--algo", "nope"], "unknown --algo"),
    (["--steps", "1000", "--eval-every", "300"], "--steps 1000 must be a multiple of --eval-every 300"),
    (["--seeds", "0"], "--seeds must be >= 1"),
    (["--hidden", "wide"], "--hidden"),
    (["--warmup", "10"], "--warmup"),
    (["--act-ahead", "--backend", "mjx"], "--act-ahead"),
    (["--resume", "/nonexistent/run"], "no run there"),
    (["--replay-sweep", "tau=0.1,0.2"], "FIELD one of alpha_critic"),
    (["--replay-sweep", "lambda_min=0.5,x"], "FIELD=V1,V2"),
    (["--replay-sweep", "lambda_min=0.5,1.5"], "lambda_min"),
    (["--replay-sweep", "lambda_min=0.5,0.5"], "twice"),
    (["--time-budget", "-1"], "--time-budget"),
    (["--physics", "timestep=0.004,substeps=10", "--backend", "mjx"], "20 Hz control step"),
    (["--physics", "substepz=10", "--backend", "mjx"], "field one of timestep"),
    (["--physics", "timestep=0.002,substeps=25", "--backend", "robosuite"], "robosuite's own"),
    (["--workers", "-1", "--backend", "robosuite"], "--workers must be >= 0"),
    (["--workers", "2", "--backend", "mjx"], "--workers applies to the host-stepped backends (robosuite, mujoco)"),
])
def test_bad_flags_fail_with_one_line(flags, expected, capsys):
    assert cli.main(flags) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and expected in err and "\n" not in err, err


def test_bad_flag_exits_nonzero_without_traceback_from_the_shell():
    proc = subprocess.run([sys.executable, "-m", "experiments.lift", "--algo", "nope"], capture_output=True,
                          text=True, cwd=os.path.dirname(os.path.dirname(__file__)))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "unknown --algo" in proc.stderr


def test_a_timing_file_of_an_older_version_keeps_its_columns_when_a_run_resumes(tmp_path):
    from experiments import logs

    path = tmp_path / rundir.TIMING_CSV
    path.write_text("step,chunk_s,seed_env_steps_per_s\n400,2.0,400.0\n800,1.0,800.0\n")
    writer = logs.RunLogger(str(tmp_path), truncate_after_step=400)
    writer.write_timing(800, 4.0, 800, compile_s=0.5)
    writer.close()
    assert list(csv.reader(open(path))) == [["step", "chunk_s", "seed_env_steps_per_s"], ["400", "2.0", "400.0"],
                                            ["800", "4.0", "200.0"]]


def test_chunk_lines_say_what_compiling_took(capsys):
    from experiments import logs

    bar = logs.Progress(total=1200, initial=0, enabled=False, lines=True)
    bar.chunk_done(400, 20.0, {}, compile_seconds=12.5)
    bar.chunk_done(800, 4.0, {"sac": 1.0}, compile_seconds=0.0)
    bar.close()
    first, second = capsys.readouterr().out.splitlines()
    assert first.startswith("step 400/1,200: 20.0 s (12.5 s compiling), 20 steps/s")
    assert second.startswith("step 800/1,200: 4.0 s, 100 steps/s") and "compiling" not in second


def test_progress_bar_moves_within_a_chunk_and_never_back(capsys):
    from experiments import logs

    bar = logs.Progress(total=1200, initial=0, enabled=True)
    bar.advance(100)
    bar.advance(250, "eval 1/4")
    bar.advance(200)  # a late report of an earlier step
    assert bar.bar.n == 250
    bar.chunk_done(400, 2.0, {"sac": -3.25})
    assert bar.bar.n == 400 and "sac -3.2" in str(bar.bar) and "eval" not in str(bar.bar)
    bar.close()
    err = capsys.readouterr().err
    assert "250/1200" in err and "eval 1/4" in err


def test_table_markdown_on_fixture():
    episodes = []
    for algo, base in (("dspear", 300.0), ("sac", 150.0)):
        for seed in (0, 1):
            for step in (1000, 2000):
                for e in range(10):
                    # Only the last evaluation (step 2000, 10 episodes) counts: earlier ones are 0.
                    episodes.append({"step": str(step), "algo": algo, "seed": str(seed), "episode": str(e),
                                     "return": str(base + 10 * seed if step == 2000 else 0.0)})
    scores = report.final_scores(episodes)
    assert scores == {"dspear": {0: 300.0, 1: 310.0}, "sac": {0: 150.0, 1: 160.0}}
    table = report.table_markdown({"Lift": scores})
    assert table.splitlines()[:3] == [
        "| env | dspear (ours) | dspear (paper) | sac (ours) | sac (paper) |",
        "|---|---|---|---|---|",
        "| Lift | 305.00 ± 5.00 | 305.44 | 155.00 ± 5.00 | 156.91 |",
    ]


def test_evaluate_adds_a_robosuite_column(reference_run, tmp_path, monkeypatch):
    import shutil

    run_dir = str(tmp_path / "copy")
    shutil.copytree(reference_run, run_dir)
    # The host-stepped check path, exercised with the pendulum standing in for robosuite.
    monkeypatch.setattr(evaluate, "make_env", pendulum_env.make_env)
    assert evaluate.main([run_dir, "--backend", "robosuite", "--episodes", "2", "--workers", "1"]) == 0
    episodes = rows(run_dir, "robosuite_eval.csv")
    assert len(episodes) == 2 * 2 and {r["step"] for r in episodes} == {"1200"}
    # Each seed's episodes are its own policy's, played on the host env with the evaluation's seeds.
    for seed in (0, 1):
        pi = policy.load(os.path.join(run_dir, rundir.POLICY_DIR, rundir.policy_filename("dspear", seed)))
        expected = [float(play_episode(PendulumEnv(), pi.act, key)[0]) for key in evaluation_keys(seed, 2)]
        assert [float(r["return"]) for r in episodes if r["seed"] == str(seed)] == pytest.approx(expected, rel=1e-5)
    assert "dspear (robosuite)" in open(os.path.join(run_dir, "table.md")).read()


def test_a_fresh_run_into_a_folder_holding_a_run_is_refused_then_overwritten(reference_run, tmp_path, capsys):
    """Regression: a second run into the same --out silently truncated its CSVs and replaced its config."""
    import shutil

    out = str(tmp_path / "taken")
    shutil.copytree(reference_run, out)
    (tmp_path / "taken" / "notes.txt").write_text("mine")
    before = open(os.path.join(out, "metrics.csv")).read()
    # The reference run's computation (compiled already) on other seeds: the new run's rows are told apart by them.
    flags = ["--seeds", "2", "--seed", "5", "--algo", "dspear", "--out", out, *SMALL]
    assert cli_main_on_pendulum(flags) == 2
    err = capsys.readouterr().err
    assert f"{out} already holds a run" in err and "--resume" in err and "--overwrite" in err
    assert len(err.strip().splitlines()) == 1 and open(os.path.join(out, "metrics.csv")).read() == before
    assert cli_main_on_pendulum([*flags, "--overwrite"]) == 0
    assert {r["seed"] for r in rows(out)} == {"5", "6"}
    assert (tmp_path / "taken" / "notes.txt").read_text() == "mine"  # not the run's: kept


def test_a_resumed_run_simulates_with_the_settings_it_recorded(reference_run, tmp_path, monkeypatch, capsys):
    """A run's config.json records its resolved physics; if this version's defaults give another (here: the run
    recorded 4 line-search steps), the resumed run keeps the recorded settings and says so."""
    import shutil

    out = str(tmp_path / "older")
    shutil.copytree(reference_run, out)
    config = json.load(open(os.path.join(out, "config.json")))
    config["physics"]["ls_iterations"] = 4
    with open(os.path.join(out, "config.json"), "w") as f:
        json.dump(config, f)
    used = []
    real = cli.restoring_runner
    monkeypatch.setattr(cli, "restoring_runner",
                        lambda args, state, physics: used.append(physics) or real(args, state, physics))
    assert cli.main(["--resume", out, "--dry-run", "--no-lower"]) == 0
    assert "--physics 'ls_iterations=4'" in capsys.readouterr().err
    assert used == [PhysicsConfig(ls_iterations=4)]


def test_resume_refuses_a_changed_flag_naming_it(reference_run, tmp_path, capsys):
    """Regression: --resume silently ignored every flag that differed from the saved run."""
    import shutil

    out = str(tmp_path / "copy")
    shutil.copytree(reference_run, out)
    assert cli_main_on_pendulum(["--resume", out, "--batch-size", "64"]) == 2
    err = capsys.readouterr().err
    assert "--batch-size 64 differs from the saved run's 32" in err and len(err.strip().splitlines()) == 1
    assert cli_main_on_pendulum(["--resume", out, "--steps", "800"]) == 2
    assert "can be extended, not shortened" in capsys.readouterr().err


def test_resume_with_more_steps_extends_the_run(reference_run, tmp_path):
    """More --steps on a finished run: more chunks from its checkpoint (its logs kept), the replay keeps its slots."""
    import shutil

    out = str(tmp_path / "longer")
    shutil.copytree(reference_run, out)
    assert cli_main_on_pendulum(["--resume", out, "--steps", "2000", "--no-progress"]) == 0
    steps = [(int(r["step"]), int(r["seed"])) for r in rows(out)]
    assert steps == [(s, i) for s in (400, 800, 1200, 1600, 2000) for i in (0, 1)]
    assert rows(out)[:6] == rows(reference_run)  # the first 1,200 steps as they were
    saved = json.load(open(os.path.join(out, "config.json")))
    assert saved["args"]["steps"] == 2000 and saved["args"]["capacity"] == 1200  # the buffer's slots, as saved
    assert rundir.resume_state(out).finished


@pytest.mark.parametrize("content", ["{not json", '{"args": {"no_such_flag": 1}}', '{"train": {}}'])
def test_resume_of_a_corrupt_config_fails_in_one_line(reference_run, tmp_path, capsys, content):
    import shutil

    out = str(tmp_path / "corrupt")
    shutil.copytree(reference_run, out)
    with open(os.path.join(out, "config.json"), "w") as f:
        f.write(content)
    assert cli_main_on_pendulum(["--resume", out]) == 2
    err = capsys.readouterr().err
    assert "config.json is not a readable run config" in err and len(err.strip().splitlines()) == 1


def test_hyperparameter_flags_reach_every_algorithm_and_bad_values_fail_in_one_line(capsys):
    args = run_args.RunArgs.from_flags(dict(algo="dspear,td3", actor_lr=1e-3, gamma=0.95, huber_delta=0.5,
                                            lambda_min=0.25, exploration_noise=0.3))
    for algo in ("dspear", "td3"):
        config = args.learner_config(algo)
        assert (config.actor_lr, config.gamma, config.huber_delta, config.exploration_noise) == (1e-3, 0.95, 0.5, 0.3)
        assert config.replay.lambda_min == 0.25
        assert config.critic_lr == algorithms.get(algo).critic_lr  # an unset flag keeps the algorithm's value
    assert cli_main_on_pendulum(["--gamma", "1.5", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--gamma must lie in [0, 1], got 1.5" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("env, prog", [("Lift", "python -m experiments.lift"), (None, "python -m experiments.cli")])
def test_help_names_the_module_to_run(env, prog, capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"], env=env)
    assert capsys.readouterr().out.startswith(f"usage: {prog} ")


KILL_POINTS = {  # name -> what the run folder shows at that moment (the run is killed the first time it does)
    "before the first checkpoint": lambda out: os.path.exists(os.path.join(out, "config.json")),
    "mid checkpoint save": lambda out: os.path.isdir(os.path.join(out, "checkpoint.saving")),
    "between the checkpoint's renames": lambda out: os.path.isdir(os.path.join(out, "checkpoint.old")),
}


def test_the_cli_killed_with_sigkill_at_any_moment_resumes_to_the_uninterrupted_result(reference_run, tmp_path):
    """The whole CLI in a process of its own, killed with SIGKILL the first time its folder shows each moment of
    KILL_POINTS (no cleanup runs), then resumed each time: the finished run's logs and policies are the
    uninterrupted run's."""
    out = str(tmp_path / "killed")
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": jax_cache_dir(),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    killed = sigkill.kill_at_moments_and_resume(
        "tests.pendulum_env:cli_main_on_pendulum", out, ["--out", out, "--seeds", "2", "--algo", "dspear", *SMALL],
        ["--resume", out, "--no-progress"], KILL_POINTS, env)
    assert killed[:2] == ["before the first checkpoint", "mid checkpoint save"], killed  # at least these were hit
    assert rows(out) == rows(reference_run)
    assert rows(out, "eval_episodes.csv") == rows(reference_run, "eval_episodes.csv")
    for seed in (0, 1):
        name = rundir.policy_filename("dspear", seed)
        ours, theirs = (policy.load(os.path.join(d, rundir.POLICY_DIR, name)) for d in (out, reference_run))
        assert ours.meta["steps"] == theirs.meta["steps"] == 1200
        assert ours.to_bytes() == theirs.to_bytes()


def jax_cache_dir() -> str:
    import jax

    return jax.config.jax_compilation_cache_dir
