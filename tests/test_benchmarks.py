"""Benchmarks that replay the training computation outside it must replay it exactly; the timing harnesses
report what they ran."""
import dataclasses
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import c_twin
from dspear_jax import algorithms, group, train
from tests.pendulum_env import PendulumEnv


def test_c_twin_replays_the_training_computations_warmup_keys_and_actions():
    """benchmarks.c_twin derives run ``seed``'s resets and warm-up actions by hand; the training computation's
    replay is the oracle (seed 3, K = 4, 6 iterations, the runner's per-seed PRNGKey)."""
    seed, k_envs, steps = 3, 4, 6
    config = algorithms.get("sac")
    config = dataclasses.replace(config, hidden=(8,), replay=dataclasses.replace(config.replay, batch_size=8))
    tc = train.TrainConfig(total_steps=200, warmup_steps=100, envs_per_seed=k_envs, eval_every=100, eval_episodes=1)
    env = PendulumEnv()
    trainer = train.make_train(config, tc, env)
    runs = {"sac": jax.vmap(trainer.init)(jax.random.PRNGKey(seed)[None])}
    runs, _, _ = jax.jit(group.Group({"sac": trainer}).train_steps, static_argnums=2)(runs, jnp.int32(0),
                                                                                     k_envs * steps)
    reset_keys, actions = c_twin.warmup_actions(seed, k_envs, steps, env.action_size)
    stored = np.asarray(runs["sac"].buffer.data.action[0, :k_envs * steps]).reshape(steps, k_envs, -1)
    np.testing.assert_array_equal(actions, stored)
    first_obs = np.asarray(runs["sac"].buffer.data.obs[0, :k_envs])
    np.testing.assert_array_equal(np.stack([env.reset(k).obs for k in reset_keys]), first_obs)


def test_wall_times_a_command_and_sizes_the_folder_it_wrote_and_refuses_an_existing_one(tmp_path, capsys):
    from benchmarks import wall

    folder, out = tmp_path / "written", tmp_path / "wall.json"
    writes = f"import os; os.makedirs({str(folder)!r}); open(os.path.join({str(folder)!r}, 'f'), 'wb').write(b'x' * 2**21)"
    assert wall.main(["--out", str(out), "--size-of", str(folder), "--empty-cache", "--", sys.executable, "-c",
                      writes]) == 0
    results = json.load(open(out))["results"]
    assert results["returncode"] == 0 and results["folder_mib"] == 2.0 and results["empty_cache"]
    assert results["wall_s"] >= results["cpu_s"] / os.cpu_count() - 0.1 and results["cpu_s"] >= 0
    assert wall.main(["--out", str(out), "--size-of", str(folder), "--", sys.executable, "-c", "pass"]) == 2
    assert "exists" in capsys.readouterr().err
    assert wall.main(["--out", str(out), "--", sys.executable, "-c", "raise SystemExit(4)"]) == 4
    assert wall.main(["--out", str(out)]) == 2


def test_singular_poses_reports_the_undamped_inverse_and_restores_the_damped_one(tmp_path):
    """benchmarks.singular_poses at a tiny size (2 envs, 5 steps, the undamped setting: its one compile) gives its
    JSON's structure and restores envs.osc's constant and the native batched functions after the A/B. The damped
    inverse's 500 steps free of bad controls are tests/test_native.py's regression test."""
    from benchmarks import singular_poses
    from envs import native, osc

    out = tmp_path / "singular.json"
    singular_poses.main(["--envs", "2", "--steps", "5", "--settings", "undamped", "--out", str(out)])
    report = json.load(open(out))
    assert {"machine", "command", "commit", "date", "args", "results"} <= set(report)
    results = report["results"]
    assert results["envs"] == 2 and results["steps"] == 5 and "xla_backend_optimization_level" in results["xla_flags"]
    assert set(results["settings"]) == {"undamped"} and results["settings"]["undamped"]["conditioning"] == 0.0
    assert osc.CONDITIONING == 1e-5 and not native._BATCHED_FUNCTIONS
    rows = results["settings"]["undamped"]["envs"]
    assert [row["env"] for row in rows] == [0, 1]
    for row in rows:
        assert row["action"] == singular_poses.ACTIONS[row["env"]].tolist()
        assert row["bad_ctrl"] == row["diverged_steps"] == 0 and row["first_bad_ctrl_step"] is None  # 5 steps: sound
        for part in ("condition_pos", "condition_full"):
            worst = row[part]
            assert 1 <= worst["step"] <= 5 and 0 < worst["eig_min"] <= worst["eig_max"]
            assert np.isclose(worst["condition"], worst["eig_max"] / worst["eig_min"])


def test_diverged_states_reads_a_flung_cube_before_its_restart():
    """benchmarks.diverged_states on 2 native Lift envs: env 0's cube flung at 500 m/s is diverged; the record
    names its joint and speed as they were before the env restarted, and env 1 (calm) gives none. Replayed from
    the state its action was taken from, the cube flies as fast in robosuite and in a fresh native env."""
    import envs
    from benchmarks import diverged_states
    from envs.robosuite_env import RobosuiteEnv

    env = envs.make("Lift", backend="mujoco", n=2)
    cube = env.model.jnt_dofadr[env.model.joint("cube_joint0").id]
    flung = []

    def act(obs):  # zero actions; before the first step, fling env 0's cube upwards
        if not flung:
            env.datas[0].qvel[cube + 2] = 500.0
            flung.append(1)
        return np.zeros((2, env.action_size), np.float32)

    history = []
    counted, records = diverged_states.diverged_records(env, act, steps=2, history=history)
    assert counted == 1 and len(records) == 1
    record = records[0]
    assert (record["step"], record["env"], record["joint"], record["dof"]) == (1, 0, "cube_joint0", cube + 2)
    assert record["max_abs_qvel"] > 100 and record["finite"]
    assert env.start.__name__ == "start"  # the env's own restart is back
    # history[t - 1]: the state step t was taken from (the flung one) and its actions; step 2 from env 0's restart
    assert len(history) == 2 and history[0][1][0, cube + 2] == 500.0 and history[1][3].tolist() == [0, 1]
    assert abs(history[1][1][0, cube + 2]) < 1

    diverged_states.replay_in_robosuite(records, history, 10, RobosuiteEnv("Lift"),
                                        {"native": envs.make("Lift", backend="mujoco", n=1).single()})
    assert record["replay_from_step"] == 0  # its episode's start: nothing earlier to replay
    # both keep robosuite's air (density 1.2: ~25% of the speed lost in one control step at 500 m/s)
    speeds = record["replay_max_abs_qvel"]
    assert 100 < speeds["robosuite"] < 400 and 100 < speeds["native"] < 400


def test_alternated_rounds_reverse_the_order_every_other_round():
    from benchmarks.envs import alternated_rounds

    calls = []
    runners = {name: (lambda name=name: calls.append(name) or len(calls)) for name in ("a", "b", "c")}
    results = alternated_rounds(runners, 3)
    assert calls == ["a", "b", "c", "c", "b", "a", "a", "b", "c"]
    assert results == {"a": [1, 6, 7], "b": [2, 5, 8], "c": [3, 4, 9]}


def test_envs_batch_shapes_are_flat_nested_or_one_unbatched_env():
    from benchmarks.envs import batch_shape

    assert batch_shape("4096") == (4096,)
    assert batch_shape("4x5x200") == (4, 5, 200)
    assert batch_shape("1") == ()
    with pytest.raises(ValueError, match="positive"):
        batch_shape("4x0")


def test_chunk_times_warm_up_and_learning_chunks_of_the_fused_computation(tmp_path):
    from benchmarks import chunk

    out = tmp_path / "chunk.json"
    results = chunk.main(["--algos", "dspear", "--seeds", "2", "--k", "10", "--capacities", "500,300",
                          "--eval-every", "100", "--warmup-chunks", "1", "--learning-chunks", "1",
                          "--hidden", "16,16", "--batch", "16", "--out", str(out)])
    rows = [(r["capacity"], r["chunk"], r["kind"], r["compiles"]) for r in results]
    assert rows == [(500, 0, "warm-up", True), (500, 1, "learning", False),
                    (300, 0, "warm-up", True), (300, 1, "learning", False)]
    assert all(r["seconds"] > 0 for r in results)
    report = json.loads(out.read_text())
    assert report["results"] == results and report["args"]["k"] == 10


def test_envs_times_each_variant_and_batch_shape_in_alternated_rounds(tmp_path, monkeypatch):
    import envs
    from benchmarks import envs as bench_envs
    from benchmarks.chunk import StandInEnv

    # The stand-in env behind envs.make: the benchmark's batching, rounds and report, without compiling MJX.
    monkeypatch.setattr(envs, "make", lambda task, backend, physics: StandInEnv(53, 4))
    report = bench_envs.main(["--tasks", "Lift", "--envs", "1,2x3", "--steps", "2", "--rounds", "3",
                              "--no-robosuite", "--physics", ";ls_iterations=16", "--out", str(tmp_path / "e.json")])
    rows = [(r["physics"], r["batch_shape"], r["n_envs"], len(r["round_ms_per_step"])) for r in report["results"]]
    assert rows == [("default", [1], 1, 3), ("ls_iterations=16", [1], 1, 3),
                    ("default", [2, 3], 6, 3), ("ls_iterations=16", [2, 3], 6, 3)]
    for row in report["results"]:
        assert row["ms_per_step"] == pytest.approx(sorted(row["round_ms_per_step"])[1], abs=1e-3)  # the median


def test_update_times_each_algorithm_and_with_together_all_in_one_loop(tmp_path):
    import json

    from benchmarks import update

    out = tmp_path / "update.json"
    update.main(["--algos", "sac,ddpg", "--seeds", "2", "--steps", "2", "--repeats", "1", "--capacity", "300",
                 "--batch", "16", "--hidden", "8,8", "--together", "--out", str(out)])
    rows = {r["algorithm"]: r for r in json.load(open(out))["results"]}
    assert set(rows) == {"sac", "ddpg", "sac+ddpg"} and all(r["seeds"] == 2 for r in rows.values())
    both = rows["sac+ddpg"]
    assert both["ms_in_own_loops"] == rows["sac"]["ms_per_update"] + rows["ddpg"]["ms_per_update"]
    assert both["speedup_over_own_loops"] == both["ms_in_own_loops"] / both["ms_per_update"]


def test_contacts_counts_penetrating_contacts_per_pair_touching_the_object():
    import mujoco

    from benchmarks import contacts
    from envs import scene

    model = scene.build_model("Lift")
    cube, table, pad = (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)
                        for n in ("cube_g0", "table_collision", "gripper0_right_finger1_pad_collision"))
    counts = contacts.pair_counts(model, [cube, table, pad, pad, table], [table, cube, cube, table, pad],
                                  [-1e-3, -2e-4, 5e-3, -1e-3, -1e-3], contacts.OBJECTS["Lift"])
    # the pad's contact with the cube is not penetrating; the pad on the table does not touch the object
    assert counts == {"cube_g0/table_collision": 2}


def test_evaluation_times_both_ways_of_playing_the_same_episodes(tmp_path):
    from benchmarks import evaluation

    out = tmp_path / "evaluation.json"
    rows = evaluation.main(["--tasks", "Lift", "--episodes", "2", "--horizon", "5", "--out", str(out)])
    assert [r["way"] for r in rows] == ["one after another", "side by side"]
    assert rows[0]["env_steps"] == rows[1]["env_steps"] == 10 and rows[1]["speedup"] > 0
    assert rows[1]["max_relative_return_gap"] < 1e-5 and json.load(open(out))["results"] == rows
