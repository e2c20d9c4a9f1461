"""benchmarks.peers: its arguments, its one-line exit without the peers, and (slow, with the peers installed) one
tiny measurement of each peer. CI installs only ``.[test]``: nothing here but the slow test needs torch."""
import importlib.util
import sys

import pytest

from benchmarks import peers


def test_arguments_and_their_defaults():
    args = peers.parse_args([])
    assert (args.env, args.steps, args.warmup, args.seeds, args.workers, args.torch_threads) == \
        ("Lift", 300, 300, 5, [], 1)
    args = peers.parse_args(["--steps", "50", "--warmup", "20", "--seeds", "3", "--workers", "0,2", "--env", "Door"])
    assert (args.env, args.steps, args.warmup, args.seeds, args.workers) == ("Door", 50, 20, 3, [0, 2])


@pytest.mark.parametrize("argv", [["--steps", "0"], ["--seeds", "0"], ["--env", "Cartpole"]])
def test_bad_arguments_are_refused(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        peers.parse_args(argv)
    assert exit_info.value.code == 2


@pytest.mark.parametrize("missing", peers.PEER_MODULES)
def test_missing_peer_exits_with_one_line_before_measuring(missing, monkeypatch):
    monkeypatch.setitem(sys.modules, missing, None)  # import of a None entry raises ImportError
    monkeypatch.setattr(peers, "measure_robosuite", lambda *a: pytest.fail("measured without the peers"))
    with pytest.raises(SystemExit) as exit_info:
        peers.main(["--steps", "1", "--out", "unused.json"])
    message = str(exit_info.value.code)
    assert "\n" not in message
    assert missing in message and 'pip install -e ".[peers]"' in message


def test_workers_are_passed_only_where_measure_host_takes_them(monkeypatch):
    import benchmarks.train

    calls = []

    def old(name, algo, runs, k, steps, repeats, act_ahead):
        calls.append(dict(name=name, runs=runs, k=k, steps=steps, repeats=repeats))
        return {"steps_per_block": steps, "block_s": 1.0, "compile_s": 0.0, "seed_env_steps_per_s": runs * steps}

    def new(name, algo, runs, k, steps, repeats, act_ahead, workers=0):
        calls.append(dict(name=name, runs=runs, workers=workers))
        return {"steps_per_block": steps, "block_s": 1.0, "compile_s": 0.0, "seed_env_steps_per_s": runs * steps}

    monkeypatch.setattr(benchmarks.train, "measure_host", old)
    assert not peers.takes_workers()
    row = peers.measure_ours("Lift", "dspear", 5, 300, False)
    assert calls[-1] == dict(name="Lift", runs=5, k=1, steps=300, repeats=1)
    assert (row["envs"], row["utd"], row["timed_env_steps"], row["env_steps_per_s"]) == (5, 1, 1500, 1500)
    assert row["contender"] == "ours dspear, 5 seeds x K=1"
    peers.measure_ours("Lift", "dspear", 1, 50, False)  # under 65 steps measure_host's run needs more blocks
    assert calls[-1]["repeats"] == 3

    monkeypatch.setattr(benchmarks.train, "measure_host", new)
    assert peers.takes_workers()
    row = peers.measure_ours("Lift", "dspear", 5, 300, True, workers=2)
    assert calls[-1] == dict(name="Lift", runs=5, workers=2)
    assert row["contender"] == "ours dspear --act-ahead, 5 seeds x K=1, workers=2"


def test_table_ratios_and_a_failing_contender(monkeypatch, tmp_path, capsys):
    import json

    rate = {(peers.SB3, 1): 10.0, (peers.SB3, 3): 20.0, ("sbx", 1): 15.0}

    def peer(library, task, steps, warmup, n_envs, torch_threads):
        if (library, n_envs) not in rate:
            raise RuntimeError("no vec env here")
        return {"contender": f"{library} {n_envs}", "library": library, "envs": n_envs, "utd": 1,
                "env_steps_per_s": rate[library, n_envs]}

    def ours(task, algo, seeds, steps, act_ahead, workers=None):
        return {"contender": f"ours {algo} {seeds}", "library": "dspear-jax", "envs": seeds, "utd": 1,
                "env_steps_per_s": 40.0}

    monkeypatch.setattr(peers, "require_peers", lambda: None)
    monkeypatch.setattr(peers, "measure_peer", peer)
    monkeypatch.setattr(peers, "measure_ours", ours)
    monkeypatch.setattr(peers, "measure_robosuite", lambda task, steps: {
        "contender": "robosuite", "library": "robosuite", "envs": 1, "utd": 0, "env_steps_per_s": 30.0})
    out = tmp_path / "peers.json"
    results = peers.main(["--seeds", "3", "--out", str(out)])
    assert [r["contender"] for r in results][:4] == ["robosuite", "ours dspear 1", "ours sac 1", "ours dspear 1"]
    by_name = {r["contender"]: r for r in results}
    assert by_name["ours dspear 3"]["vs_sb3_sac_1_env"] == 4.0 and by_name["ours dspear 3"]["vs_sb3_sac_subproc"] == 2.0
    failed = [r for r in results if "error" in r]
    assert len(failed) == 1 and "no vec env here" in failed[0]["error"]
    report = json.loads(out.read_text())
    assert report["args"]["seeds"] == 3 and "loadavg_start" in report["args"] and len(report["results"]) == 11
    assert "FAILED" in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.skipif(any(importlib.util.find_spec(m) is None for m in peers.PEER_MODULES),
                    reason="needs the peers: pip install -e \".[peers]\"")
@pytest.mark.parametrize("library", [peers.SB3, "sbx"])
def test_each_peer_times_its_learning_steps(library):
    row = peers.measure_peer(library, "Lift", steps=3, warmup=2, n_envs=1)
    assert (row["envs"], row["utd"], row["timed_env_steps"]) == (1, 1, 3)
    assert row["seconds"] > 0 and row["env_steps_per_s"] == pytest.approx(3 / row["seconds"])
