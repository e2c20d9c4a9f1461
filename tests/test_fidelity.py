"""Task-level fidelity gates (envs.fidelity): the native and MJX scenes against robosuite's task, as policies meet it.

Fast tests play the native backend at its default physics from a few of robosuite's starts and hold it to
robosuite's plays of the same starts, committed in the fidelity reports (benchmarks/results/fidelity_*.json, made
by ``python -m envs.fidelity``); the starts chosen are those where the scene used to fail (the cube thrown or
twisted at the grasp, Door's starts 1, 2 and 5 never opening). Slow tests play every start live on both backends.
"""
import json
import pathlib

import mujoco
import numpy as np
import pytest

from envs import fidelity, scene

ROOT = pathlib.Path(__file__).resolve().parents[1]
REPORTS = {"Lift": ROOT / "benchmarks/results/fidelity_lift_mujoco_cpu.json",
           "Door": ROOT / "benchmarks/results/fidelity_door_mujoco_cpu.json"}
LIFT_POLICY = "experiments/results/cpu_lift_30k/policies/dspear_seed0.policy"
# every robosuite-trained policy the gates hold the backends to (experiments/results/cpu_*_30k*)
POLICIES = {"Lift": (LIFT_POLICY, "experiments/results/cpu_lift_30k_seed1/policies/dspear_seed1.policy"),
            "Door": ("experiments/results/cpu_door_30k/policies/dspear_seed0.policy",
                     "experiments/results/cpu_door_30k/policies/dspear_seed1.policy")}
# the other direction: policies trained on C MuJoCo (the K rerun's), their transfer report against robosuite
NATIVE_TRAINED = {"Lift": (ROOT / "benchmarks/results/fidelity_lift_mujoco_native_trained_cpu.json",
                           ("experiments/results/envs_per_seed/mujoco_k100/policies/dspear_seed2.policy",
                            "experiments/results/envs_per_seed/mujoco_k100/policies/sac_seed4.policy"))}


def _report(task: str) -> dict:
    return json.loads(REPORTS[task].read_text())[0]


def _robosuite(task: str, case: str, starts=None) -> fidelity.Play:
    """robosuite's committed play of ``case`` (the report's robosuite side), at ``starts`` (None: all ten; the
    stress gates compare against the peak over all of them, the scale of robosuite's own spread)."""
    return fidelity.recorded(_report(task), case, starts)[0]


def _robosuite_nudged(task: str, case: str, starts) -> list[fidelity.Play]:
    """robosuite's committed plays of a transfer ``case`` under each of ``fidelity.TRANSFER_NUDGES``."""
    return fidelity.recorded(_report(task), case, starts)[1]


@pytest.fixture(scope="module")
def native():
    """The compared side at the default physics, with robosuite's starts (robosuite only resets here)."""
    cache = {}

    def get(task):
        if task not in cache:
            reference = fidelity.Reference(task)
            cache[task] = (reference, fidelity.Compared(task, "mujoco"))
        return cache[task]
    return get


def _play(native, task, starts, act, steps):
    reference, compared = native(task)
    return compared.play([reference.start_state(i) for i in starts], act, steps)


def test_the_floor_catches_a_cube_dropped_beside_the_table():
    """robosuite's arena has a floor plane at z = 0; without it a flung cube fell to z = -511 m."""
    model = scene.build_model("Lift")
    data = mujoco.MjData(model)
    cube = model.joint("cube_joint0").qposadr[0]
    data.qpos[cube:cube + 7] = [0.0, 0.7, 1.0, 1, 0, 0, 0]  # beside the table (its edge is at y = 0.4)
    for _ in range(1500):
        mujoco.mj_step(model, data)
    dof = model.joint("cube_joint0").dofadr[0]
    assert abs(data.qpos[cube + 2] - model.geom("cube_g0").size[2]) < 2e-3
    assert np.abs(data.qvel[dof:dof + 6]).max() < 0.05


@pytest.mark.parametrize("task", ["Lift", "Door"])
def test_robosuites_collision_set_keeps_every_colliding_geom_as_robosuite_has_it(task):
    """``collision="robosuite"`` measures what the diet changes: every geom that collides in robosuite's scene, with
    its shape, size and contact bits, nothing else, and the layout the diet keeps (Lift's cube has the physics'
    one size either way: robosuite samples its size at every reset)."""
    original = mujoco.MjSpec.from_string(scene.robosuite_task(task).model.get_xml()).compile()
    full = scene.build_model(task, scene.PhysicsConfig(collision="robosuite"))
    diet = scene.build_model(task)

    def geoms(model, colliding_only=False):
        return {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g): (
                    int(model.geom_type[g]), tuple(np.round(model.geom_size[g], 6)),
                    int(model.geom_contype[g]), int(model.geom_conaffinity[g]))
                for g in range(model.ngeom) if not colliding_only or model.geom_contype[g] or model.geom_conaffinity[g]}

    full_geoms, robosuite_geoms = geoms(full), geoms(original, colliding_only=True)
    if task == "Lift":
        assert full_geoms.pop("cube_g0")[1] == (scene.PhysicsConfig().cube_half_size,) * 3
        robosuite_geoms.pop("cube_g0")
    assert full_geoms == robosuite_geoms
    assert set(geoms(diet)) < set(geoms(full))
    for field in ("nq", "nv", "nu", "nbody", "nsite"):
        assert getattr(full, field) == getattr(diet, field)
    assert (full.opt.iterations, full.opt.ls_iterations) == (diet.opt.iterations, diet.opt.ls_iterations)


def test_mjx_refuses_robosuites_collision_set_and_a_bad_one_is_refused():
    from envs.lift import Lift

    with pytest.raises(ValueError, match="use the mujoco backend"):
        Lift(physics=scene.PhysicsConfig(collision="robosuite"))
    with pytest.raises(ValueError, match="collision must be one of"):
        scene.PhysicsConfig.parse("collision=full", engine="mujoco")


@pytest.mark.parametrize("task, probe, start", [
    pytest.param("Lift", "push_off", 0, id="the pushed cube falls off the table and rests on the floor"),
    # start 1 twisted the cube at 1.9 rad/s as the fingers closed (robosuite: 0.37) until the finger links
    # touched it as robosuite's do
    pytest.param("Lift", "shake", 1, id="grasp and shake move the cube as robosuite's"),
    pytest.param("Door", "yank", 0, id="yanking the handle moves the door as robosuite's"),
])
def test_stress_probes_move_the_objects_as_robosuite_does(native, task, probe, start):
    got = _play(native, task, [start], dict(fidelity.PROBES[task])[probe], fidelity.PROBE_STEPS)
    verdict = fidelity.stress_gate(task, probe, _robosuite(task, f"stress:{probe}"), got)
    assert verdict["passed"], verdict


def test_the_scripted_door_opens_where_robosuite_opens_it(native):
    """Starts 1, 2 and 5 open in robosuite; the latch tip as a box caught on the frame post there."""
    starts = [1, 2, 5]
    reference = _robosuite("Door", "scripted", starts)
    assert reference.success.all()
    got = _play(native, "Door", starts, fidelity.scripted_act("Door"), fidelity.SCRIPTED_STEPS)
    assert fidelity.scripted_gate(reference, got)["passed"], got.summary()


@pytest.mark.parametrize("task, policy, starts", [
    # scored 22.2 where it scores 162.9 in robosuite (cubes thrown at the first squeeze)
    pytest.param("Lift", 0, [0, 1, 2], id="Lift seed 0"),
    # scored 118.4 against 100.4 in robosuite without robosuite's air (the hand sliding along the door panel), and
    # 64.6 against 95.8 at start 7 with the hand a capsule and the fingers boxes
    pytest.param("Door", 1, [0, 1, 7], id="Door seed 1"),
])
def test_a_robosuite_trained_policy_scores_its_return_on_native(native, task, policy, starts):
    path, pi = _policies(task)[policy]
    got = _play(native, task, starts, fidelity.learned_act(pi), fidelity.TRANSFER_STEPS)
    case = f"transfer:{path}"
    verdict = fidelity.transfer_gate(_robosuite(task, case, starts), got, _robosuite_nudged(task, case, starts))
    assert verdict["passed"], (verdict, got.summary())


def test_a_native_trained_policy_scores_its_native_return_in_robosuite(native):
    """Trained on C MuJoCo (D-SPEAR seed 2 of the K rerun): its native return at 3 starts is within the gate of its
    committed robosuite play (the report holds all ten starts and a SAC policy too, both passing)."""
    path, policies = NATIVE_TRAINED["Lift"]
    report = json.loads(path.read_text())[0]
    assert report["passed"] and set(report["gates"]) == {f"transfer:{p}" for p in policies}
    case, starts = f"transfer:{policies[0]}", [0, 1, 2]
    pi = _policies("Lift", policies)[0][1]
    got = _play(native, "Lift", starts, fidelity.learned_act(pi), fidelity.TRANSFER_STEPS)
    committed = fidelity.recorded(report, case, starts)
    verdict = fidelity.transfer_gate(committed[0], got, committed[1])
    assert verdict["passed"], (verdict, got.summary())


def _returns(*values) -> fidelity.Play:
    n = len(values)
    return fidelity.Play(np.array(values, float), np.zeros(n, bool), np.zeros(n, int), np.ones(n), np.zeros((n, 53)))


def test_the_transfer_tolerance_widens_to_robosuites_own_noise_floor_and_no_further():
    """A gap robosuite makes against itself under a nudge is noise: the tolerance is 2x the nudged gaps' RMS,
    never below 10% (a steady policy) nor above 30% (a broken scene fails whatever the policy)."""
    reference = _returns(100.0, 100.0)
    steady = [_returns(100.0, 101.0), _returns(99.0, 100.0), _returns(100.0, 100.0)]
    chaotic = [_returns(80.0, 100.0), _returns(120.0, 100.0), _returns(90.0, 110.0)]  # gaps -10%, +10%, 0%
    wild = [_returns(40.0, 100.0), _returns(160.0, 100.0)]  # gaps -30%, +30%
    plus_15, minus_40 = _returns(115.0, 115.0), _returns(60.0, 60.0)
    assert not fidelity.transfer_gate(reference, plus_15)["passed"]  # no nudges: 10%
    assert not fidelity.transfer_gate(reference, plus_15, steady)["passed"]  # floor 0.4%: still 10%
    verdict = fidelity.transfer_gate(reference, plus_15, chaotic)
    assert verdict["passed"] and verdict["floor"] == pytest.approx(np.sqrt(2 / 3) * 0.1)
    assert verdict["tolerance"] == pytest.approx(2 * np.sqrt(2 / 3) * 0.1)
    verdict = fidelity.transfer_gate(reference, minus_40, wild)
    assert not verdict["passed"] and verdict["tolerance"] == fidelity.TRANSFER_CAP


def test_a_diverged_step_fails_a_gate_whatever_the_return():
    ok = fidelity.Play(np.array([100.0]), np.array([True]), np.array([0]), np.array([1.0]), np.zeros((1, 53)))
    restarted = fidelity.Play(np.array([100.0]), np.array([True]), np.array([1]), np.array([1.0]), np.zeros((1, 53)))
    assert fidelity.transfer_gate(ok, ok)["passed"] and not fidelity.transfer_gate(ok, restarted)["passed"]
    assert fidelity.scripted_gate(ok, ok)["passed"] and not fidelity.scripted_gate(ok, restarted)["passed"]
    assert not fidelity.stress_gate("Lift", "shake", ok, restarted)["passed"]


def test_object_speeds_read_linear_and_angular_motion_from_observations():
    obs = np.zeros((3, 53))
    obs[:, 3:7] = [0, 0, 0, 1]  # xyzw identity
    obs[1, 0] = 0.05  # 5 cm in one control step: 1 m/s
    angle = 0.2  # rad about z in the next step: 4 rad/s
    obs[2, 0] = 0.05
    obs[2, 3:7] = [0, 0, np.sin(angle / 2), np.cos(angle / 2)]
    np.testing.assert_allclose(fidelity.object_speeds("Lift", obs), [1.0, 4.0], rtol=1e-6)


# ----- every start, live (minutes) ------------------------------------------------------------------------------
def _policies(task: str, paths=None) -> list:
    from dspear_jax import policy as policy_lib

    return [(path, policy_lib.load(str(ROOT / path))) for path in (POLICIES[task] if paths is None else paths)]


@pytest.mark.slow
@pytest.mark.parametrize("task, backend", [
    ("Lift", "mujoco"), ("Door", "mujoco"), ("Lift", "mjx"), ("Door", "mjx")])
def test_every_gate_passes_on_every_start(task, backend):
    """Against the committed robosuite plays (test_the_committed_robosuite_plays_are_robosuites replays them)."""
    [report] = fidelity.run_gates(task, backend, ("",), 10, _policies(task), reference=_report(task),
                                  log=lambda line: None)
    assert report["passed"], {name: gate for name, gate in report["gates"].items() if not gate["passed"]}


@pytest.mark.slow
@pytest.mark.parametrize("task, path, paths", [
    pytest.param("Lift", REPORTS["Lift"], None, id="Lift"), pytest.param("Door", REPORTS["Door"], None, id="Door"),
    pytest.param("Lift", *NATIVE_TRAINED["Lift"], id="Lift native-trained")])
def test_the_committed_robosuite_plays_are_robosuites(task, path, paths):
    """The fast tests hold the native backend to committed robosuite plays: robosuite still plays them."""
    report = json.loads(path.read_text())[0]
    reference = fidelity.Reference(task)
    gates = fidelity.GATES if paths is None else ("transfer",)  # a transfer report: its policies' plays alone
    for name, act, steps, kind in fidelity.cases(task, _policies(task, paths), gates):
        played = reference.play(range(report["starts"]), act, steps).summary()
        committed = report["gates"][name]["robosuite"]
        np.testing.assert_allclose(played["returns"], committed["returns"], rtol=1e-5)
        np.testing.assert_allclose(played["max_speed"], committed["max_speed"], rtol=1e-5)


def test_the_cli_refuses_an_existing_report_and_unknown_gates(tmp_path, capsys):
    existing = tmp_path / "report.json"
    existing.write_text("{}")
    for argv, message in ((["--task", "Lift", "--out", str(existing)], "exists; choose another file"),
                          (["--task", "Lift", "--gates", "transfer,wobble"], "unknown gates ['wobble']"),
                          (["--task", "Lift", "--reference", str(REPORTS["Door"])], "a report of Door, not Lift"),
                          (["--task", "Door", "--reference", str(REPORTS["Door"]), "--policy", LIFT_POLICY],
                           f"no robosuite play of 'transfer:{LIFT_POLICY}'"),
                          (["--task", "Door", "--reference", str(REPORTS["Door"]), "--starts", "11"],
                           "no robosuite play of 'scripted' on starts 0-10"),
                          (["--task", "Door", "--reference", str(tmp_path / "none.json")], "No such file")):
        with pytest.raises(SystemExit) as stop:
            fidelity.main(argv)
        assert stop.value.code == 2 and message in capsys.readouterr().err
    assert existing.read_text() == "{}"


def test_a_reference_report_gives_robosuites_plays_and_nudged_plays_at_the_starts_asked():
    report = _report("Door")
    case = f"transfer:{POLICIES['Door'][0]}"
    play, nudged = fidelity.recorded(report, case, [1, 2])
    np.testing.assert_array_equal(play.returns, np.asarray(report["gates"][case]["robosuite"]["returns"])[[1, 2]])
    assert len(nudged) == len(fidelity.TRANSFER_NUDGES)
    np.testing.assert_array_equal(nudged[2].returns,
                                  np.asarray(report["gates"][case]["robosuite_nudged"][2]["returns"])[[1, 2]])
    scripted, none = fidelity.recorded(report, "scripted")
    assert scripted.returns.size == report["starts"] and none == []
    changed = json.loads(json.dumps(report))
    changed["gates"][case]["robosuite_nudged"][0]["size"] = 1e-3  # nudged otherwise than the gate's rule
    with pytest.raises(ValueError, match="not TRANSFER_NUDGES"):
        fidelity.recorded(changed, case)


def test_the_floor_gate_asks_every_cube_that_left_the_table_to_rest_on_the_floor():
    def pushed(*z):
        n = len(z)
        return fidelity.Play(np.zeros(n), np.zeros(n, bool), np.zeros(n, int), np.ones(n),
                             np.column_stack([np.zeros((n, 2)), z, np.zeros((n, 50))]))

    reference = pushed(0.02, 0.82)
    resting, on_table, falling = 0.021, fidelity.TABLE_TOP + 0.02, -3.0
    assert fidelity.stress_gate("Lift", "push_off", reference, pushed(resting, on_table, resting))["passed"]
    assert not fidelity.stress_gate("Lift", "push_off", reference, pushed(resting, falling))["passed"]
    assert not fidelity.stress_gate("Lift", "push_off", reference, pushed(on_table, on_table))["passed"]  # none fell
