"""What a user of the CLI sees: the start-up summary, the ETA, the note before MJX compiles on a CPU, a folder whose
launch never trained taken over, one-line errors in the flags' words, task names in any case, and --help."""
import dataclasses
import json
import os
import re

import pytest
import tyro

from experiments import cli, logs, resume, run_args, rundir, sweep
from tests import pendulum_env
from tests.pendulum_env import cli_main_on_pendulum

TINY = ["--steps", "800", "--warmup", "200", "--eval-every", "400", "--eval-episodes", "2", "--hidden", "16,16",
        "--batch-size", "16", "--no-progress", "--seeds", "1", "--algo", "sac"]
# The learner of tests/test_train.py's host-stepped run (its sizes, its replay's 1,200 slots): a compilation cache hit
# after either test.
HOST_RUN = ["--seeds", "2", "--algo", "dspear", "--steps", "800", "--capacity", "1200", "--warmup", "200",
            "--eval-every", "400", "--eval-episodes", "2", "--hidden", "32,32", "--batch-size", "32", "--no-progress"]


@pytest.fixture(autouse=True)
def pendulum(monkeypatch):
    monkeypatch.setattr(cli, "make_env", pendulum_env.make_env)


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def test_a_launch_first_says_where_what_how_and_then_an_eta(tmp_path, capsys):
    """auto on this CPU with one env per seed: the host-stepped path (the pendulum standing in for robosuite)."""
    out = str(tmp_path / "run")
    assert cli_main_on_pendulum(["--out", out, "--workers", "0", *HOST_RUN]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"Lift: dspear x 2 seeds, 800 steps per run, into {out}"
    assert lines[1] == "  backend: robosuite (auto on a CPU with one env per seed: robosuite itself, the reference " \
                       "simulator, on the host)"
    assert lines[2] == "  envs: 1 training env per run (2 in all), stepped in this process; 2 evaluation episodes " \
                       "every 400 steps"
    assert lines[3] == "  time: 2 of 2 chunks of 400 steps to go; the ETA follows from the chunks measured " \
                       "(the first only warms up: no updates)"
    # then one line per chunk, the ETA on every one but the last (after chunk 1, which began in the warm-up: a bound)
    assert lines[4].startswith("step 400/800: ") and re.search(r"; ETA >= 0\d:\d\d$", lines[4]), lines
    assert lines[5].startswith("step 800/800: ") and "ETA" not in lines[5] and lines[6] == f"wrote {out}"


def test_the_eta_comes_from_measured_chunks_not_the_first_steps():
    """The issue's run: 50 chunks of 5,000 steps, the first all warm-up (fast) and compiling, then chunks of
    ~300 s whose own compiling (the learner's, in the first to update) is left out; tqdm's average from step 1 swung
    from 968 h to 2:39 h to 7:47 h."""
    eta = logs.Eta(total=250_000, start=0, warmup=5_000)
    assert eta.seconds_left(now=10.0) is None and eta.text(10.0) == ""  # nothing is extrapolated from step 1
    now = 160.0
    eta.chunk_done(5_000, seconds=160.0, compile_seconds=60.0, now=now)  # 100 s of warm-up steps
    assert eta.seconds_left(now) == pytest.approx(49 * 100.0) and "ETA >= " in eta.text(now)  # a lower bound
    estimates = []
    for i, seconds in enumerate([330.0, 290.0, 310.0, 300.0, 305.0], start=2):
        now += seconds
        eta.chunk_done(5_000 * i, seconds=seconds, compile_seconds=30.0 if i == 2 else 0.0, now=now)
        estimates.append(eta.seconds_left(now) / (50 - i))  # seconds per chunk left
    assert all(290 <= e <= 310 for e in estimates), estimates  # the warm-up chunk no longer counts
    assert eta.steps_per_s() == pytest.approx(5_000 / estimates[-1]) and re.fullmatch(r"ETA 3:[34]\d:\d\d", eta.text(now))
    # within a chunk it counts down, never below the chunks after this one
    left = eta.seconds_left(now)
    assert eta.seconds_left(now + 100) == pytest.approx(left - 100)
    assert eta.seconds_left(now + 10_000) == pytest.approx(left - estimates[-1])


def test_the_bar_says_it_is_preparing_until_the_first_report_then_gives_the_eta(capsys):
    bar = logs.Progress(total=1200, initial=0, enabled=True, warmup=0)
    bar.advance(0)
    assert "ETA after the first chunk" in str(bar.bar)
    bar.chunk_done(400, 2.0, {"sac": -3.25})
    assert re.search(r"400/1200 \[[\d:]+, 200 steps/s, ETA 00:0\d sac -3.2\]", str(bar.bar)), str(bar.bar)
    bar.close()
    fresh = logs.Progress(total=1200, initial=0, enabled=True)
    assert "preparing (building envs, compiling)" in str(fresh.bar)
    fresh.close()
    assert "preparing (building envs, compiling)" in capsys.readouterr().err


def test_mjx_on_a_cpu_says_before_compiling_that_it_takes_minutes_and_names_the_fast_path(tmp_path, capsys):
    assert cli.main(["--backend", "mjx", "--dry-run", "--out", str(tmp_path / "r"), *TINY, "--no-lower"]) == 0
    assert "note:" not in capsys.readouterr().err  # nothing compiled or lowered
    flags = ["--backend", "mjx", "--out", str(tmp_path / "r"), *TINY]
    training = cli.mjx_on_cpu_note(tyro.cli(run_args.RunArgs, args=flags))
    assert "compiles its computation for many minutes" in training
    assert "--backend mujoco is the fast CPU path" in training
    lowering = cli.mjx_on_cpu_note(tyro.cli(run_args.RunArgs, args=[*flags, "--dry-run"]))
    assert "--dry-run traces and lowers the MJX computation" in lowering and "--no-lower" in lowering
    assert cli.mjx_on_cpu_note(tyro.cli(run_args.RunArgs, args=flags[2:])) is None  # robosuite: nothing compiles long


def launched_and_interrupted(out: str, monkeypatch) -> None:
    """A launch into ``out`` (in this process) interrupted before its first chunk ended."""
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli.loop, "train", interrupted)
    with pytest.raises(KeyboardInterrupt):
        cli.main(["--backend", "mjx", "--out", out, *TINY])
    monkeypatch.undo()


def test_a_folder_another_launch_is_writing_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    out = str(tmp_path / "run")
    launched_and_interrupted(out, monkeypatch)
    assert rundir.untrained(out)
    with rundir.exclusive(out):  # another launch at work there (its lock; any process's counts)
        assert cli.main(["--backend", "mjx", "--out", out, *TINY]) == 2
    assert capsys.readouterr().err.strip().endswith(
        f"error: another launch is writing to {out} right now; wait for it to end (or stop it), or choose another --out")
    assert sorted(os.listdir(out)) == ["config.json", "tb"]  # left as it was


def test_a_folder_whose_launch_never_trained_is_taken_over_with_a_note(tmp_path, monkeypatch, capsys):
    out = str(tmp_path / "run")
    launched_and_interrupted(out, monkeypatch)  # its lock went with it
    assert sorted(os.listdir(out)) == ["config.json", "tb"] and rundir.untrained(out)
    (tmp_path / "run" / "notes.txt").write_text("mine")
    capsys.readouterr()
    resume.claim_out_dir(run_args.RunArgs(out=out))
    err = capsys.readouterr().err.strip()
    assert err == f"note: {out} holds a launch that never trained a step (config.json, tb); starting afresh there"
    assert sorted(os.listdir(out)) == ["notes.txt"]  # the user's file is kept


@pytest.mark.parametrize("trained", ["a scalar in tb/", "a file of someone else's in tb/", "metrics.csv",
                                     "an unreadable config.json"])
def test_a_folder_with_anything_trained_or_foreign_is_still_refused(tmp_path, monkeypatch, capsys, trained):
    out = str(tmp_path / "run")
    launched_and_interrupted(out, monkeypatch)  # its lock went with it
    tb = os.path.join(out, rundir.TB_DIR)
    if trained == "a scalar in tb/":
        from tensorboardX import SummaryWriter

        with SummaryWriter(tb) as writer:
            writer.add_scalar("sac/eval_return", 1.0, 400)
    elif trained == "a file of someone else's in tb/":
        open(os.path.join(tb, "mine.txt"), "w").close()
    elif trained == "metrics.csv":
        open(rundir.path(out, rundir.METRICS_CSV), "w").write("step,algo\n400,sac\n")
    else:
        open(rundir.path(out, rundir.CONFIG), "w").write("{not json")
    assert not rundir.untrained(out)
    with pytest.raises(run_args.UsageError, match="already holds a run"):
        resume.claim_out_dir(run_args.RunArgs(out=out))
    assert os.path.exists(rundir.path(out, rundir.CONFIG))


def test_an_out_that_is_a_file_fails_in_one_line(tmp_path, capsys):
    path = tmp_path / "results.txt"
    path.write_text("mine")
    for out in (str(path), str(path / "run")):
        assert cli.main(["--out", out, *TINY]) == 2
        assert f"{path} is a file, not a folder" in one_line_error(capsys)
    assert path.read_text() == "mine"


@pytest.mark.parametrize("flags, expected", [
    (["--steps", "2000"], "error: --steps 2000 must be a multiple of --eval-every 5000"),
    (["--envs-per-seed", "64"], "error: --eval-every 5000 must be a multiple of --envs-per-seed 64"),
    (["--steps", "5000", "--warmup", "5000"], "error: --warmup 5000 must be below --steps 5000"),
    (["--gamma", "1.5", "--algo", "sac"], "error: --gamma must lie in [0, 1], got 1.5 (--algo sac)"),
])
def test_config_errors_name_the_flags(flags, expected, capsys):
    assert cli.main(flags) == 2
    assert one_line_error(capsys) == expected


def test_task_names_are_taken_in_any_case(monkeypatch, capsys):
    # --env lift reaches validation (here the steps' error), not a refusal of the name
    assert cli.main(["--env", "lift", "--steps", "2000"], env="Lift") == 2
    assert "--steps 2000" in one_line_error(capsys)
    assert run_args.RunArgs(env="DOOR").env == "Door"
    assert run_args.RunArgs(env="door").out_dir() == os.path.join("runs", "door")
    assert cli.main(["--env", "lfit"]) == 2
    assert one_line_error(capsys) == "error: unknown --env 'lfit'; choose from Lift, Door (any case)"
    launched = []
    monkeypatch.setattr(cli, "main", lambda flags: launched.append(flags[:2]) or 0)
    assert sweep.main(["--envs", "lift,DOOR", "--dry-run"]) == 0
    assert launched == [["--env", "Lift"], ["--env", "Door"]]
    assert sweep.main(["--envs", "lift,dor"]) == 2
    assert one_line_error(capsys) == "error: unknown --envs 'dor'; choose from Lift, Door (any case)"


def test_a_stopped_sweep_says_how_to_resume_the_whole_sweep(monkeypatch, capsys):
    monkeypatch.setattr(cli, "main", lambda flags: 130)  # the first task stopped by Ctrl-C
    assert sweep.main(["--envs", "Lift,Door", "--out", "runs/s", "--seeds", "5"]) == 130
    assert capsys.readouterr().err.strip() == ("the sweep stopped in Lift; continue every task with "
                                               "python -m experiments.sweep --envs Lift,Door --out runs/s --seeds 5 "
                                               "--resume")


def help_text(capsys, env: str | None = None) -> str:
    """``--help`` of the entry point of ``env`` as one line, tyro's box and wrapping undone."""
    with pytest.raises(SystemExit):
        cli.main(["--help"], env=env)
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", capsys.readouterr().out).split())


def test_help_shows_each_hyperparameter_default_a_smoke_and_run_times(capsys):
    text = help_text(capsys, env="Lift")
    assert "(default: None)" not in text
    for flag, default in [("actor-lr", "0.0003"), ("critic-lr", "0.0003"), ("alpha-lr", "0.0003"),
                          ("gamma", "0.99"), ("tau", "0.005"), ("target-entropy", "−dim(A)"),
                          ("exploration-noise", "0.1"), ("huber-delta", "0.1"), ("alpha-critic", "1"),
                          ("beta-actor", "1"), ("lambda-min", "0.5")]:
        assert re.search(rf"--{flag} FLOAT [^│]*?\(default: {re.escape(default)}, every algorithm\)", text), flag
    assert "--out runs/smoke" in text and 'Run times of the smoke and of the main job, on a CPU and on a GPU: ' \
        'README.md, "Set-up on a fresh machine"' in text  # the figures themselves live there


def test_help_defaults_are_each_algorithms_where_they_differ(monkeypatch):
    import dataclasses

    from dspear_jax import algorithms

    real = algorithms.get
    monkeypatch.setattr(algorithms, "get", lambda name: dataclasses.replace(real(name), tau=0.01)
                        if name == "td3" else real(name))
    hint = run_args.algorithm_default("tau")
    assert hint.startswith("(default: 0.005 dspear, sac, ddpg") and "; 0.01 td3" in hint, hint


def test_a_saved_run_config_keeps_the_task_name_it_recorded(tmp_path):
    """A config.json written with a lower-case --env reads back as the task (resume compares it to the entry's)."""
    os.makedirs(tmp_path / "run")
    with open(tmp_path / "run" / rundir.CONFIG, "w") as f:
        json.dump({"args": {"env": "lift"}}, f)
    assert resume.saved_args(str(tmp_path / "run")).env == "Lift"


def test_a_resumed_run_simulates_with_the_physics_it_recorded_and_says_so_where_the_defaults_differ(tmp_path, capsys):
    """The recorded dict becomes the run's PhysicsConfig as it is (no override string in between); a run recorded
    under today's defaults resumes silently; a record this version cannot simulate is refused in one line."""
    from envs.scene import PhysicsConfig

    def resumed_with(recorded, **config) -> PhysicsConfig:
        with open(tmp_path / rundir.CONFIG, "w") as f:
            json.dump({"args": {}, "physics": recorded, **config}, f)
        return resume.recorded_physics(run_args.RunArgs(resume=str(tmp_path), backend="mujoco"))

    older = dataclasses.asdict(PhysicsConfig(ls_iterations=4, unrolled=True))
    assert resumed_with(older) == PhysicsConfig(ls_iterations=4, unrolled=True)
    assert capsys.readouterr().err.strip() == (f"note: --resume {tmp_path} simulates as the run did (--physics "
                                               "'ls_iterations=4,unrolled=True'); this version's defaults differ")
    assert resumed_with(dataclasses.asdict(PhysicsConfig())) == PhysicsConfig() and not capsys.readouterr().err
    assert resumed_with(None) == PhysicsConfig()  # robosuite's runs record none
    before_points = {k: v for k, v in dataclasses.asdict(PhysicsConfig()).items() if k != "contact_points"}
    assert resumed_with(before_points) == PhysicsConfig(contact_points="mjx")  # as MJX simulated before the field
    assert "'contact_points=mjx'" in capsys.readouterr().err
    # a C MuJoCo run of then: the field is MJX's alone, so it resumes at today's settings, without a note
    assert resumed_with(before_points, backend="mujoco") == PhysicsConfig() and not capsys.readouterr().err
    with pytest.raises(run_args.UsageError, match="records physics this version cannot simulate"):
        resumed_with({**older, "no_such_setting": 1})


def test_physics_is_parsed_once_into_the_config_the_runner_gets(monkeypatch):
    from envs.scene import PhysicsConfig

    args = run_args.RunArgs(backend="mjx", physics="timestep=0.0025,substeps=20", steps=800, warmup=200,
                            eval_every=400, eval_episodes=2, hidden="16,16", batch_size=16, seeds=1, algo="sac")
    mjx = PhysicsConfig(timestep=0.0025, substeps=20, ls_iterations=8)  # over MJX's defaults
    assert args.physics_config is args.physics_config == mjx
    made = []
    monkeypatch.setattr(cli, "make_env", lambda name, backend, physics=None: made.append(physics) or
                        pendulum_env.PendulumEnv())
    cli.build_runner(args)
    assert made == [mjx]
    native = run_args.RunArgs(backend="mujoco", physics="timestep=0.0025,substeps=20")
    assert native.physics_config == PhysicsConfig(timestep=0.0025, substeps=20)  # over C MuJoCo's


# config.json's "args" as the CLI wrote it before the hyperparameters' flags were derived from the library's configs
# (one flat dict; a run folder of that version holds it).
OLDER_ARGS = {
    "env": "Door", "algo": "dspear,sac", "seeds": 2, "seed": 0, "steps": 250000, "warmup": 5000, "envs_per_seed": 1,
    "eval_every": 5000, "eval_episodes": 10, "capacity": 0, "hidden": "256,256", "batch_size": 256, "actor_lr": 0.001,
    "critic_lr": None, "alpha_lr": None, "gamma": None, "tau": None, "target_entropy": None,
    "exploration_noise": None, "huber_delta": None, "alpha_critic": None, "beta_actor": None, "lambda_min": 0.25,
    "replay_sweep": "", "backend": "auto", "physics": "iterations=20", "act_ahead": False, "workers": None,
    "out": None, "overwrite": False, "resume": None, "checkpoint_every": 1, "checkpoint_minutes": 2.0,
    "progress": True, "time_budget": 0.0, "drain_on_stop": False, "devices": 0, "dry_run": False, "lower": True,
    "distributed": False}


def test_an_older_run_folders_flags_load_and_are_written_back_in_the_same_layout(tmp_path):
    os.makedirs(tmp_path / "run")
    with open(tmp_path / "run" / rundir.CONFIG, "w") as f:
        json.dump({"args": OLDER_ARGS}, f)
    saved = resume.saved_args(str(tmp_path / "run"))
    assert saved.learner.actor_lr == 0.001 and saved.replay.lambda_min == 0.25 and saved.learner.gamma is None
    assert saved.learner_config("sac").actor_lr == 0.001 and saved.learner_config("sac").replay.lambda_min == 0.25
    assert saved.flags() == OLDER_ARGS and list(saved.flags()) == list(OLDER_ARGS)  # config.json's layout, in order
    assert saved == tyro.cli(run_args.RunArgs, args=["--env", "door", "--algo", "dspear,sac", "--seeds", "2",
                                                     "--actor-lr", "1e-3", "--lambda-min", "0.25", "--physics",
                                                     "iterations=20"])


def test_a_resumed_run_names_a_changed_hyperparameter_flag():
    saved = run_args.RunArgs.from_flags(OLDER_ARGS)
    given = run_args.RunArgs.from_flags({**OLDER_ARGS, "lambda_min": 0.5, "resume": "runs/door"})
    with pytest.raises(run_args.UsageError, match=r"--lambda-min 0\.5 differs from the saved run's 0\.25"):
        resume.resumed(saved, given)


def test_each_hyperparameter_flag_is_its_library_fields_and_documented_where_the_library_documents_it(capsys):
    from dspear_jax import learners, replay

    text = help_text(capsys)
    for config, overrides in ((learners.LearnerConfig, run_args.LearnerConfigOverrides),
                              (replay.ReplayConfig, run_args.ReplayConfigOverrides)):
        library, docs = {f.name for f in dataclasses.fields(config)}, run_args.field_docs(config)
        for f in dataclasses.fields(overrides):
            assert f.name in library and f.default is None
            assert f"--{f.name.replace('_', '-')} FLOAT {docs[f.name]} (default: " in text, f.name
    assert run_args.field_docs(learners.LearnerConfig)["gamma"] == "discount γ."
    assert run_args.field_docs(replay.ReplayConfig)["batch_size"].startswith("N, the size of both")  # a base's
