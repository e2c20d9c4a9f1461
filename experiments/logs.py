"""Host-side logging between chunks: metrics.csv, eval_episodes.csv, TensorBoard, and the progress bar."""
from __future__ import annotations

import csv
import os
import threading

import numpy as np

from experiments.rundir import EPISODES_CSV, METRICS_CSV, TB_DIR, TIMING_CSV

EPISODE_FIELDS = ["step", "algo", "seed", "episode", "return"]
TIMING_FIELDS = ["step", "chunk_s", "seed_env_steps_per_s", "compile_s"]


def _keep_rows_up_to(path: str, step: int) -> None:
    """Drop rows logged after ``step`` (a resumed run re-logs what came after its checkpoint)."""
    if not os.path.exists(path):
        return
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
        fields = rows[0].keys() if rows else None
    with open(path, "w", newline="") as f:
        if fields is not None:
            w = csv.DictWriter(f, fieldnames=list(fields))
            w.writeheader()
            w.writerows(r for r in rows if int(r["step"]) <= step)


class RunLogger:
    """Appends one row per (chunk, algo, seed) to metrics.csv, one per evaluation episode to eval_episodes.csv and
    one per chunk to timing.csv.

    metrics.csv columns: step, algo, seed, eval_return (mean over the evaluation's episodes), train_return,
    train_diverged (training env steps of the chunk whose simulation diverged and restarted), one
    ``eval_<m>`` per environment metric (mean over episode steps, averaged over episodes), then every learner
    metric (averaged over the chunk's updates).
    """

    def __init__(self, out: str, truncate_after_step: int, timing_after_step: int | None = None):
        """A resumed run first drops the rows logged after its checkpoint: metrics and episodes after
        ``truncate_after_step``, timings after ``timing_after_step`` (default the same; the fused program's
        metrics lag its chunks by the evaluations in flight)."""
        self.metrics_path = os.path.join(out, METRICS_CSV)
        self.episodes_path = os.path.join(out, EPISODES_CSV)
        self.timing_path = os.path.join(out, TIMING_CSV)
        for path in (self.metrics_path, self.episodes_path):
            _keep_rows_up_to(path, truncate_after_step)
        _keep_rows_up_to(self.timing_path, truncate_after_step if timing_after_step is None else timing_after_step)
        from tensorboardX import SummaryWriter

        self.tb = SummaryWriter(os.path.join(out, TB_DIR))

    def write(self, algo: str, seed0: int, log) -> None:
        returns = np.asarray(log.eval_returns)  # [seeds, episodes]
        rows = []
        for i in range(returns.shape[0]):
            row = {"step": int(np.asarray(log.step)[i]), "algo": algo, "seed": seed0 + i,
                   "eval_return": float(returns[i].mean()), "train_return": float(np.asarray(log.train_return)[i]),
                   "train_diverged": float(np.asarray(log.train_diverged)[i])}
            row.update({f"eval_{k}": float(np.asarray(v)[i].mean()) for k, v in sorted(log.eval_metrics.items())})
            row.update({k: float(np.asarray(v)[i]) for k, v in sorted(log.metrics.items())})
            rows.append(row)
        self._append(self.metrics_path, list(rows[0]), rows)
        self._append(self.episodes_path, EPISODE_FIELDS,
                     [{"step": r["step"], "algo": algo, "seed": r["seed"], "episode": e, "return": float(returns[i, e])}
                      for i, r in enumerate(rows) for e in range(returns.shape[1])])
        step = rows[0]["step"]
        for key in rows[0]:
            values = np.array([r[key] for r in rows if key not in ("step", "algo", "seed")], np.float64)
            if values.size and np.isfinite(values).any():  # entropy is NaN for deterministic actors
                self.tb.add_scalar(f"{algo}/{key}", float(np.nanmean(values)), step)

    def write_timing(self, step: int, chunk_s: float, seed_env_steps: int, compile_s: float) -> None:
        """The chunk ending at ``step``: its wall-clock, the environment steps per second summed over every run in
        the program (seeds × algorithms, padding excluded), and the part of the wall-clock spent preparing programs
        (a launch's first chunk compiles or loads the chunk's program, the last one the drain's)."""
        self._append(self.timing_path, TIMING_FIELDS, [{"step": step, "chunk_s": round(chunk_s, 3),
                                                        "seed_env_steps_per_s": round(seed_env_steps / chunk_s, 1),
                                                        "compile_s": round(compile_s, 3)}])

    @staticmethod
    def _append(path, fields, rows):
        new = not os.path.exists(path) or os.path.getsize(path) == 0
        if not new:  # a run resumed from an older version keeps its file's columns
            with open(path, newline="") as f:
                fields = next(csv.reader(f))
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerows(rows)

    def close(self):
        self.tb.close()


class Progress:
    """A tqdm bar over environment steps per run: steps done of the total, steps/s and ETA (tqdm's, averaged over
    this launch, evaluations included), moved within each chunk by the runner's step reports; beside it the
    evaluation in progress and the latest evaluation return per algorithm. Safe to call from the thread that
    the fused program's reports arrive on."""

    def __init__(self, total: int, initial: int, enabled: bool, lines: bool = False):
        """``enabled``: the bar; ``lines``: instead, one plain line per chunk (for logs of batch jobs)."""
        from tqdm import tqdm

        self.bar = tqdm(total=total, initial=initial, unit="step", disable=not enabled, dynamic_ncols=True,
                        smoothing=0)
        self.lines, self.done, self.total = lines and not enabled, initial, total
        self.returns: dict[str, float] = {}
        self._lock = threading.Lock()

    def _show(self, step: int, note: str) -> None:
        if step > self.bar.n:  # a late report of an earlier step never moves the bar back
            self.bar.update(step - self.bar.n)
        self.bar.set_postfix_str(" ".join([note] * bool(note) + [f"{a} {r:.1f}" for a, r in self.returns.items()]))

    def advance(self, step: int, note: str = "") -> None:
        """Within a chunk: ``step`` steps per run done; ``note`` (say, the evaluation's episodes) beside the bar."""
        with self._lock:
            self._show(step, note)

    def chunk_done(self, step: int, seconds: float, eval_returns: dict[str, float], compile_seconds: float = 0.0
                   ) -> None:
        """A chunk ended at ``step`` after ``seconds`` (``compile_seconds`` of them preparing programs), completing
        these evaluations (algorithm -> mean return)."""
        with self._lock:
            steps, self.done = step - self.done, step
            self.returns.update(eval_returns)
            if self.lines:
                returns = " ".join(f"{a} {r:.1f}" for a, r in eval_returns.items()) or "still running"
                compiled = f" ({compile_seconds:.1f} s compiling)" if compile_seconds >= 0.05 else ""
                print(f"step {step:,}/{self.total:,}: {seconds:.1f} s{compiled}, "
                      f"{steps / max(seconds, 1e-9):.0f} steps/s per run; eval {returns}", flush=True)
            self._show(step, "")

    def close(self):
        self.bar.close()
