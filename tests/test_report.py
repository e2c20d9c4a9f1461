"""``python -m experiments.report``: a report of a run, or one line saying why there is none yet (exit status 2)."""
import csv
import dataclasses
import json
import os

import jax
import pytest

from experiments import cli, logs, report, rundir

METRIC_FIELDS = ["step", "algo", "seed", "eval_return", "train_return", "eval_grasp", "eval_lift", "eval_reach",
                 "eval_success", "actor_loss", "alpha", "critic_loss", "cv", "entropy", "lam", "q_mean", "td_critic"]


def write_csv(path, fields, rows=()):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def make_run(path, metric_rows=(), episode_rows=(), metrics=True):
    """A run directory as ``experiments.cli.run`` leaves it: config.json with its keys, the first chunk's timing
    and, unless ``metrics`` is False, metrics.csv and eval_episodes.csv with the given rows (header only if none)."""
    os.makedirs(path)
    args = cli.RunArgs(env="Lift", algo="dspear", seeds=1, steps=800, warmup=400, eval_every=400, out=str(path))
    with open(os.path.join(path, "config.json"), "w") as f:
        json.dump({"args": dataclasses.asdict(args), "train": dataclasses.asdict(args.train_config()),
                   "algorithms": {"dspear": repr(args.learner_config("dspear"))}, "backend": "robosuite",
                   "device": "TFRT_CPU_0", "devices": 1, "processes": 1, "jax": jax.__version__}, f, indent=2)
    # A pipelined run logs chunk 1's evaluation during chunk 2: after one chunk, only its timing is logged.
    write_csv(os.path.join(path, rundir.TIMING_CSV), logs.TIMING_FIELDS,
              [{"step": 400, "chunk_s": 12.5, "seed_env_steps_per_s": 32.0}])
    if metrics:
        write_csv(os.path.join(path, rundir.METRICS_CSV), METRIC_FIELDS, metric_rows)
        write_csv(os.path.join(path, rundir.EPISODES_CSV), logs.EPISODE_FIELDS, episode_rows)
    return str(path)


def refusal(argv, capsys):
    """(exit status, stderr lines) of ``report.main(argv)``, which must exit."""
    with pytest.raises(SystemExit) as exit_:
        report.main(argv)
    return exit_.value.code, capsys.readouterr().err.splitlines()


def test_a_run_with_header_only_csvs_is_refused_in_one_line(tmp_path, capsys):
    run = make_run(tmp_path / "lift")
    code, err = refusal([run], capsys)
    assert code == 2
    assert err == [f"error: {run} has no evaluation yet (metrics.csv has no rows); train it past its first "
                   f"evaluation (one every --eval-every steps) first, e.g. python -m experiments.lift --resume {run}"]
    assert not os.path.exists(os.path.join(run, "table.md"))


def test_a_run_without_metrics_is_refused_in_one_line(tmp_path, capsys):
    run = make_run(tmp_path / "lift", metrics=False)
    code, err = refusal([run], capsys)
    assert code == 2 and len(err) == 1
    assert err[0].startswith(f"error: {run} has no evaluation yet (no metrics.csv); train it past its first")


def test_a_missing_or_foreign_directory_is_refused_in_one_line(tmp_path, capsys):
    absent = str(tmp_path / "runs" / "lfit")
    code, err = refusal([absent], capsys)
    assert code == 2 and err == [f"error: {absent} does not exist; pass the directory a run writes to "
                                 "(--out, default runs/<env>)"]
    code, err = refusal([str(tmp_path)], capsys)
    assert code == 2 and err == [f"error: {tmp_path} is not a run directory (no config.json); pass the directory a "
                                 "run writes to (--out, default runs/<env>)"]


def test_an_evaluated_run_gets_its_report_and_one_without_stops_the_batch_before_any(tmp_path, capsys):
    metric = {k: 0.5 for k in METRIC_FIELDS} | {"step": 400, "algo": "dspear", "seed": 0}
    episodes = [{"step": 400, "algo": "dspear", "seed": 0, "episode": e, "return": 10.0 + e} for e in range(2)]
    done = make_run(tmp_path / "done", [metric], episodes)
    early = make_run(tmp_path / "early")
    code, err = refusal([done, early], capsys)
    assert code == 2 and err[0].startswith(f"error: {early} has no evaluation yet")
    assert not os.path.exists(os.path.join(done, "table.md"))  # checked every directory before writing any

    report.main([done])
    assert "| Lift | 10.50 ± 0.00 | 305.44 |" in capsys.readouterr().out
    assert all(os.path.exists(os.path.join(done, f)) for f in ("table.md", "curves.png", "stability.png"))


def test_the_training_programs_report_skips_a_run_without_evaluation(tmp_path):
    run = make_run(tmp_path / "lift")
    report.write_report(run)  # what experiments.cli.run calls at its end, e.g. after a --time-budget stop
    assert sorted(os.listdir(run)) == ["config.json", "eval_episodes.csv", "metrics.csv", "timing.csv"]
