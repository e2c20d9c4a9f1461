"""Host-side logging between chunks: metrics.csv, eval_episodes.csv, TensorBoard, and the progress bar."""
from __future__ import annotations

import csv
import os
import threading
import time

import numpy as np
from tqdm import tqdm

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
        ``truncate_after_step``, timings after ``timing_after_step`` (default the same; the fused computation's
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
        """The chunk ending at ``step``: its wall-clock, the environment steps per second summed over every run
        (seeds × algorithms, padding excluded), and the part of the wall-clock spent preparing computations (a
        launch's first chunk compiles or loads the chunk's computation, the last one the drain's)."""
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


class Eta:
    """The time left, from the chunks measured so far: never from the first steps, whose rate holds start-up and
    compiling, and not a launch-long average that a warm-up without updates, or an evaluation the bar waits through,
    swings. A chunk's seconds, less the part spent compiling, enter an exponential average per step (weight
    ``weight`` for the newest); chunks that start before ``warmup`` (uniform-random steps, no updates: faster than
    the rest) count only until one that trains has been measured, and an estimate from them alone is a lower bound.
    Within a chunk the estimate counts down from the chunk's start, never below the chunks after it."""

    def __init__(self, total: int, start: int, warmup: int, weight: float = 0.3):
        self.total, self.boundary, self.warmup, self.weight = total, start, warmup, weight
        self.per_step: float | None = None  # seconds per step
        self.trained = False  # whether a measured chunk trained (began at or past the warm-up)
        self.chunk_steps = 0
        self.boundary_time = 0.0

    def chunk_done(self, step: int, seconds: float, compile_seconds: float, now: float) -> None:
        """The chunk ending at ``step`` took ``seconds`` (``compile_seconds`` of them compiling); ``now``: a
        monotonic clock's time."""
        steps, start = step - self.boundary, self.boundary
        self.boundary, self.boundary_time, self.chunk_steps = step, now, max(steps, 1)
        per_step = max(seconds - compile_seconds, 0.0) / max(steps, 1)
        trains = start >= self.warmup
        if self.per_step is None or (trains and not self.trained):
            self.per_step = per_step
        elif trains or not self.trained:
            self.per_step += self.weight * (per_step - self.per_step)
        self.trained = self.trained or trains

    def seconds_left(self, now: float) -> float | None:
        """Seconds until the last step (None before a chunk is measured)."""
        if self.per_step is None:
            return None
        left = self.total - self.boundary
        after_this = max(left - self.chunk_steps, 0) * self.per_step
        return max(left * self.per_step - (now - self.boundary_time), after_this)

    def steps_per_s(self) -> float | None:
        """The estimate's steps per second (None before a chunk is measured)."""
        return None if self.per_step is None else 1 / max(self.per_step, 1e-9)

    def text(self, now: float) -> str:
        """"ETA 1:02:05" ("ETA >= ..." while only warm-up chunks are measured); "" before any chunk is."""
        left = self.seconds_left(now)
        if left is None:
            return ""
        return f"ETA {'' if self.trained or self.boundary >= self.total else '>= '}{tqdm.format_interval(left)}"


class Progress:
    """A tqdm bar over environment steps per run: steps done of the total and the time elapsed, then the ETA
    (``Eta``), moved within each chunk by the runner's step reports; beside it the evaluation in progress and the
    latest evaluation return per algorithm. Until the first report it says the launch is preparing (building
    envs, compiling); its clock moves every second, reports or not. Safe to call from the thread that the fused
    computation's reports arrive on."""

    def __init__(self, total: int, initial: int, enabled: bool, lines: bool = False, warmup: int = 0):
        """``enabled``: the bar; ``lines``: instead, one plain line per chunk (for logs of batch jobs);
        ``warmup``: the run's uniform-random steps (the ETA's)."""
        self.bar = tqdm(total=total, initial=initial, unit="step", disable=not enabled, dynamic_ncols=True,
                        bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]")
        self.lines, self.done, self.total = lines and not enabled, initial, total
        self.returns: dict[str, float] = {}
        self.eta = Eta(total, initial, warmup)
        self.note, self.reported = "", False
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._ticker = threading.Thread(target=self._tick, name="progress-ticker", daemon=True)
        if enabled:
            self._show(initial, "")
            self._ticker.start()

    def _tick(self) -> None:
        """Every second: the bar again, so its clocks move while nothing reports (compiling, a long step)."""
        while not self._closed.wait(1.0):
            with self._lock:
                self._show(self.bar.n, self.note)

    def _show(self, step: int, note: str) -> None:
        if step > self.bar.n:  # a late report of an earlier step never moves the bar back
            self.bar.update(step - self.bar.n)
        self.note = note
        rate = self.eta.steps_per_s()
        first = ("preparing (building envs, compiling)" if not self.reported else "ETA after the first chunk"
                 if rate is None else f"{rate:.3g} steps/s, {self.eta.text(time.monotonic())}")
        self.bar.set_postfix_str(" ".join([first] * bool(first) + [note] * bool(note)
                                          + [f"{a} {r:.1f}" for a, r in self.returns.items()]))

    def advance(self, step: int, note: str = "") -> None:
        """Within a chunk: ``step`` steps per run done; ``note`` (say, the evaluation's episodes) beside the bar."""
        with self._lock:
            self.reported = True
            self._show(step, note)

    def chunk_done(self, step: int, seconds: float, eval_returns: dict[str, float], compile_seconds: float = 0.0
                   ) -> None:
        """A chunk ended at ``step`` after ``seconds`` (``compile_seconds`` of them preparing computations), completing
        these evaluations (algorithm -> mean return)."""
        with self._lock:
            steps, self.done = step - self.done, step
            self.returns.update(eval_returns)
            self.reported = True
            self.eta.chunk_done(step, seconds, compile_seconds, time.monotonic())
            if self.lines:
                returns = " ".join(f"{a} {r:.1f}" for a, r in eval_returns.items()) or "still running"
                compiled = f" ({compile_seconds:.1f} s compiling)" if compile_seconds >= 0.05 else ""
                eta = self.eta.text(time.monotonic())
                print(f"step {step:,}/{self.total:,}: {seconds:.1f} s{compiled}, "
                      f"{steps / max(seconds, 1e-9):.0f} steps/s per run; eval {returns}"
                      f"{'; ' + eta if eta and step < self.total else ''}", flush=True)
            self._show(step, "")

    def close(self):
        self._closed.set()
        if self._ticker.is_alive():
            self._ticker.join()
        self.bar.close()
