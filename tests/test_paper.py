"""The results generator (experiments.paper) on fixture run directories: tables, intervals, figures, README."""
import csv
import json
import os

import numpy as np
import pytest

from experiments import paper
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


def test_bootstrap_needs_two_seeds():
    with pytest.raises(ValueError, match="at least 2 seeds"):
        paper.bootstrap_difference([1.0], [2.0, 3.0])


def write_run(run_dir, env, returns_by_algo, envs_per_seed=1):
    """A run directory as the CLI writes it: config.json, metrics.csv and eval_episodes.csv, two evaluations."""
    os.makedirs(run_dir)
    algos = ",".join(returns_by_algo)
    seeds = len(next(iter(returns_by_algo.values())))
    with open(os.path.join(run_dir, "config.json"), "w") as f:
        json.dump({"args": {"env": env, "algo": algos, "seeds": seeds, "steps": 2000, "envs_per_seed": envs_per_seed},
                   "backend": "mjx", "device": "cuda:0", "jax": "0.11.2"}, f)
    metric_fields = ["step", "algo", "seed", "eval_return", "train_return", "lam", "cv", "critic_loss", "q_mean"]
    with open(os.path.join(run_dir, "metrics.csv"), "w", newline="") as fm, \
            open(os.path.join(run_dir, "eval_episodes.csv"), "w", newline="") as fe:
        wm, we = csv.DictWriter(fm, metric_fields), csv.DictWriter(fe, EPISODE_FIELDS)
        wm.writeheader(), we.writeheader()
        for algo, finals in returns_by_algo.items():
            for seed, final in enumerate(finals):
                for step, value in ((1000, 0.0), (2000, final)):
                    wm.writerow({"step": step, "algo": algo, "seed": seed, "eval_return": value, "train_return": 0,
                                 "lam": 0.5, "cv": 0.1, "critic_loss": 1.0, "q_mean": 2.0})
                    for e in range(10):
                        we.writerow({"step": step, "algo": algo, "seed": seed, "episode": e, "return": value})


@pytest.fixture
def results(tmp_path):
    base = str(tmp_path / "results")
    write_run(os.path.join(base, "table", "lift"), "Lift",
              {"dspear": [300, 310, 320], "sac": [150, 160, 170], "td3": [305, 315, 310]})
    write_run(os.path.join(base, "ablation", "lift"), "Lift",
              {"dspear": [300, 310, 320], "no-dual-stream": [200, 210, 190]})
    write_run(os.path.join(base, "envs_per_seed", "k1"), "Lift", {"dspear": [300, 310, 320]}, envs_per_seed=1)
    write_run(os.path.join(base, "envs_per_seed", "k8"), "Lift", {"dspear": [305, 300, 325]}, envs_per_seed=8)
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
    assert "| Lift | 310.00 ± 8.16 | 305.44 | 160.00 ± 8.16 | 156.91 | 310.00 ± 4.08 | 164.87 |" in text
    assert "Lift: dspear − sac = +150.00" in text and "(dspear above sac" in text
    assert "dspear − td3 = +0.00" in text and "not separated from td3" in text
    assert "Lift ≈ 218 (ours, SAC: 160.00 ± 8.16)" in text
    assert "dspear − no-dual-stream = +110.00" in text
    assert "| dspear, K=8 | 310.00 ± 10.80 | 3 |" in text and "dspear, K=8 − dspear, K=1: +0.00" in text
    assert "- `table/lift`: Lift, dspear,sac,td3, 3 seeds × 2,000 steps, K=1, backend mjx, cuda:0" in text
    for name in ("curves.png", "ablation.png", "envs_per_seed.png", "table.md", "table/lift/curves.png",
                 "table/lift/stability.png", "ablation/lift/table.md"):
        assert os.path.getsize(os.path.join(results, name)) > 0, name
    assert paper.main([results]) == 0 and open(readme).read() == text  # regenerating changes nothing


def test_generate_fails_cleanly_without_runs_or_markers(tmp_path, results, capsys):
    assert paper.main([str(tmp_path / "empty")]) == 2
    assert "no run directories" in capsys.readouterr().err
    with open(os.path.join(results, "README.md"), "w") as f:
        f.write("# Results without markers\n")
    assert paper.main([results]) == 2
    assert "markers" in capsys.readouterr().err
