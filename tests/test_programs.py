"""The results programs and the GPU script: every program's flags valid, the smoke compiles the full program, the
script refuses bad programs and prints valid commands, --dry-run plans and lowers without running."""
import os
import re
import subprocess
import sys

import pytest

from experiments import cli, programs, run_args
from tests.pendulum_env import PendulumEnv, cli_main_on_pendulum

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The scripts call python3: this interpreter's (the test's environment), whatever PATH says.
SCRIPT_ENV = {**os.environ, "PATH": f"{os.path.dirname(sys.executable)}{os.pathsep}{os.environ.get('PATH', '')}",
              "DRY_RUN": "1"}
SCRIPTS = [os.path.join(d, f) for d in ("experiments", "benchmarks", "tools")
           for f in sorted(os.listdir(os.path.join(ROOT, d))) if f.endswith(".sh")]


@pytest.mark.parametrize("name", list(programs.PROGRAMS))
def test_every_program_passes_the_cli_validation(name):
    programs.check(name)  # raises run_args.UsageError on a bad flag


def test_a_bad_program_is_refused_naming_the_choices(capsys):
    assert programs.main(["check", "table/lfit"]) == 2
    assert "unknown program 'table/lfit'; choose from: table/lift" in capsys.readouterr().err


def test_a_program_that_the_cli_refuses_fails_the_check(monkeypatch):
    # The flags of the first GPU call ever prepared: 5,000 steps between evaluations is no multiple of K = 64.
    flags = list(programs.COMMON)
    flags[flags.index("--envs-per-seed") + 1] = "64"
    monkeypatch.setitem(programs.PROGRAMS, "table/lift", ("Lift", programs.BASELINES, tuple(flags)))
    with pytest.raises(run_args.UsageError, match="must be a multiple of --envs-per-seed 64"):
        programs.check("table/lift")


@pytest.mark.parametrize("study", ["table/lift", "table/door", "ablation/lift", "ablation/door"])
def test_a_studys_one_algorithm_programs_are_its_program_split_by_algorithm(study):
    task, algos, flags = programs.PROGRAMS[study]
    parts = {name: programs.PROGRAMS[name] for name in programs.PROGRAMS if name.startswith(f"{study}-")}
    assert [part[1] for part in parts.values()] == algos.split(",")
    assert all(part[0] == task and part[2] == flags for part in parts.values())


def test_the_smoke_is_the_full_program_for_two_chunks():
    full, smoke = programs.argv("table/lift"), programs.argv("table/lift", smoke=True)
    differ = [i for i, (a, b) in enumerate(zip(full, smoke)) if a != b]
    assert len(full) == len(smoke) and [full[i - 1] for i in differ] == ["--steps"]
    assert int(smoke[differ[0]]) == 2 * programs.EVAL_EVERY


def test_the_compiled_chunk_depends_on_the_capacity_not_on_the_steps(monkeypatch):
    """What lets the smoke fill the compilation cache for the full run: the same lowered computation."""
    monkeypatch.setattr(cli, "make_env", lambda name, backend, physics=None: PendulumEnv())
    texts = []
    for steps in ("800", "4000"):
        args = run_args.RunArgs(env="Lift", algo="dspear,sac", seeds=2, steps=int(steps), warmup=200, eval_every=400,
                           eval_episodes=2, hidden="16,16", batch_size=16, capacity=4000, backend="mjx")
        runner = cli.build_runner(args)
        import jax
        import jax.numpy as jnp

        texts.append(runner._chunk.lower(runner.template(), jax.ShapeDtypeStruct((), jnp.int32)).as_text())
    assert texts[0] == texts[1]


def test_dry_run_prints_the_plan_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli_main_on_pendulum(["--algo", "dspear,sac", "--seeds", "2", "--steps", "1200", "--warmup", "200",
                                 "--eval-every", "400", "--eval-episodes", "2", "--envs-per-seed", "4",
                                 "--hidden", "16,16", "--batch-size", "16", "--backend", "mjx", "--dry-run",
                                 "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0 and not out.exists()
    assert "iterations per chunk: 100" in text and "iterations: 300" in text
    # 2 algorithms x 2 runs x (4 training envs + L lanes x 2 episodes), L = ceil(horizon / 100 iterations)
    lane_envs = 2 * 2 * -(-PendulumEnv.horizon // 100) * 2
    assert (f"env batch: {{'training': 16, 'evaluation lanes': {lane_envs}, 'total': {16 + lane_envs}}}"
            in text.replace("_", " "))
    assert "lowered s:" in text and "replay bytes per run" in text and "predicted device bytes" in text


def test_dry_run_rejects_a_bad_flag_before_building(capsys):
    assert cli_main_on_pendulum(["--envs-per-seed", "64", "--eval-every", "5000", "--dry-run"]) == 2
    assert "--eval-every 5000 must be a multiple of --envs-per-seed 64" in capsys.readouterr().err


# One program through the script's shell path (each is a few seconds of Python start-up); every program's flags are
# validated in-process above.
@pytest.mark.parametrize("name", ["table/lift"])
def test_the_gpu_script_checks_its_program_and_prints_valid_commands(name, tmp_path):
    result = subprocess.run(["bash", "experiments/gpu_results.sh", str(tmp_path), name], cwd=ROOT,
                            env=SCRIPT_ENV, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"{name}: flags ok" in result.stdout
    assert " ".join(programs.argv(name)) in result.stdout


def test_the_gpu_script_refuses_an_unknown_program(tmp_path):
    result = subprocess.run(["bash", "experiments/gpu_results.sh", str(tmp_path), "table/lfit"], cwd=ROOT,
                            env=SCRIPT_ENV, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "unknown program" in result.stdout + result.stderr


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_shell_script_parses_and_reads_only_variables_it_defines(script):
    assert subprocess.run(["bash", "-n", script]).returncode == 0
    text = open(script).read()
    for name in ("OUT_DIR", "SITE", "WORK"):
        if re.search(rf"\$\{{?{name}\b", text):
            assert re.search(rf"^\s*(export )?{name}=|\b{name}=\$\{{", text, re.M), f"{script} reads ${name} unset"
    assert "/tmp/site" not in text and not re.search(r"(?<![*\w])\.whl", text), f"{script} names one machine's paths"
