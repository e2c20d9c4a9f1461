"""Tables and figures from a run directory's CSVs (regenerable: ``python -m experiments.report RUN_DIR...``).

- table.md: per env, per algorithm, the final performance as the paper defines it (mean return of the last 10
  evaluation episodes of each seed), mean ± std over seeds, with the paper's number beside it; and, where
  ``experiments.evaluate`` wrote robosuite_eval.csv, the same policies' returns in robosuite itself.
- curves.png: evaluation return vs steps, mean ± std over seeds (the paper's Fig. 3 / 4 layout).
- stability.png: λ, CV, critic loss and mean Q over training, mean over seeds.

A directory that is not a run, or a run with no evaluation logged yet, gets no report: one line on stderr says what
is missing and what to do, exit status 2 (``missing``).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
from collections import defaultdict

import numpy as np

from experiments.rundir import (CONFIG, CURVES_PNG, EPISODES_CSV, METRICS_CSV, ROBOSUITE_CSV, STABILITY_PNG,
                                TABLE_MD)

PAPER = {  # Table III of the paper: final returns
    "Lift": {"dspear": 305.44, "sac": 156.91, "td3": 164.87, "ddpg": 24.64},
    "Door": {"dspear": 210.37, "sac": 149.27, "td3": 164.40, "ddpg": 11.35},
}
LAST_EPISODES = 10
STABILITY = ("lam", "cv", "critic_loss", "q_mean")


def read_csv(path: str) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def final_scores(episode_rows: list[dict], last: int = LAST_EPISODES) -> dict[str, dict[int, float]]:
    """algo -> seed -> mean return of that seed's last ``last`` evaluation episodes."""
    by_run = defaultdict(list)
    for r in episode_rows:
        by_run[(r["algo"], int(r["seed"]))].append((int(r["step"]), int(r["episode"]), float(r["return"])))
    scores: dict[str, dict[int, float]] = defaultdict(dict)
    for (algo, seed), episodes in by_run.items():
        scores[algo][seed] = float(np.mean([ret for _, _, ret in sorted(episodes)[-last:]]))
    return dict(scores)


def mean_std_cell(values) -> str:
    values = np.asarray(list(values), np.float64)
    return f"{values.mean():.2f} ± {values.std():.2f}" if values.size else "–"


def table_markdown(results: dict[str, dict[str, dict[int, float]]],
                   robosuite: dict[str, dict[str, dict[int, float]]] | None = None) -> str:
    """Markdown table: one row per env, for each algorithm ours (mean ± std over seeds), the paper's, and robosuite's."""
    algos = []
    for per_env in results.values():
        algos += [a for a in per_env if a not in algos]
    header = ["env"]
    for a in algos:
        header += [f"{a} (ours)", f"{a} (paper)"] + ([f"{a} (robosuite)"] if robosuite else [])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for env, per_env in results.items():
        row = [env]
        for a in algos:
            row.append(mean_std_cell(per_env.get(a, {}).values()))
            paper = PAPER.get(env, {}).get(a)
            row.append(f"{paper:.2f}" if paper is not None else "–")
            if robosuite:
                row.append(mean_std_cell(robosuite.get(env, {}).get(a, {}).values()))
        lines.append("| " + " | ".join(row) + " |")
    seeds = sorted({len(s) for per_env in results.values() for s in per_env.values()})
    lines.append("")
    lines.append(f"Final performance: mean return of the last {LAST_EPISODES} evaluation episodes of each seed, "
                 f"mean ± std over seeds ({'/'.join(map(str, seeds))} seeds).")
    return "\n".join(lines) + "\n"


def _env_of(run_dir: str) -> str:
    with open(os.path.join(run_dir, CONFIG)) as f:
        return json.load(f)["args"]["env"]


def curves_by_algo(metric_rows, key):
    """algo -> (steps, mean over seeds, std over seeds) of column ``key``."""
    by_algo = defaultdict(lambda: defaultdict(list))
    for r in metric_rows:
        by_algo[r["algo"]][int(r["step"])].append(float(r[key]))
    out = {}
    for algo, per_step in by_algo.items():
        steps = np.array(sorted(per_step))
        values = [np.asarray(per_step[s]) for s in steps]
        out[algo] = (steps, np.array([np.nanmean(v) for v in values]), np.array([np.nanstd(v) for v in values]))
    return out


def plot_curves(run_dirs: list[str], path: str, title: str = "Evaluation return") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(run_dirs), figsize=(6 * len(run_dirs), 4), squeeze=False)
    for ax, run_dir in zip(axes[0], run_dirs):
        rows = read_csv(os.path.join(run_dir, METRICS_CSV))
        for algo, (steps, mean, std) in curves_by_algo(rows, "eval_return").items():
            ax.plot(steps, mean, label=algo)
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax.set(title=f"{_env_of(run_dir)}: {title}", xlabel="environment steps", ylabel="episode return")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_stability(run_dir: str, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_csv(os.path.join(run_dir, METRICS_CSV))
    fig, axes = plt.subplots(1, len(STABILITY), figsize=(4.5 * len(STABILITY), 3.5))
    for ax, key in zip(axes, STABILITY):
        for algo, (steps, mean, std) in curves_by_algo(rows, key).items():
            ax.plot(steps, mean, label=algo)
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax.set(title=key, xlabel="environment steps")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def collect(run_dirs: list[str]):
    """(ours, robosuite): env -> algo -> seed -> final score, from each run directory's CSVs."""
    ours, robosuite = {}, {}
    for run_dir in run_dirs:
        env = _env_of(run_dir)
        ours.setdefault(env, {}).update(final_scores(read_csv(os.path.join(run_dir, EPISODES_CSV))))
        rs_path = os.path.join(run_dir, ROBOSUITE_CSV)
        if os.path.exists(rs_path):
            robosuite.setdefault(env, {}).update(final_scores(read_csv(rs_path)))
    return ours, robosuite


def missing(run_dir: str) -> str | None:
    """Why ``run_dir`` has no report yet, as one line (None if it has one to make): it does not exist, is not a
    run directory, or has no evaluation logged (nothing before a run's first evaluated chunk is logged)."""
    if not os.path.isdir(run_dir):
        return f"{run_dir} does not exist; pass the directory a run writes to (--out, default runs/<env>)"
    if not os.path.exists(os.path.join(run_dir, CONFIG)):
        return (f"{run_dir} is not a run directory (no config.json); pass the directory a run writes to "
                "(--out, default runs/<env>)")
    for name in (METRICS_CSV, EPISODES_CSV):
        path = os.path.join(run_dir, name)
        why = f"no {name}" if not os.path.exists(path) else None if read_csv(path) else f"{name} has no rows"
        if why:
            return (f"{run_dir} has no evaluation yet ({why}); train it past its first evaluation (one every "
                    f"--eval-every steps) first, e.g. python -m experiments.{_env_of(run_dir).lower()} "
                    f"--resume {run_dir}")
    return None


def write_report(run_dir: str) -> None:
    """table.md, curves.png and stability.png of one run directory, into it; nothing if ``missing`` says why
    not (a run stopped before its first evaluation has no report yet)."""
    if missing(run_dir):
        return
    ours, robosuite = collect([run_dir])
    with open(os.path.join(run_dir, TABLE_MD), "w") as f:
        f.write(table_markdown(ours, robosuite or None))
    plot_curves([run_dir], os.path.join(run_dir, CURVES_PNG))
    plot_stability(run_dir, os.path.join(run_dir, STABILITY_PNG))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dirs", nargs="+", help="run directories, each gets its own report")
    args = parser.parse_args(argv)
    for run_dir in args.run_dirs:
        why = missing(run_dir)
        if why:
            parser.exit(2, f"error: {why}\n")
    for run_dir in args.run_dirs:
        write_report(run_dir)
        print(open(os.path.join(run_dir, TABLE_MD)).read())


if __name__ == "__main__":
    main()
