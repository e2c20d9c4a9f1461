"""Tables and figures from a run directory's CSVs (regenerable: ``python -m experiments.report RUN_DIR...``).

- table.md: per env, per algorithm, the final performance (the mean return of each seed's last evaluation: all its
  episodes at the seed's largest evaluated step, never two evaluations merged), mean ± std over seeds, with the
  paper's number beside it; where ``experiments.evaluate`` wrote robosuite_eval.csv, the same policies' returns in
  robosuite itself; beside SAC, robosuite-benchmark's published SAC (``experiments.published``). Its text says
  how many seeds, steps, K and episodes stand behind our numbers.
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
from typing import NamedTuple

import numpy as np

from experiments import published as published_lib
from experiments.rundir import (CONFIG, CURVES_PNG, EPISODES_CSV, METRICS_CSV, ROBOSUITE_CSV, STABILITY_PNG,
                                TABLE_MD, read_config)

PAPER = {  # Table III of the paper: final returns
    "Lift": {"dspear": 305.44, "sac": 156.91, "td3": 164.87, "ddpg": 24.64},
    "Door": {"dspear": 210.37, "sac": 149.27, "td3": 164.40, "ddpg": 11.35},
}
STABILITY = ("lam", "cv", "critic_loss", "q_mean")
PUBLISHED_LABEL = "robosuite-benchmark SAC (Panda, OSC_POSE)"


class LastEvaluation(NamedTuple):
    step: int
    returns: tuple[float, ...]


def read_csv(path: str) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def last_evaluations(episode_rows: list[dict]) -> dict[str, dict[int, LastEvaluation]]:
    """algo -> seed -> that seed's last evaluation: every episode logged at its largest evaluated step."""
    by_run = defaultdict(lambda: defaultdict(list))
    for r in episode_rows:
        by_run[(r["algo"], int(r["seed"]))][int(r["step"])].append((int(r["episode"]), float(r["return"])))
    last: dict[str, dict[int, LastEvaluation]] = defaultdict(dict)
    for (algo, seed), by_step in by_run.items():
        step = max(by_step)
        last[algo][seed] = LastEvaluation(step, tuple(ret for _, ret in sorted(by_step[step])))
    return dict(last)


def final_scores(episode_rows: list[dict]) -> dict[str, dict[int, float]]:
    """algo -> seed -> final performance: the mean return of that seed's last evaluation."""
    return {algo: {seed: float(np.mean(ev.returns)) for seed, ev in by_seed.items()}
            for algo, by_seed in last_evaluations(episode_rows).items()}


def span(values, fmt: str = "{:,}") -> str:
    """The values as "a" where all are a, else as "a–b" (lowest–highest)."""
    low, high = min(values), max(values)
    return fmt.format(low) if low == high else f"{fmt.format(low)}–{fmt.format(high)}"


def evaluation_text(evaluations: dict[str, dict[int, LastEvaluation]]) -> str:
    """What the final returns of ``evaluations`` (algo -> seed -> last evaluation) are, e.g. "5 episodes at step
    20,000"; ranges where seeds differ."""
    last = [ev for by_seed in evaluations.values() for ev in by_seed.values()]
    steps = [ev.step for ev in last]
    return f"{span([len(ev.returns) for ev in last])} episodes at step{'s' * (len(set(steps)) > 1)} {span(steps)}"


def protocol_text(args: dict, evaluations: dict[str, dict[int, LastEvaluation]]) -> str:
    """Seeds, steps, K and episodes behind a run's final returns, from its config.json ``args`` and its last
    evaluations, e.g. "2 seeds × 20,000 steps, K=1 (envs per seed), last evaluation 5 episodes at step 20,000"."""
    steps = [ev.step for by_seed in evaluations.values() for ev in by_seed.values()]
    if not steps:
        return "no evaluation logged yet"
    seeds = span([len(by_seed) for by_seed in evaluations.values()], "{}")
    short = f" (of --steps {args['steps']:,})" if max(steps) < args["steps"] else ""
    return (f"{seeds} seed{'' if seeds == '1' else 's'} × {span(steps)} steps{short}, K={args['envs_per_seed']} (envs per seed), last "
            f"evaluation {evaluation_text(evaluations)}")


def mean_std_cell(values) -> str:
    values = np.asarray(list(values), np.float64)
    return f"{values.mean():.2f} ± {values.std():.2f}" if values.size else "–"


def published_cells(data: dict, env: str) -> list[str]:
    """robosuite-benchmark's SAC on ``env`` at most 250k steps and at its end, mean ± std over its seeds."""
    if env not in data["tasks"]:
        return ["–", "–"]
    s = published_lib.summary(data, env)
    return [f"{s[k]['mean']:.2f} ± {s[k]['std']:.2f}" for k in ("at_most_steps", "end")]


def published_text(data: dict, envs) -> str:
    """What the published columns are and where they come from: per env its seeds, steps and episodes."""
    parts = []
    for env in (e for e in envs if e in data["tasks"]):
        s = published_lib.summary(data, env)
        parts.append(f"{env}: {s['seeds']} seeds, each seed's evaluation ({span(s['episodes'], '{}')} episodes) "
                     f"at step {span(s['at_most_steps']['steps'])} and at its end, step {span(s['end']['steps'])}, "
                     f"from runs/{env}-Panda-OSC-POSE-SEED*/*/progress.csv")
    columns = data["columns"]
    return (f"{PUBLISHED_LABEL}: its controller is OSC_POSE, ours OSC_POSITION. The column \"{columns['return']}\" "
            f"in the last row at most {data['at_most_steps']:,} environment steps (\"{columns['step']}\") and in "
            f"the last row, mean ± std over seeds, of {data['repository']} at {data['commit'][:7]}: "
            + "; ".join(parts) + ".")


def table_markdown(results: dict[str, dict[str, dict[int, float]]],
                   robosuite: dict[str, dict[str, dict[int, float]]] | None = None,
                   protocols: dict[str, str] | None = None, published: dict | None = None) -> str:
    """Markdown table: one row per env, for each algorithm ours (mean ± std over seeds), the paper's, and
    robosuite's; where SAC is in it and ``published`` (``experiments.published.load()``) is given,
    robosuite-benchmark's SAC at 250k steps and at its end. ``protocols`` (env -> ``protocol_text``) says what
    stands behind ours."""
    algos = []
    for per_env in results.values():
        algos += [a for a in per_env if a not in algos]
    header = ["env"]
    for a in algos:
        header += [f"{a} (ours)", f"{a} (paper)"] + ([f"{a} (robosuite)"] if robosuite else [])
    published = published if "sac" in algos else None
    if published:
        header += [f"{PUBLISHED_LABEL}, {published['at_most_steps'] // 1000}k", f"{PUBLISHED_LABEL}, end"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for env, per_env in results.items():
        row = [env]
        for a in algos:
            row.append(mean_std_cell(per_env.get(a, {}).values()))
            paper = PAPER.get(env, {}).get(a)
            row.append(f"{paper:.2f}" if paper is not None else "–")
            if robosuite:
                row.append(mean_std_cell(robosuite.get(env, {}).get(a, {}).values()))
        if published:
            row += published_cells(published, env)
        lines.append("| " + " | ".join(row) + " |")
    ours = ("; ".join(f"{env}: {protocols[env]}" for env in results) if protocols
            else f"{span([len(s) for e in results.values() for s in e.values()], '{}')} seeds")
    lines += ["", "Final performance: the mean return of each seed's last evaluation (all its episodes at its largest "
              "evaluated step, never two evaluations merged), mean ± std over seeds. The paper's (Table III): 5 seeds "
              f"× 250,000 steps. Ours: {ours}."]
    if published:
        lines += ["", published_text(published, results)]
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


def protocols(run_dirs: list[str]) -> dict[str, str]:
    """env -> ``protocol_text`` of its run directories (the different ones joined where an env has several: a table
    run one algorithm a program states its protocol once)."""
    out = defaultdict(dict)  # env -> texts in order, each once
    for run_dir in run_dirs:
        args = read_config(run_dir)["args"]
        text = protocol_text(args, last_evaluations(read_csv(os.path.join(run_dir, EPISODES_CSV))))
        out[args["env"]][text] = None
    return {env: "; ".join(texts) for env, texts in out.items()}


def collect(run_dirs: list[str]):
    """(ours, robosuite): env -> algo -> seed -> final score, from each run directory's CSVs. Two directories holding
    one task's algorithm at one seed (say a whole table and one algorithm's program of it, on other physics) raise a
    one-line ValueError: one table row is never two runs' scores merged."""
    ours, robosuite, held = {}, {}, {}
    for run_dir in run_dirs:
        env = _env_of(run_dir)
        for algo, by_seed in final_scores(read_csv(os.path.join(run_dir, EPISODES_CSV))).items():
            for seed in by_seed:
                if (other := held.setdefault((env, algo, seed), run_dir)) != run_dir:
                    raise ValueError(f"{other} and {run_dir} both hold {env} {algo} seed {seed}; move one out of "
                                     "the results folder")
            ours.setdefault(env, {}).setdefault(algo, {}).update(by_seed)
        rs_path = os.path.join(run_dir, ROBOSUITE_CSV)
        if os.path.exists(rs_path):
            for algo, by_seed in final_scores(read_csv(rs_path)).items():
                robosuite.setdefault(env, {}).setdefault(algo, {}).update(by_seed)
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
        f.write(table_markdown(ours, robosuite or None, protocols([run_dir]), published_lib.load()))
    plot_curves([run_dir], os.path.join(run_dir, CURVES_PNG))
    plot_stability(run_dir, os.path.join(run_dir, STABILITY_PNG))


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m experiments.report",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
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
