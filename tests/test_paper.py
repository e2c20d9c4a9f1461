"""The results generator (experiments.paper) on fixture run directories: tables, intervals, figures, README; and
the published robosuite-benchmark SAC numbers (experiments.published) from a synthetic checkout."""
import csv
import json
import os
import subprocess

import numpy as np
import pytest

from experiments import paper, published
from experiments.logs import EPISODE_FIELDS


def test_bootstrap_interval_separates_distinct_groups_and_not_identical_ones():
    rng = np.random.default_rng(0)
    high, low = rng.normal(300, 10, 5), rng.normal(150, 10, 5)
    diff, lo, hi = paper.bootstrap_difference(high, low)
    assert diff == pytest.approx(high.mean() - low.mean())
    assert 0 < lo < diff < hi
    same = rng.normal(200, 30, 5)
    _, lo, hi = paper.bootstrap_difference(same, same + rng.normal(0, 1, 5))
    assert lo < 0 < hi
    assert paper.bootstrap_difference(high, low) == paper.bootstrap_difference(high, low)  # fixed seed


def test_bootstrap_interval_covers_the_true_difference_at_its_level():
    # Frequentist check of the 95% interval with 10 seeds a group: coverage of the true difference (100) over
    # 400 independent experiments. The percentile bootstrap undercovers at small n; 0.88 is its floor here.
    rng = np.random.default_rng(1)
    covered = 0
    for _ in range(400):
        _, lo, hi = paper.bootstrap_difference(rng.normal(300, 20, 10), rng.normal(200, 20, 10), resamples=2000)
        covered += lo <= 100 <= hi
    assert 0.88 <= covered / 400 <= 0.99


def test_bootstrap_interval_of_a_mean_covers_it_at_its_level_and_narrows_with_seeds():
    rng = np.random.default_rng(1)
    covered = 0
    for _ in range(400):
        mean, lo, hi = paper.bootstrap_mean(rng.normal(200, 20, 10), resamples=2000)
        assert lo <= mean <= hi
        covered += lo <= 200 <= hi
    assert 0.88 <= covered / 400 <= 0.99
    widths = [np.subtract(*paper.bootstrap_mean(rng.normal(0, 1, n))[2:0:-1]) for n in (5, 500)]
    assert widths[1] < widths[0] / 5
    assert paper.interval_cell([1.0]) == "1.00 ± 0.00"  # one seed: no interval
    with pytest.raises(ValueError, match="at least 2 seeds"):
        paper.bootstrap_mean([1.0])


def test_the_k_curves_band_each_evaluation_by_its_bootstrap_interval():
    rows = [{"algo": "dspear", "step": str(step), "seed": str(seed), "eval_return": str(value)}
            for step, values in ((5000, [1.0, 2.0, 6.0]), (10000, [4.0])) for seed, value in enumerate(values)]
    rows.append({"algo": "sac", "step": "5000", "seed": "0", "eval_return": "99"})
    rows.append({"algo": "dspear", "step": "10000", "seed": "1", "eval_return": "nan"})  # not evaluated: left out
    steps, means, lows, highs = paper.bootstrap_curve(rows, "dspear")
    assert steps.tolist() == [5000, 10000] and means.tolist() == [3.0, 4.0]
    assert (lows[0], highs[0]) == paper.bootstrap_mean([1.0, 2.0, 6.0])[1:]
    assert np.isnan(lows[1]) and np.isnan(highs[1])  # one seed: no band


def test_bootstrap_needs_two_seeds():
    with pytest.raises(ValueError, match="at least 2 seeds"):
        paper.bootstrap_difference([1.0], [2.0, 3.0])


def write_run(run_dir, env, returns_by_algo, envs_per_seed=1, episodes=10, steps=(1000, 2000), backend="mjx",
              first_seed=0, physics=None):
    """A run directory as the CLI writes it: config.json, metrics.csv and eval_episodes.csv, two evaluations of
    ``episodes`` episodes (each seed returns its seed number at the first of ``steps``, the given final return
    at the second); its seeds start at ``first_seed``."""
    os.makedirs(run_dir)
    algos = ",".join(returns_by_algo)
    seeds = len(next(iter(returns_by_algo.values())))
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump({"args": {"env": env, "algo": algos, "seed": first_seed, "seeds": seeds, "steps": steps[1],
                            "envs_per_seed": envs_per_seed, "out": run_dir}, "backend": backend, "device": "cuda:0",
                   "jax": "0.11.2", **({"physics": physics} if physics else {})}, f)
    metric_fields = ["step", "algo", "seed", "eval_return", "train_return", "lam", "cv", "critic_loss", "q_mean"]
    with open(os.path.join(run_dir, "metrics.csv"), "w", newline="") as fm, \
            open(os.path.join(run_dir, "eval_episodes.csv"), "w", newline="") as fe:
        wm, we = csv.DictWriter(fm, metric_fields), csv.DictWriter(fe, EPISODE_FIELDS)
        wm.writeheader(), we.writeheader()
        for algo, finals in returns_by_algo.items():
            for seed, final in enumerate(finals, start=first_seed):
                for step, value in ((steps[0], float(seed)), (steps[1], final)):
                    wm.writerow({"step": step, "algo": algo, "seed": seed, "eval_return": value, "train_return": 0,
                                 "lam": 0.5, "cv": 0.1, "critic_loss": 1.0, "q_mean": 2.0})
                    for e in range(episodes):
                        we.writerow({"step": step, "algo": algo, "seed": seed, "episode": e, "return": value})


@pytest.fixture
def results(tmp_path):
    base = str(tmp_path / "results")
    write_run(os.path.join(base, "table", "lift"), "Lift",
              {"dspear": [300, 310, 320], "sac": [150, 160, 170], "td3": [305, 315, 310]})
    write_run(os.path.join(base, "ablation", "lift"), "Lift",
              {"dspear": [300, 310, 320], "no-dual-stream": [200, 210, 190]})
    # Five episodes an evaluation: the last 10 episodes would merge the two evaluations (half the final returns).
    write_run(os.path.join(base, "envs_per_seed", "k1"), "Lift", {"dspear": [300, 310, 320]}, envs_per_seed=1,
              episodes=5)
    write_run(os.path.join(base, "envs_per_seed", "k8"), "Lift", {"dspear": [305, 300, 325]}, envs_per_seed=8,
              episodes=5)
    return base


def test_generate_writes_tables_intervals_figures_and_keeps_the_hand_written_reading(results, capsys):
    readme = os.path.join(results, "README.md")
    with open(readme, "w") as f:
        f.write(f"# Results\n\nintro kept\n\n{paper.BEGIN}\nstale\n{paper.END}\n\n## Reading\nhand-written\n")
    assert paper.main([results]) == 0
    said = capsys.readouterr().err  # it says what it wrote over
    assert said.startswith(f"rewrote in {results}: ") and "table/lift/ (its report)" in said and "README.md" in said
    text = open(readme).read()
    assert "intro kept" in text and "hand-written" in text and "stale" not in text
    # ours beside the paper's and robosuite-benchmark's SAC at 250k steps and at its end (the committed JSON)
    assert ("| Lift | 310.00 ± 8.16 | 305.44 | 160.00 ± 8.16 | 156.91 | 310.00 ± 4.08 | 164.87 | 198.11 ± 33.91 | "
            "418.39 ± 48.37 |") in text
    assert ("Ours: Lift: 3 seeds × 2,000 steps, K=1 (envs per seed), last evaluation 10 episodes at step 2,000."
            in text)
    assert "Lift: dspear − sac = +150.00" in text and "(dspear above sac" in text
    assert "dspear − td3 = +0.00" in text and "not separated from td3" in text
    assert "dspear − no-dual-stream = +110.00" in text
    assert ("| dspear, K=8 (mjx) | – | – | 310.00 ± 10.80 [300.00, 325.00] | 155.50 ± 5.72 | 5 episodes at step 2,000 "
            "| 3 | not recorded |") in text
    assert "- dspear K=8 − K=1 (mjx), at last evaluation: +0.00, 95% bootstrap interval" in text
    assert "| Lift | mean ± std over 5 | 198.11 ± 33.91 | 418.39 ± 48.37 | |" in text
    assert "| Door | 83 | 472.55 (248,300) | 0.79 (5,003,300) | `runs/Door-Panda-OSC-POSE-SEED83/" in text
    assert "- `table/lift`: Lift, dspear,sac,td3, 3 seeds × 2,000 steps, K=1, backend mjx, cuda:0" in text
    for name in ("curves.png", "ablation.png", "envs_per_seed.png", "table.md", "table/lift/curves.png",
                 "table/lift/stability.png", "ablation/lift/table.md"):
        assert os.path.getsize(os.path.join(results, name)) > 0, name
    assert paper.main([results]) == 0 and open(readme).read() == text  # regenerating changes nothing


def test_a_table_run_one_algorithm_a_program_is_the_table_of_one_program(tmp_path):
    """experiments.programs' per-algorithm programs (table/lift-dspear, ...) land one run folder per algorithm; the
    table's rows and intervals are those of the one program that ran them all."""
    finals = {"dspear": [300, 310, 320], "sac": [150, 160, 170], "td3": [305, 315, 310]}
    whole, split = str(tmp_path / "whole"), str(tmp_path / "split")
    write_run(os.path.join(whole, "table", "lift"), "Lift", finals)
    for algo, returns in finals.items():
        write_run(os.path.join(split, "table", f"lift-{algo}"), "Lift", {algo: returns})
    table = lambda results: paper.generate(results)[0].split("Made by:")[0]  # noqa: E731 (the run list differs)
    assert "| Lift | 310.00 ± 8.16 | 305.44 | 160.00 ± 8.16 |" in table(whole)
    assert table(split) == table(whole)


def test_a_program_stopped_before_its_steps_is_marked_partial_with_its_card_and_no_empty_difference_list(tmp_path):
    """A lease's time budget stops a program mid-run (table/lift-dspear at 185,000 of 250,000 on an H200): its line
    under "Made by" says where it stopped and on which card; D-SPEAR alone has no baseline to subtract."""
    run = str(tmp_path / "results" / "table" / "lift-dspear")
    write_run(run, "Lift", {"dspear": [300, 310, 320]})
    with open(os.path.join(run, "config.json")) as f:
        c = json.load(f)
    c["args"]["steps"], c["device_kind"] = 250_000, "NVIDIA H200"
    with open(os.path.join(run, "config.json"), "w") as f:
        json.dump(c, f)
    block = paper.generate(str(tmp_path / "results"))[0]
    assert ("- `table/lift-dspear`: Lift, dspear, 3 seeds × 250,000 steps (stopped at 2,000: partial), K=1, backend "
            "mjx, NVIDIA H200, jax 0.11.2") in block
    assert "against each baseline" not in block


def test_a_table_joins_one_algorithms_seeds_run_apart_and_refuses_one_seed_held_twice(tmp_path, capsys):
    """Seeds 0–2 and 3–4 of D-SPEAR run as two programs are one row of five seeds; a second run of D-SPEAR seed 0 (a
    whole table beside one algorithm's program of it, say) is refused in one line, never merged or dropped."""
    results = str(tmp_path / "results")
    write_run(os.path.join(results, "table", "lift-dspear"), "Lift", {"dspear": [300, 310, 320]})
    write_run(os.path.join(results, "table", "lift-dspear-more"), "Lift", {"dspear": [330, 340]}, first_seed=3)
    assert "| Lift | 320.00 ± 14.14 | 305.44 |" in paper.generate(results)[0]
    write_run(os.path.join(results, "table", "lift"), "Lift", {"dspear": [100], "sac": [150]})
    open(os.path.join(results, "README.md"), "w").write(f"{paper.BEGIN}\n{paper.END}\n")
    assert paper.main([results]) == 2
    said = capsys.readouterr().err.strip()
    assert said.endswith("table/lift-dspear both hold Lift dspear seed 0; move one out of the results folder")
    assert "\n" not in said


def test_generate_fails_cleanly_without_runs_or_markers(tmp_path, results, capsys):
    assert paper.main([str(tmp_path / "empty")]) == 2
    assert "no run directories" in capsys.readouterr().err
    with open(os.path.join(results, "README.md"), "w") as f:
        f.write("# Results without markers\n")
    assert paper.main([results]) == 2
    assert "markers" in capsys.readouterr().err


PROGRESS_FIELDS = ["Epoch", "exploration/num steps total", "evaluation/Returns Mean", "evaluation/Num Paths",
                   "evaluation/Average Returns"]


def progress_csv(steps_and_returns):
    rows = [",".join(PROGRESS_FIELDS)]
    rows += [f"{epoch},{step},{ret},5,{ret}" for epoch, (step, ret) in enumerate(steps_and_returns)]
    return "\n".join(rows) + "\n"


def variant(task, controller="OSC_POSE"):
    env = {"env_name": task, "robots": ["Panda"], "controller": controller}
    return json.dumps({"algorithm": "SAC", "eval_environment_kwargs": env, "expl_environment_kwargs": env})


def checkout(path, runs):
    """A git repository laid out as robosuite-benchmark: runs/<dir>/<name>/{progress.csv,variant.json}."""
    for run_dir, (progress, variant_json) in runs.items():
        os.makedirs(os.path.join(path, run_dir))
        with open(os.path.join(path, run_dir, "progress.csv"), "w") as f:
            f.write(progress)
        with open(os.path.join(path, run_dir, "variant.json"), "w") as f:
            f.write(variant_json)
    git = ["git", "-C", str(path), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run(["git", "init", "-q", str(path)], check=True)
    subprocess.run(git + ["add", "."], check=True)
    subprocess.run(git + ["commit", "-q", "-m", "runs"], check=True)
    return subprocess.run(git + ["rev-parse", "HEAD"], check=True, capture_output=True, text=True).stdout.strip()


def test_published_reads_the_last_row_at_most_250k_steps_and_the_last_row(tmp_path, capsys):
    repo = tmp_path / "robosuite-benchmark"
    commit = checkout(repo, {
        "runs/Lift-Panda-OSC-POSE-SEED17/a": (progress_csv([(247_500, 1.0), (250_000, 2.0), (252_500, 3.0),
                                                            (255_000, 4.0)]), variant("Lift")),
        "runs/Lift-Panda-OSC-POSE-SEED59/b": (progress_csv([(248_300, 5.0), (250_800, 6.0)]), variant("Lift")),
        "runs/Lift-Panda-JOINT-VELOCITY-SEED17/c": (progress_csv([(1, 9.0)]), variant("Lift", "JOINT_VELOCITY")),
        "runs/Door-Panda-OSC-POSE-SEED17/d": (progress_csv([(5_800, 7.0), (8_300, 8.0)]), variant("Door")),
    })
    out = str(tmp_path / "sac.json")
    assert published.main([str(repo), out]) == 0
    data = json.load(open(out))
    assert data["commit"] == commit and data["controller"] == "OSC_POSE" and data["robot"] == "Panda"
    assert data["columns"]["return"] == "evaluation/Returns Mean"
    assert data["columns"]["step"] == "exploration/num steps total"
    lift = data["tasks"]["Lift"]
    assert list(lift) == ["17", "59"]  # the JOINT_VELOCITY run is not read
    assert lift["17"] == {"path": "runs/Lift-Panda-OSC-POSE-SEED17/a/progress.csv",
                          "at_most_steps": {"step": 250_000, "epoch": 1, "return": 2.0, "episodes": 5},
                          "end": {"step": 255_000, "epoch": 3, "return": 4.0, "episodes": 5}}
    assert lift["59"]["at_most_steps"]["step"] == 248_300 and lift["59"]["end"]["return"] == 6.0
    assert data["tasks"]["Door"]["17"]["at_most_steps"] == data["tasks"]["Door"]["17"]["end"]  # ends before 250k
    s = published.summary(data, "Lift")
    assert s["at_most_steps"] == {"mean": 3.5, "std": 1.5, "steps": (248_300, 250_000)}
    assert s["end"]["steps"] == (250_800, 255_000) and s["seeds"] == 2
    assert "Lift: 2 seeds, at <= 250,000 steps 3.50 ± 1.50" in capsys.readouterr().out


def test_published_refuses_a_run_that_is_not_what_its_path_says_in_one_line(tmp_path, capsys):
    repo = tmp_path / "robosuite-benchmark"
    wrong = variant("Lift", "OSC_POSITION")
    checkout(repo, {"runs/Lift-Panda-OSC-POSE-SEED17/a": (progress_csv([(5_800, 1.0)]), wrong),
                    "runs/Door-Panda-OSC-POSE-SEED17/d": (progress_csv([(5_800, 1.0)]), variant("Door"))})
    assert published.main([str(repo), str(tmp_path / "sac.json")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == ["error: runs/Lift-Panda-OSC-POSE-SEED17/a/progress.csv: expected ('SAC', 'Lift', ['Panda'], "
                   "'OSC_POSE'), its variant.json has ('SAC', 'Lift', ['Panda'], 'OSC_POSITION')"]
    assert published.main([str(tmp_path), str(tmp_path / "sac.json")]) == 2  # not a git checkout
    assert len(capsys.readouterr().err.splitlines()) == 1
    with pytest.raises(ValueError, match="no row at most 250,000 steps"):
        published.seed_record(progress_csv([(252_500, 1.0)]), "p.csv")


def test_the_committed_published_json_is_five_seeds_of_each_task_at_the_benchmarks_commit():
    data = published.load()
    assert data["commit"] == "b229f7442f3590dd0e0cad21dc6ae52f410a34bc"
    for task in ("Lift", "Door"):
        assert sorted(map(int, data["tasks"][task])) == [17, 59, 83, 129, 251]
        assert all(s["at_most_steps"]["step"] == 248_300 and s["end"]["episodes"] == 5
                   for s in data["tasks"][task].values())


def test_the_k_section_compares_a_run_under_way_at_its_last_step_not_at_the_others_end(tmp_path):
    """Regression: "at last evaluation" set a run stopped at 25,000 steps beside one finished at 50,000."""
    base = tmp_path / "envs_per_seed"
    write_run(str(base / "k1"), "Lift", {"dspear": [300, 310, 320]}, envs_per_seed=1, steps=(20_000, 25_000),
              backend="mujoco")
    write_run(str(base / "k100"), "Lift", {"dspear": [200, 210, 220]}, envs_per_seed=100, steps=(25_000, 50_000),
              backend="mujoco")
    text = "\n".join(paper.envs_per_seed_section(paper.run_dirs(str(base)), str(tmp_path / "k.png")))
    # at 25k: K=1's last evaluation (mean 310), K=100's first (each seed its seed number: mean 1)
    assert "- dspear K=100 − K=1 (mujoco), at 25,000 steps (the shorter run's last evaluation): -309.00" in text
    assert "at last evaluation" not in text


def test_the_k_section_compares_each_algorithm_to_its_smallest_k_and_dspear_to_sac_at_25k_and_at_the_end(tmp_path):
    base = tmp_path / "envs_per_seed"
    for name, k, dspear, sac in (("k1", 1, [300, 310, 320], [150, 160, 170]), ("k100", 100, [200, 210, 220],
                                                                               [140, 150, 160])):
        run = str(base / name)
        write_run(run, "Lift", {"dspear": dspear, "sac": sac}, envs_per_seed=k, steps=(25_000, 50_000),
                  backend="mujoco")
        with open(os.path.join(run, "timing.csv"), "w") as f:
            f.write("step,chunk_s,seed_env_steps_per_s\n25000,600.0,1\n50000,300.0,1\n")
    text = "\n".join(paper.envs_per_seed_section(paper.run_dirs(str(base)), str(tmp_path / "k.png")))
    # at 25k each seed's evaluation returned its seed number (0, 1, 2): mean 1
    # mean over its two evaluations: seed i gives (i + its final return) / 2
    # cells: mean ± std [95% bootstrap interval of the mean]; 50,000 is also each run's last evaluation
    assert ("| dspear, K=100 (mujoco) | 1.00 ± 0.82 [0.00, 2.00] | 210.00 ± 8.16 [200.00, 220.00] | 210.00 ± 8.16 "
            "[200.00, 220.00] | 105.50 ± 4.49 | 10 episodes at step 50,000 | 3 | 15.0 min |") in text
    assert "- dspear K=100 − K=1 (mujoco), at 50,000 steps: -100.00, 95% bootstrap interval" in text
    assert "- sac K=100 − K=1 (mujoco), at 50,000 steps: -10.00" in text
    assert "- dspear − sac at K=1 (mujoco), at 50,000 steps: +150.00" in text
    assert "- dspear − sac at K=100 (mujoco), at 50,000 steps: +60.00" in text
    assert "- dspear K=100 − K=1 (mujoco), at 25,000 steps: +0.00" in text
    assert "at last evaluation" not in text  # the runs ended at 50,000, which has its own lines
    assert "sac − dspear" not in text and "K=1 − K=1" not in text
    assert os.path.getsize(tmp_path / "k.png") > 0


def test_the_k_section_takes_runs_of_one_program_over_other_seeds_as_one_experiment(tmp_path):
    """Seeds 3 and 4 run apart from seeds 0-2 (same flags otherwise) make one 5-seed row; the same seed twice in
    one experiment is refused."""
    base = tmp_path / "envs_per_seed"
    write_run(str(base / "k1"), "Lift", {"dspear": [300, 310, 320]}, steps=(25_000, 50_000), backend="mujoco")
    write_run(str(base / "k1_seeds3-4"), "Lift", {"dspear": [330, 340]}, steps=(25_000, 50_000), backend="mujoco",
              first_seed=3)
    write_run(str(base / "k100"), "Lift", {"dspear": [200, 210, 220]}, envs_per_seed=100, steps=(25_000, 50_000),
              backend="mujoco")
    text = "\n".join(paper.envs_per_seed_section(paper.run_dirs(str(base)), str(tmp_path / "k.png")))
    # one K=1 row over seeds 0-4 (finals 300..340: mean 320), at 25k each seed returned its number (mean 2)
    assert ("| dspear, K=1 (mujoco) | 2.00 ± 1.41 [0.80, 3.20] | 320.00 ± 14.14 [308.00, 332.00] | 320.00 ± 14.14 "
            "[308.00, 332.00] | 161.00 ± 7.78 | 10 episodes at step 50,000 | 5 |") in text
    assert text.count("| dspear, K=1 (mujoco)") == 1
    assert "- dspear K=100 − K=1 (mujoco), at 50,000 steps: -110.00, 95% bootstrap interval" in text
    assert "(3 and 5 seeds)" in text
    write_run(str(base / "k1_again"), "Lift", {"dspear": [1, 2]}, steps=(25_000, 50_000), backend="mujoco",
              first_seed=4)
    with pytest.raises(ValueError, match="both hold seed 4"):
        paper.envs_per_seed_section(paper.run_dirs(str(base)), str(tmp_path / "k.png"))


def test_runs_of_the_same_flags_on_other_physics_are_not_one_experiment(tmp_path):
    """The same --physics flag simulates otherwise when the defaults change: runs whose recorded physics differ
    are two experiments (no seed clash), and two experiments of one algorithm, K and backend are refused."""
    base = tmp_path / "envs_per_seed"
    write_run(str(base / "k1_old"), "Lift", {"dspear": [300, 310]}, steps=(25_000, 50_000), backend="mujoco")
    write_run(str(base / "k1_new"), "Lift", {"dspear": [100, 110]}, steps=(25_000, 50_000), backend="mujoco",
              physics={"iterations": 10, "ls_iterations": 50})
    assert len(paper.studies(paper.run_dirs(str(base)))) == 2
    with pytest.raises(ValueError, match="another experiment of dspear at K=1 on mujoco"):
        paper.envs_per_seed_section(paper.run_dirs(str(base)), str(tmp_path / "k.png"))
