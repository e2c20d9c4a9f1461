"""``python -m experiments.report``: a report of a run, or one line saying why there is none yet (exit status 2)."""
import csv
import dataclasses
import json
import os

import jax
import pytest

from experiments import logs, report, run_args, rundir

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
    args = run_args.RunArgs(env="Lift", algo="dspear", seeds=1, steps=800, warmup=400, eval_every=400, out=str(path))
    with open(os.path.join(path, "config.json"), "w") as f:
        json.dump({"args": args.flags(), "train": dataclasses.asdict(args.train_config()),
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


def test_the_training_clis_report_skips_a_run_without_evaluation(tmp_path):
    run = make_run(tmp_path / "lift")
    report.write_report(run)  # what experiments.cli.run calls at its end, e.g. after a --time-budget stop
    assert sorted(os.listdir(run)) == ["config.json", "eval_episodes.csv", "metrics.csv", "timing.csv"]


def episode_rows(evaluations, algo="dspear", seed=0):
    """eval_episodes.csv rows (strings, as read back) of ``evaluations``: step -> the returns of its episodes."""
    return [{"step": str(step), "algo": algo, "seed": str(seed), "episode": str(e), "return": str(ret)}
            for step, returns in evaluations.items() for e, ret in enumerate(returns)]


def test_the_final_return_is_the_last_evaluation_never_two_merged():
    # Two evaluations of 5 episodes: the last 10 episodes would merge them (150); the last evaluation is 200.
    rows = episode_rows({1000: [100.0] * 5, 2000: [190.0, 200.0, 200.0, 200.0, 210.0]})
    rows += episode_rows({2000: [50.0] * 3, 1000: [10.0] * 3, 1500: [20.0] * 3}, seed=1)  # any order in the file
    assert report.final_scores(rows) == {"dspear": {0: 200.0, 1: 50.0}}
    last = report.last_evaluations(rows)["dspear"]
    assert last[0] == report.LastEvaluation(2000, (190.0, 200.0, 200.0, 200.0, 210.0)) and last[1].step == 2000


def test_the_table_says_what_stands_behind_our_numbers(tmp_path):
    rows = episode_rows({5000: [0.0] * 5, 10000: [10.0] * 5}) + episode_rows({5000: [0.0] * 5}, seed=1)
    text = report.protocol_text({"steps": 10000, "envs_per_seed": 8}, report.last_evaluations(rows))
    assert text == ("2 seeds × 5,000–10,000 steps, K=8 (envs per seed), last evaluation 5 episodes at steps "
                    "5,000–10,000")
    assert report.protocol_text({"steps": 10000, "envs_per_seed": 1}, {}) == "no evaluation logged yet"
    metric = {k: 0.5 for k in METRIC_FIELDS} | {"step": 400, "algo": "dspear", "seed": 0}
    run = make_run(tmp_path / "lift", [metric], [{"step": 400, "algo": "dspear", "seed": 0, "episode": e,
                                                  "return": 1.0} for e in range(3)])
    report.write_report(run)
    table = open(os.path.join(run, "table.md")).read()
    assert ("the mean return of each seed's last evaluation (all its episodes at its largest evaluated step, never "
            "two evaluations merged)") in table
    assert ("The paper's (Table III): 5 seeds × 250,000 steps. Ours: Lift: 1 seed × 400 steps (of --steps 800), "
            "K=1 (envs per seed), last evaluation 3 episodes at step 400.") in table
    assert "robosuite-benchmark" not in table  # no SAC in this run: no published SAC beside it


def test_the_published_sac_stands_beside_ours():
    seed = {"path": "runs/x/progress.csv", "at_most_steps": {"step": 248300, "epoch": 97, "return": 200.0,
                                                              "episodes": 5}}
    published = {"repository": "github.com/ARISE-Initiative/robosuite-benchmark", "commit": "b229f74" + "0" * 33,
                 "columns": {"step": "exploration/num steps total", "return": "evaluation/Returns Mean"},
                 "at_most_steps": 250000, "tasks": {"Lift": {
                     "17": seed | {"end": {"step": 5003300, "epoch": 1999, "return": 400.0, "episodes": 5}},
                     "59": seed | {"at_most_steps": seed["at_most_steps"] | {"return": 100.0},
                                   "end": {"step": 3005800, "epoch": 1200, "return": 300.0, "episodes": 5}}}}}
    table = report.table_markdown({"Lift": {"sac": {0: 150.0, 1: 160.0}}, "Door": {"sac": {0: 1.0}}},
                                  published=published).splitlines()
    assert table[0] == ("| env | sac (ours) | sac (paper) | robosuite-benchmark SAC (Panda, OSC_POSE), 250k | "
                        "robosuite-benchmark SAC (Panda, OSC_POSE), end |")
    assert table[2:4] == ["| Lift | 155.00 ± 5.00 | 156.91 | 150.00 ± 50.00 | 350.00 ± 50.00 |",
                          "| Door | 1.00 ± 0.00 | 149.27 | – | – |"]
    assert table[-1] == (
        'robosuite-benchmark SAC (Panda, OSC_POSE): its controller is OSC_POSE, ours OSC_POSITION. The column '
        '"evaluation/Returns Mean" in the last row at most 250,000 environment steps ("exploration/num steps total") '
        'and in the last row, mean ± std over seeds, of github.com/ARISE-Initiative/robosuite-benchmark at b229f74: '
        "Lift: 2 seeds, each seed's evaluation (5 episodes) at step 248,300 and at its end, step "
        "3,005,800–5,003,300, from runs/Lift-Panda-OSC-POSE-SEED*/*/progress.csv.")
