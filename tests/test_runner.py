"""The training API without the CLI: both runners behind one interface, resume, time budget, callbacks."""
import dataclasses

import numpy as np
import pytest

from dspear_jax import algorithms, host_loop, loop, runner, train
from tests.pendulum_env import PendulumEnv

TC = train.TrainConfig(total_steps=600, warmup_steps=200, envs_per_seed=2, eval_every=200, eval_episodes=2)


def configs(*names):
    out = {}
    for name in names:
        c = algorithms.get(name)
        out[name] = dataclasses.replace(c, hidden=(16, 16), replay=dataclasses.replace(c.replay, batch_size=16))
    return out


@pytest.mark.parametrize("kind", ["fused", pytest.param("host", marks=pytest.mark.slow)])  # host: test_host_workers
def test_train_from_python_logs_every_chunk_of_every_label(kind):
    heard, reports = [], []
    runs = (runner.FusedRunner(configs("dspear", "td3"), TC, PendulumEnv(), seeds=[3, 4]) if kind == "fused"
            else runner.HostSteppedRunner(configs("dspear", "td3"), TC, PendulumEnv, seeds=[3, 4]))
    result = loop.train(runs, log_fn=lambda label, log: heard.append((label, int(np.asarray(log.step)[0]))),
                          progress_fn=reports.append)
    assert result.steps_done == 600 and result.chunks_done == 3
    for label in ("dspear", "td3"):
        assert [int(np.asarray(log.step)[0]) for log in result.logs[label]] == [200, 400, 600]
        assert np.asarray(result.logs[label][-1].eval_returns).shape == (2, 2)  # seeds x episodes
    assert sorted(heard) == sorted((label, s) for label in ("dspear", "td3") for s in (200, 400, 600))
    assert [r.step for r in reports] == [200, 400, 600] and all(r.seed_env_steps == 200 * 4 for r in reports)


@pytest.mark.slow  # the CLI's budget-and-resume test (test_train) runs this path fast
def test_time_budget_then_resume_equals_one_call(tmp_path):
    whole = loop.train(runner.FusedRunner(configs("sac"), TC, PendulumEnv(), seeds=[0, 1]))
    ckpt = str(tmp_path / "ckpt")
    first = loop.train(runner.FusedRunner(configs("sac"), TC, PendulumEnv(), seeds=[0, 1]), checkpoint_dir=ckpt,
                         time_budget_s=1e-9)  # the first chunk always runs, the budget stops before the second
    assert first.chunks_done == 1 and loop.resume_state(ckpt, TC.n_chunks).chunks_done == 1
    rest = loop.train(runner.FusedRunner(configs("sac"), TC, PendulumEnv(), seeds=[0, 1],
                                         n_runs=loop.resume_state(ckpt, TC.n_chunks).runs),
                      checkpoint_dir=ckpt, resume=True)
    resumed = first.logs["sac"] + rest.logs["sac"]
    assert len(resumed) == len(whole.logs["sac"]) == 3
    for a, b in zip(resumed, whole.logs["sac"]):
        np.testing.assert_array_equal(np.asarray(a.eval_returns), np.asarray(b.eval_returns))
        np.testing.assert_array_equal(np.asarray(a.metrics["critic_loss"]), np.asarray(b.metrics["critic_loss"]))


@pytest.fixture
def cache_hits():
    """Persistent-cache hits of the compiles inside ``count()`` (every compile is cached: no minimum time)."""
    import jax

    hits, counting = [], []

    def listener(event, **kwargs):
        if counting and event == "/jax/compilation_cache/cache_hits":
            hits.append(1)

    saved = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.monitoring.register_event_listener(listener)

    def count(fn):
        hits.clear()
        counting.append(1)
        try:
            jax.block_until_ready(fn())
        finally:
            counting.clear()
        return len(hits)

    yield count
    jax.monitoring.unregister_event_listener(listener)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", saved)


@pytest.mark.parametrize("step_reports", [False, pytest.param(True, marks=pytest.mark.slow)])  # True: 2 compiles
def test_a_chunk_without_step_reports_is_kept_by_the_compilation_cache(cache_hits, step_reports, monkeypatch):
    """Regression: every fused chunk computation long enough to report held the step reports' host callback, and
    JAX's persistent cache never keeps a computation with one, so each process (a resumed run, a results program
    after its smoke) compiled its chunk afresh: on a GPU, minutes of MJX compile per call. Without step reports a second
    runner of the same flags, as a resumed process builds, finds its chunk in the cache; with them it cannot."""
    monkeypatch.setitem(runner.MIN_ITERATIONS_PER_REPORT, "cpu", 10)  # 100-iteration chunks: a report every 10

    def chunk_of_a_new_runner():
        fused = runner.FusedRunner(configs("sac"), TC, PendulumEnv(), seeds=[0], step_reports=step_reports)
        runs = fused.init()
        return lambda: fused.chunk(runs, 0)

    cache_hits(chunk_of_a_new_runner())  # compiled (or found from an earlier run)
    assert cache_hits(chunk_of_a_new_runner()) == (0 if step_reports else 1)


def test_a_step_fn_needs_a_runner_with_step_reports():
    fused = runner.FusedRunner(configs("sac"), TC, PendulumEnv(), seeds=[0], step_reports=False)
    with pytest.raises(ValueError, match="step_reports=True"):
        loop.train(fused, step_fn=print)


def test_resume_without_a_checkpoint_says_so(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        loop.train(runner.FusedRunner(configs("sac"), TC, PendulumEnv(), seeds=[0]),
                     checkpoint_dir=str(tmp_path / "none"), resume=True)


def test_a_checkpoints_resume_state_reads_back_and_older_host_dicts_still_read():
    """What ``train`` saves beside the runs reads back as it was; a host dict of an older version (no run count,
    chunks_logged saved only once the evaluations in flight were finished) gives what that version's loop logged."""
    within = loop.ResumeState(chunks_done=2, total_chunks=5, runs=4, chunks_logged=1, chunk_steps=48)
    assert loop.ResumeState.from_host(within.to_host(), 5) == within
    at_end = loop.ResumeState(chunks_done=2, total_chunks=5, runs=4, chunks_logged=1)
    assert "chunk_steps" not in at_end.to_host()  # a checkpoint at a chunk's end says nothing of the next chunk
    older = loop.ResumeState.from_host({"chunks_done": 3}, total_chunks=5)
    assert (older.runs, older.chunks_logged, older.chunk_steps, older.finished) == (None, None, None, False)
    assert older.logged(lag=2) == 1 and older.logged(lag=5) == 0  # its evaluations in flight were not logged
    finished = loop.ResumeState.from_host({"chunks_done": 5, "runs": 2}, total_chunks=5)
    assert finished.finished and finished.logged(lag=2) == 5  # the last chunk finished its evaluations
    assert not loop.ResumeState.from_host({"chunks_done": 5}, total_chunks=8).finished  # extended since


def test_a_sweep_labels_each_value_and_bad_runners_are_refused():
    runs = runner.FusedRunner(configs("sac"), TC, PendulumEnv(), seeds=[0, 1],
                              sweep=runner.Sweep("lambda_min", (0.25, 0.75)))
    assert runs.labels == {"sac[lambda_min=0.25]": ("sac", 0), "sac[lambda_min=0.75]": ("sac", 2)}
    assert runs.n_runs == 4 and runs.plan(lower=False)["env_batch"]["training"] == 4 * TC.envs_per_seed
    with pytest.raises(ValueError, match="one of"):
        runner.Sweep("no_such_field", (1.0,))
    with pytest.raises(ValueError, match="at least one"):
        runner.FusedRunner({}, TC, PendulumEnv(), seeds=[0])


class TickingClock:
    """host_loop's ``time``: each reading is a second after the last, so every iteration is due a report."""

    def __init__(self):
        self.now = 0.0

    def monotonic(self):
        self.now += 1.0
        return self.now


@pytest.mark.parametrize("kind", ["fused", "host"])
def test_step_reports_arrive_within_every_chunk(kind, monkeypatch):
    """The progress bar's hook: several reports inside each chunk (the fused computation's from a callback inside its
    scan), steps never going back; the host path also reports each evaluation episode."""
    monkeypatch.setattr(host_loop, "time", TickingClock())
    monkeypatch.setitem(runner.MIN_ITERATIONS_PER_REPORT, "cpu", 10)  # 100-iteration chunks: a report every 10
    reports, heard_by_chunk = [], []
    runs = (runner.FusedRunner(configs("sac"), TC, PendulumEnv(), seeds=[0, 1]) if kind == "fused"
            else runner.HostSteppedRunner(configs("sac"), TC, PendulumEnv, seeds=[0, 1]))
    loop.train(runs, step_fn=reports.append, progress_fn=lambda report: heard_by_chunk.append(len(reports)))
    assert len(heard_by_chunk) == 3 and all(n > 1 for n in np.diff([0] + heard_by_chunk))
    steps = [r.step for r in reports]
    assert steps == sorted(steps) and 0 < steps[0] and steps[-1] <= 600 and all(r.total_steps == 600 for r in reports)
    evaluating = [(r.episodes_done, r.episodes) for r in reports if r.episodes]
    assert evaluating == ([] if kind == "fused" else [(e, 4) for _ in range(3) for e in (1, 2, 3, 4)])


def test_a_sweeps_values_are_what_the_state_says_it_ran_with():
    """Regression: the replay's numbers lived twice, in the state's static config and in its arrays, so after a
    sweep over λ_min the state's ``config.lambda_min`` said 0.5 for runs that sampled with 0.25 and 0.75."""
    import jax
    import jax.numpy as jnp

    from dspear_jax import replay

    sweep = runner.Sweep("lambda_min", (0.25, 0.75))
    fixed = {"dspear": dataclasses.replace(configs("dspear")["dspear"], replay=dataclasses.replace(
        configs("dspear")["dspear"].replay, anchor="fixed"))}  # λ = λ_min: the sampler shows the value it used
    fused = runner.FusedRunner(fixed, TC, PendulumEnv(), seeds=[0, 1], sweep=sweep)
    buffer = fused.init()["dspear"].buffer
    np.testing.assert_array_equal(buffer.params.lambda_min, [0.25, 0.25, 0.75, 0.75])
    assert not hasattr(buffer.config, "lambda_min") and not hasattr(buffer.config, "alpha_critic")
    example = jax.tree.map(lambda x: x[0, :32], buffer.data)
    lam = jax.vmap(lambda b, k: replay.sample(replay.add(b, example), k).lam)(buffer, jax.random.split(
        jax.random.PRNGKey(0), 4))
    np.testing.assert_allclose(lam, [0.25, 0.25, 0.75, 0.75])
    assert set(jnp.unique(lam).tolist()) == {0.25, 0.75}


def test_act_ahead_host_path_trains():
    """The --act-ahead host path, small (the CLI's kill-and-resume of it is slow): acting with the learner one update
    old, every chunk is logged with finite losses and the priorities move the anchor ratio."""
    stepped = runner.HostSteppedRunner(configs("dspear"), TC, PendulumEnv, seeds=[0], act_ahead=True, workers=0)
    logs = loop.train(stepped).logs["dspear"]
    assert [int(np.asarray(log.step)[0]) for log in logs] == [200, 400, 600]
    assert all(np.isfinite(np.asarray(log.metrics["critic_loss"])).all() for log in logs)
    assert float(np.asarray(logs[-1].metrics["lam"])[0]) < 1.0


@pytest.mark.parametrize("act_ahead, stop_at", [(True, 150), (False, 102)])  # act_ahead off: the CLI tests
def test_a_host_run_stopped_within_a_chunk_resumes_exactly(tmp_path, act_ahead, stop_at):
    """``stop`` turning true at a safe point within a host-stepped chunk: the run stops there, checkpointed with the
    chunk's progress (the pending action of --act-ahead included) and the envs' states, and the resumed run logs
    what one uninterrupted call logs. Polls: 1 before each chunk, 1 per iteration but the last (100 a chunk),
    1 before and 1 after each evaluation episode; so poll 150 stops the second chunk's training after 44
    iterations, poll 102 the first chunk's evaluation after its first episode (played again whole on resume)."""
    import itertools

    from dspear_jax import checkpoint

    def new_runner(**options):
        return runner.HostSteppedRunner(configs("sac"), TC, PendulumEnv, seeds=[0, 1], act_ahead=act_ahead,
                                        workers=0, **options)

    whole = loop.train(new_runner()).logs["sac"]
    ckpt, polls = str(tmp_path / "ckpt"), itertools.count(1)
    first = loop.train(new_runner(), checkpoint_dir=ckpt, stop=lambda: next(polls) == stop_at)
    assert first.stopped == "request"
    assert (first.chunks_done, first.steps_done) == ((1, 200 + 44 * 2) if stop_at == 150 else (0, 200))
    host = checkpoint.read_host(ckpt)
    assert (host["chunks_done"], host["chunk_steps"]) == (first.chunks_done, first.steps_done % 200 or 200)
    rest = loop.train(new_runner(n_runs=loop.resume_state(ckpt, TC.n_chunks).runs), checkpoint_dir=ckpt, resume=True)
    assert rest.stopped is None and rest.steps_done == 600
    resumed = first.logs["sac"] + rest.logs["sac"]
    assert [int(np.asarray(log.step)[0]) for log in resumed] == [200, 400, 600]
    for a, b in zip(resumed, whole):
        for field in ("eval_returns", "train_return", "train_diverged"):
            np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)), field)
        for name in b.metrics:
            np.testing.assert_array_equal(np.asarray(a.metrics[name]), np.asarray(b.metrics[name]), name)
