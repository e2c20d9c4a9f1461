"""The paper's results from committed CSVs: one command regenerates every table and figure of a results folder.

    python -m experiments.paper [experiments/results]

A results folder holds run directories (the CLI's outputs; checkpoints need not be committed):

- ``table/<env>/``: D-SPEAR and the baselines (``python -m experiments.sweep --out RESULTS/table``);
- ``ablation/<env>/``: the ablations (``... --algos dspear,no-dual-stream,... --out RESULTS/ablation``);
- ``envs_per_seed/<name>/``: the same algorithm and budget at different ``--envs-per-seed`` K.

Written: ``table.md`` (ours beside the paper's Table III, the robosuite-evaluation column where
``experiments.evaluate`` ran, robosuite-benchmark's published SAC, and a bootstrap 95% interval of each
D-SPEAR − baseline difference over seeds; the K comparison's returns at 25,000 and 50,000 steps with bootstrap
intervals of their means), ``curves.png``, ``ablation.png``, ``envs_per_seed.png`` (95% bootstrap bands), each run's
own report, and the block between the GENERATED markers of ``README.md`` (the hand-written reading around it is kept),
which ends with robosuite-benchmark's SAC returns seed by seed (``experiments.published``'s JSON); it names on
stderr every file it wrote over.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from experiments import published, report, rundir

BEGIN, END = "<!-- BEGIN GENERATED (python -m experiments.paper) -->", "<!-- END GENERATED -->"
README_SKELETON = f"""# Results

{BEGIN}
{END}

## Reading

(Where we agree with the paper, where we do not, and why: controller, implementation, seeds.)
"""


def _resampled_means(x: np.ndarray, rng: np.random.Generator, resamples: int) -> np.ndarray:
    return x[rng.integers(0, x.size, (resamples, x.size))].mean(axis=1)


def bootstrap_difference(a, b, resamples: int = 10_000, level: float = 0.95, seed: int = 0):
    """(mean(a) − mean(b), low, high): percentile bootstrap interval, seeds resampled within each group."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.size < 2 or b.size < 2:
        raise ValueError(f"a bootstrap interval needs at least 2 seeds per group, got {a.size} and {b.size}")
    rng = np.random.default_rng(seed)
    differences = _resampled_means(a, rng, resamples) - _resampled_means(b, rng, resamples)
    low, high = np.quantile(differences, [(1 - level) / 2, (1 + level) / 2])
    return float(a.mean() - b.mean()), float(low), float(high)


def bootstrap_mean(a, resamples: int = 10_000, level: float = 0.95, seed: int = 0):
    """(mean(a), low, high): percentile bootstrap interval of the mean over seeds."""
    a = np.asarray(a, np.float64)
    if a.size < 2:
        raise ValueError(f"a bootstrap interval needs at least 2 seeds, got {a.size}")
    low, high = np.quantile(_resampled_means(a, np.random.default_rng(seed), resamples),
                            [(1 - level) / 2, (1 + level) / 2])
    return float(a.mean()), float(low), float(high)


def interval_cell(values) -> str:
    """"mean ± std [95% bootstrap interval of the mean]" over seeds; the interval only from 2 seeds on."""
    values = list(values)
    cell = report.mean_std_cell(values)
    if len(values) < 2:
        return cell
    _, low, high = bootstrap_mean(values)
    return f"{cell} [{low:.2f}, {high:.2f}]"


def run_dirs(folder: str) -> list[str]:
    """Run directories (those with config.json) directly under ``folder``, sorted; [] if it does not exist."""
    if not os.path.isdir(folder):
        return []
    return sorted(os.path.join(folder, d) for d in os.listdir(folder)
                  if os.path.exists(os.path.join(folder, d, rundir.CONFIG)))


def config(run_dir: str) -> dict:
    return rundir.read_config(run_dir)


def protocol_lines(dirs: list[str]) -> list[str]:
    """One line per run directory: what made it (task, algorithms, seeds, steps and how far it ran, K, backend, the
    device's kind)."""
    lines = []
    for d in dirs:
        c = config(d)
        a = c["args"]
        episodes = os.path.join(d, rundir.EPISODES_CSV)
        reached = max((int(r["step"]) for r in report.read_csv(episodes)), default=0) if os.path.exists(episodes) else 0
        partial = f" (stopped at {reached:,}: partial)" if reached < a["steps"] else ""
        lines.append(f"- `{os.path.relpath(d, os.path.dirname(os.path.dirname(d)))}`: {a['env']}, {a['algo']}, "
                     f"{a['seeds']} seeds × {a['steps']:,} steps{partial}, K={a['envs_per_seed']}, "
                     f"backend {c['backend']}, {c.get('device_kind', c['device'])}, jax {c['jax']}")
    return lines


def differences_markdown(scores: dict[str, dict[str, dict[int, float]]], reference: str = "dspear") -> list[str]:
    """Bullets: per env, the reference algorithm minus each other one, with its bootstrap interval."""
    lines = []
    for env, per_algo in scores.items():
        if reference not in per_algo:
            continue
        for algo, by_seed in per_algo.items():
            if algo == reference or min(len(by_seed), len(per_algo[reference])) < 2:
                continue
            diff, low, high = bootstrap_difference(list(per_algo[reference].values()), list(by_seed.values()))
            verdict = "above" if low > 0 else "below" if high < 0 else "not separated from"
            lines.append(f"- {env}: {reference} − {algo} = {diff:+.2f}, 95% bootstrap interval [{low:+.2f}, "
                         f"{high:+.2f}] ({reference} {verdict} {algo} at this number of seeds)")
    return lines


def published_section(data: dict) -> list[str]:
    """robosuite-benchmark's SAC seed by seed, with the file each number comes from, and mean ± std per task."""
    episodes = report.span(sorted({n for task in data["tasks"] for n in published.summary(data, task)["episodes"]}),
                           "{}")
    lines = ["", f"## {report.PUBLISHED_LABEL}", "",
             f"Read from the committed progress.csv files of {data['repository']} at {data['commit']} by "
             "`python -m experiments.published CHECKOUT experiments/results/robosuite_benchmark_sac.json` (nothing "
             f"read off a plot). Return: \"{data['columns']['return']}\", the mean over the epoch's {episodes} "
             f"deterministic evaluation episodes (\"{data['columns']['episodes']}\"); step: "
             f"\"{data['columns']['step']}\" (rlkit evaluates at the start of an epoch, so a row's policy was "
             "trained on the previous row's steps). Controller OSC_POSE (ours: OSC_POSITION), Panda.", "",
             f"| task | seed | return, last row at most {data['at_most_steps']:,} steps (step) | "
             "return, last row (step) | progress.csv |", "|---|---|---|---|---|"]
    for task, seeds in data["tasks"].items():
        for seed, r in seeds.items():
            early, end = r["at_most_steps"], r["end"]
            lines.append(f"| {task} | {seed} | {early['return']:.2f} ({early['step']:,}) | {end['return']:.2f} "
                         f"({end['step']:,}) | `{r['path']}` |")
        s = published.summary(data, task)
        lines.append(f"| {task} | mean ± std over {s['seeds']} | {s['at_most_steps']['mean']:.2f} ± "
                     f"{s['at_most_steps']['std']:.2f} | {s['end']['mean']:.2f} ± {s['end']['std']:.2f} | |")
    return lines


K_STEPS = (25_000, 50_000)  # the K comparison's steps besides each run's last evaluation


def scores_at(episode_rows: list[dict], step: int) -> dict[str, dict[int, float]]:
    """algo -> seed -> mean return of that seed's evaluation at ``step`` (seeds without one are left out)."""
    by_run = {}
    for r in episode_rows:
        if int(r["step"]) == step:
            by_run.setdefault(r["algo"], {}).setdefault(int(r["seed"]), []).append(float(r["return"]))
    return {algo: {seed: float(np.mean(v)) for seed, v in seeds.items()} for algo, seeds in by_run.items()}


def mean_over_evaluations(episode_rows: list[dict], algo: str) -> dict[int, float]:
    """seed -> the mean over its evaluations of each evaluation's mean return (the curve's average height: less
    at the mercy of one evaluation than the final return)."""
    per_seed: dict[int, list[float]] = {}
    for step in sorted({int(r["step"]) for r in episode_rows if r["algo"] == algo}):
        for seed, score in scores_at(episode_rows, step).get(algo, {}).items():
            per_seed.setdefault(seed, []).append(score)
    return {seed: float(np.mean(scores)) for seed, scores in per_seed.items()}


def wall_clock_text(run_dir: str) -> str:
    """The run's training wall-clock (timing.csv's chunks, compilation included), or why there is none."""
    path = os.path.join(run_dir, rundir.TIMING_CSV)
    if not os.path.exists(path):
        return "not recorded"
    return f"{sum(float(r['chunk_s']) for r in report.read_csv(path)) / 60:.1f} min"


def _difference_line(name: str, a: dict[int, float], b: dict[int, float]) -> str | None:
    if min(len(a), len(b)) < 2:
        return None
    diff, low, high = bootstrap_difference(list(a.values()), list(b.values()))
    return f"- {name}: {diff:+.2f}, 95% bootstrap interval [{low:+.2f}, {high:+.2f}] ({len(a)} and {len(b)} seeds)"


# Flags that do not make a run another experiment: its seeds, where it was written, how it was launched.
NOT_THE_EXPERIMENT = ("seed", "seeds", "out", "resume", "overwrite", "progress", "time_budget", "drain_on_stop",
                      "checkpoint_every", "devices", "distributed", "dry_run", "lower", "workers")


def studies(dirs: list[str]) -> list[list[str]]:
    """Run directories grouped into experiments: runs whose flags and recorded physics differ only in their seeds
    (and how they were launched) are one experiment over the union of their seeds, e.g. seeds 0–2 and seeds 3–4 run
    apart. Runs of one experiment that share a seed raise a one-line ValueError."""
    groups: dict[tuple, list[str]] = {}
    seeds: dict[tuple, dict[int, str]] = {}  # experiment -> seed -> the run holding it
    for d in dirs:
        c = config(d)
        a = c["args"]
        # the physics a run recorded, not its --physics flag: the same flag simulates otherwise when defaults change
        key = (c.get("backend", "?"), str(sorted((c.get("physics") or {}).items())),
               tuple(sorted((k, str(v)) for k, v in a.items() if k not in NOT_THE_EXPERIMENT)))
        groups.setdefault(key, []).append(d)
        held = seeds.setdefault(key, {})
        for seed in range(a.get("seed", 0), a.get("seed", 0) + a["seeds"]):
            if seed in held:
                raise ValueError(f"{held[seed]} and {d} are runs of one experiment that both hold seed {seed}; "
                                 "move one out of the results folder")
            held[seed] = d
    return list(groups.values())


def _rows(group: list[str], name: str) -> list[dict]:
    return [r for d in group for r in report.read_csv(os.path.join(d, name))]


def envs_per_seed_section(dirs: list[str], out_png: str) -> list[str]:
    """Each experiment's returns at K_STEPS and at its last evaluation (an experiment: ``studies``' runs of one
    program over their seeds together); each algorithm's larger K minus its smallest K on the same backend, and
    D-SPEAR minus each other algorithm at the same K and backend, at each of those steps (bootstrap intervals over
    seeds); the curves."""
    if not dirs:
        return []
    labelled, rows, at = [], [], {}  # at: (algo, K, backend) -> {"final" | step: algo's scores}
    last_step, episodes_of = {}, {}  # (algo, K, backend) -> its last evaluated step; its episodes
    for group in studies(dirs):
        c = config(group[0])
        k, backend = int(c["args"]["envs_per_seed"]), c.get("backend", "?")
        episodes = _rows(group, rundir.EPISODES_CSV)
        last, finals = report.last_evaluations(episodes), report.final_scores(episodes)
        for algo in finals:
            if (algo, k, backend) in at:
                raise ValueError(f"{group[0]} is another experiment of {algo} at K={k} on {backend} (its flags or "
                                 "physics differ); keep one of them in the results folder")
            label = f"{algo}, K={k} ({backend})"
            labelled.append((label, finals[algo], group, algo))
            scores = {"final": finals[algo], **{s: scores_at(episodes, s).get(algo, {}) for s in K_STEPS}}
            at[(algo, k, backend)] = scores
            last_step[(algo, k, backend)] = max(ev.step for ev in last[algo].values())
            episodes_of[(algo, k, backend)] = episodes
            rows.append(f"| {label} | " + " | ".join(interval_cell(scores[s].values()) if scores[s] else "–"
                                                      for s in K_STEPS) +
                        f" | {interval_cell(finals[algo].values())} | "
                        f"{report.mean_std_cell(mean_over_evaluations(episodes, algo).values())} | "
                        f"{report.evaluation_text({algo: last[algo]})} | {len(finals[algo])} | "
                        f"{' + '.join(wall_clock_text(d) for d in group)} |")
    heads = " | ".join(f"return at {s:,}" for s in K_STEPS)
    lines = ["", "### What K (environments per seed) changes", "",
             "Returns: mean ± std over seeds [95% bootstrap interval of the mean]; the figure's bands are those "
             "intervals at each evaluation.", "",
             f"| run | {heads} | final return (each seed's last evaluation) | mean over its evaluations | "
             "last evaluation | seeds | training wall-clock |", "|---" * (6 + len(K_STEPS)) + "|", *rows]
    def compared(when, a, b):
        """(name, a's scores, b's scores) at ``when``; "final" is each side's last evaluation where both ended
        at the same step, else both at the shorter run's last step (a run still under way is not its end)."""
        if when != "final":
            return f"{when:,} steps", at[a][when], at[b][when]
        if last_step[a] == last_step[b]:
            return "last evaluation", at[a]["final"], at[b]["final"]
        step = min(last_step[a], last_step[b])
        return (f"{step:,} steps (the shorter run's last evaluation)", scores_at(episodes_of[a], step).get(a[0], {}),
                scores_at(episodes_of[b], step).get(b[0], {}))

    def repeats_a_step(when, a, b):
        """Whether ``when`` is "final" and both sides ended at one of K_STEPS, which has its own line."""
        return when == "final" and last_step[a] == last_step[b] in K_STEPS

    differences = []
    for when in (*K_STEPS, "final"):
        for (algo, k, backend) in at:
            smallest = min(kk for a, kk, b in at if a == algo and b == backend)
            if k != smallest and not repeats_a_step(when, (algo, k, backend), (algo, smallest, backend)):
                name, a, b = compared(when, (algo, k, backend), (algo, smallest, backend))
                differences.append(_difference_line(f"{algo} K={k} − K={smallest} ({backend}), at {name}", a, b))
            if (algo != "dspear" and ("dspear", k, backend) in at
                    and not repeats_a_step(when, ("dspear", k, backend), (algo, k, backend))):
                name, a, b = compared(when, ("dspear", k, backend), (algo, k, backend))
                differences.append(_difference_line(f"dspear − {algo} at K={k} ({backend}), at {name}", a, b))
    differences = [line for line in differences if line]
    if differences:
        lines += ["", "Differences over seeds (a step's row only where both sides have that evaluation):", "",
                  *differences]
    _plot_labelled(labelled, out_png)
    lines += ["", f"![K comparison]({os.path.basename(out_png)})"]
    return lines


def bootstrap_curve(metric_rows: list[dict], algo: str):
    """``algo``'s evaluation return over steps: (steps, mean over seeds, low, high), the 95% bootstrap interval of
    the mean at each step (NaN where fewer than 2 seeds evaluated it; a seed's NaN, no evaluation, is left out)."""
    per_step: dict[int, list[float]] = {}
    for r in metric_rows:
        if r["algo"] == algo and not np.isnan(value := float(r["eval_return"])):
            per_step.setdefault(int(r["step"]), []).append(value)
    steps = sorted(per_step)
    stats = [bootstrap_mean(per_step[s]) if len(per_step[s]) >= 2 else (np.mean(per_step[s]), np.nan, np.nan)
             for s in steps]
    return (np.array(steps), *(np.array(column, np.float64) for column in zip(*stats)))


def _plot_labelled(labelled, path: str) -> None:
    """Each experiment's ``bootstrap_curve``: the mean line, banded by its intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for label, _, group, algo in labelled:
        steps, means, lows, highs = bootstrap_curve(_rows(group, rundir.METRICS_CSV), algo)
        (line,) = ax.plot(steps, means, label=label)
        ax.fill_between(steps, lows, highs, alpha=0.2, color=line.get_color())  # NaN: no band there
    ax.set(title="Evaluation return by envs per seed (95% bootstrap bands)", xlabel="environment steps",
           ylabel="episode return")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def generate(results: str) -> tuple[str, list[str]]:
    """Regenerate every report of ``results``; returns (the generated Markdown block, the files it wrote over,
    relative to ``results``)."""
    table, ablation = run_dirs(os.path.join(results, "table")), run_dirs(os.path.join(results, "ablation"))
    k_dirs = run_dirs(os.path.join(results, "envs_per_seed"))
    if not (table or ablation or k_dirs):
        raise FileNotFoundError(f"{results}: no run directories under table/, ablation/ or envs_per_seed/")
    for d in table + ablation + k_dirs:
        report.write_report(d)
    written = [f"{os.path.relpath(d, results)}/ (its report)" for d in table + ablation + k_dirs]
    lines = []
    if table:
        ours, robosuite = report.collect(table)
        lines += ["## Final performance", "", report.table_markdown(ours, robosuite or None, report.protocols(table),
                                                                   published.load()).rstrip()]
        differences = differences_markdown(ours)
        if differences:  # a table of D-SPEAR alone (one algorithm's program so far) has no baseline to subtract
            lines += ["", "D-SPEAR against each baseline, over seeds:", ""] + differences
        report.plot_curves(table, os.path.join(results, "curves.png"))
        written.append("curves.png")
        lines += ["", "![curves](curves.png)", "", "Made by:"] + protocol_lines(table)
    if ablation:
        ours, robosuite = report.collect(ablation)
        lines += ["", "## Ablations", "", report.table_markdown(ours, robosuite or None,
                                                                report.protocols(ablation)).rstrip(), ""]
        lines += differences_markdown(ours)
        report.plot_curves(ablation, os.path.join(results, "ablation.png"), title="Ablations")
        written.append("ablation.png")
        lines += ["", "![ablations](ablation.png)", "", "Made by:"] + protocol_lines(ablation)
    if k_dirs:
        lines += envs_per_seed_section(k_dirs, os.path.join(results, "envs_per_seed.png"))
        written.append("envs_per_seed.png")
        lines += ["", "Made by:"] + protocol_lines(k_dirs)
    lines += published_section(published.load())
    block = "\n".join(lines) + "\n"
    if table or ablation:
        with open(os.path.join(results, "table.md"), "w") as f:
            f.write(block)
        written.append("table.md")
    write_readme_block(os.path.join(results, "README.md"), block)
    return block, written + ["README.md (between its GENERATED markers)"]


def write_readme_block(path: str, block: str) -> None:
    """Replace what lies between the GENERATED markers of ``path`` (a skeleton if the file does not exist)."""
    text = open(path).read() if os.path.exists(path) else README_SKELETON
    if BEGIN not in text or END not in text:
        raise ValueError(f"{path}: the markers {BEGIN!r} and {END!r} are missing; add them where the generated "
                         "tables should go")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    with open(path, "w") as f:
        f.write(f"{head}{BEGIN}\n{block}{END}{tail}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.paper",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", nargs="?", default=os.path.join("experiments", "results"))
    args = parser.parse_args(argv)
    try:
        block, written = generate(args.results)
        print(block)
        print(f"rewrote in {args.results}: {', '.join(written)}", file=sys.stderr)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
