"""MJX Lift and Door: scene diet, observation parity with robosuite, rewards, auto-reset, jit + vmap.

MJX compiles are slow on CPU, so the module fixtures compile few functions and every test reuses them:
Lift ``reset_to`` and ``step``, Door ``reset_to`` (unbatched; about 1-2 minutes each on 2 busy cores).
Compiling a vmapped step takes far longer on CPU (16 minutes measured), so jit + vmap over 2 envs is the
``slow`` test at the end.
"""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import scene
from envs.door import Door
from envs.lift import Lift

EEF = slice(-15, -12)  # robot0_eef_pos inside the observation (proprio ends with quat 4, quat 4, qpos 2, qvel 2)


def stack(*trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def robosuite_obs(rs_env):
    obs = rs_env._get_observations(force_update=True)
    return np.concatenate([obs["object-state"], obs["robot0_proprio-state"]])


@pytest.fixture(scope="module")
def lift():
    env = Lift()  # the default config: its jitted step is the computation tests/test_parity.py compiles too
    rs = scene.robosuite_task("Lift")
    np.random.seed(0)
    rs.reset()
    return dict(env=env, rs=rs, qpos=rs.sim.data.qpos.copy(), qvel=rs.sim.data.qvel.copy(), rs_obs=robosuite_obs(rs),
                reset_to=jax.jit(env.reset_to), step=jax.jit(env.step), reward=jax.jit(env.reward))


@pytest.fixture(scope="module")
def door():
    env = Door()
    rs = scene.robosuite_task("Door")
    np.random.seed(0)
    rs.reset()
    root = rs.sim.model.body_name2id(rs.door.root_body)
    placement = {"door_pos": rs.sim.model.body_pos[root].copy(), "door_quat": rs.sim.model.body_quat[root].copy()}
    return dict(env=env, qpos=rs.sim.data.qpos.copy(), qvel=rs.sim.data.qvel.copy(), placement=placement,
                rs_obs=robosuite_obs(rs), reset_to=jax.jit(env.reset_to), reward=jax.jit(env.reward))


# ----- scene (C MuJoCo only) ---------------------------------------------------------------------
def _candidate_pairs(model):
    """Geom pairs the bitmasks let collide (different bodies, not parent/child-filtered)."""
    pairs = []
    for a in range(model.ngeom):
        for b in range(a + 1, model.ngeom):
            ba, bb = model.geom_bodyid[a], model.geom_bodyid[b]
            masks = (model.geom_contype[a] & model.geom_conaffinity[b]) or (model.geom_contype[b] & model.geom_conaffinity[a])
            welded = model.body_weldid[ba] == model.body_weldid[bb]
            # MuJoCo's parent filter spares the world body (the floor and a free object touch)
            parent = (model.body_parentid[ba] == bb != 0) or (model.body_parentid[bb] == ba != 0)
            if masks and not welded and not parent:
                pairs.append((model.geom(a).name, model.geom(b).name))
    return pairs


@pytest.mark.parametrize("task, n_pairs", [("Lift", 12), ("Door", 27)])
def test_diet_keeps_robosuite_layout_and_few_primitive_pairs(task, n_pairs):
    model = scene.build_model(task)
    original = scene.robosuite_task(task).sim.model._model
    assert (model.nq, model.nv, model.nu) == (original.nq, original.nv, original.nu)
    np.testing.assert_allclose(model.body_mass[: model.nbody], original.body_mass, atol=0.01)  # cube size only
    # the meshes: robosuite's convex hand and finger meshes, as robosuite has them, and Door's handle base and latch
    # tip, cylinders in robosuite, as convex prisms (MJX collides them exactly; see the latch test below)
    meshes = [model.geom(g).name for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
    gripper = [f"gripper0_right_{part}_collision" for part in ("hand", "finger1", "finger2")]
    assert meshes == gripper + (["Door_handle_base", "Door_latch_tip"] if task == "Door" else [])
    for name in gripper:
        mine, theirs = model.geom(name), original.geom(name)
        np.testing.assert_array_equal(mine.pos, theirs.pos)
        a, b = model.mesh(mine.dataid[0]), original.mesh(theirs.dataid[0])
        np.testing.assert_array_equal(model.mesh_vert[a.vertadr[0]:][:a.vertnum[0]],
                                      original.mesh_vert[b.vertadr[0]:][:b.vertnum[0]])
    prisms = [2 * scene.HANDLE_BASE_SIDES, 2 * scene.LATCH_TIP_SIDES] if task == "Door" else []
    assert list(model.mesh_vertnum) == [102, 18] + prisms
    mjx.put_model(model)  # raises where a candidate pair is one MJX cannot collide (a cylinder with a box)
    assert model.geom("floor").type == mujoco.mjtGeom.mjGEOM_PLANE and model.geom("floor").pos[2] == 0.0
    # robosuite's air is kept: the hand sliding on the door panel needs it to move as in robosuite
    assert (model.opt.density, model.opt.viscosity, model.opt.timestep) == (1.2, 2e-5, 0.002)
    assert len(_candidate_pairs(model)) == n_pairs


def test_door_latch_still_locks_the_door_in_c_mujoco():
    """Pushing the door open with the handle untouched stops at the latch (as in robosuite), turning it opens."""
    model = scene.build_model("Door")
    hinge, latch = model.joint("Door_hinge"), model.joint("Door_latch_joint")
    opened = []
    for latch_torque in (0.0, 3.0):
        data = mujoco.MjData(model)
        data.qpos[:7] = scene.robosuite_task("Door").robots[0].init_qpos
        for _ in range(1500):
            data.qfrc_applied[:] = 0
            data.qfrc_applied[:9] = data.qfrc_bias[:9]  # hold the arm still
            data.qfrc_applied[hinge.dofadr[0]], data.qfrc_applied[latch.dofadr[0]] = 3.0, latch_torque
            mujoco.mj_step(model, data)
        opened.append(data.qpos[hinge.qposadr[0]])
    assert opened[0] < 0.05 and opened[1] > 0.3


def test_mjx_finds_the_latch_tip_pressed_on_the_frame_post_where_c_mujoco_does():
    """The handle turned 1.16 rad and the door pushed to 0.061 rad, where C MuJoCo's scripted door (robosuite's
    start 0) rests on the latch until it clears: the tip presses on the frame post. Those two geoms alone, posed
    so, collide in MJX at C MuJoCo's distance. As a cylinder, MJX's distance-field search put the tip 1.1 mm off
    the post (C: 0.18 mm in), and its door swung past the latch."""
    model = scene.build_model("Door")
    data = mujoco.MjData(model)
    data.qpos[:7] = scene.robosuite_task("Door").robots[0].init_qpos
    data.qpos[model.joint("Door_hinge").qposadr[0]], data.qpos[model.joint("Door_latch_joint").qposadr[0]] = (
        0.0612, 1.1609)
    mujoco.mj_forward(model, data)
    post, tip = model.geom("Door_l_frame").id, model.geom("Door_latch_tip").id
    pressed = [data.contact[i].dist for i in range(data.ncon) if {data.contact[i].geom1, data.contact[i].geom2} ==
               {post, tip}]
    assert pressed and -1e-3 < min(pressed) < 0, pressed

    spec = mujoco.MjSpec()
    for g in (post, tip):
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, data.geom_xmat[g])
        body = spec.worldbody.add_body(pos=data.geom_xpos[g], quat=quat)
        shape = dict(type=mujoco.mjtGeom(model.geom_type[g]), size=model.geom_size[g])
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = model.geom_dataid[g]
            start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            spec.add_mesh(name="tip", uservert=model.mesh_vert[start:start + count].ravel().tolist())
            shape["meshname"] = "tip"
        if g == tip:
            body.add_freejoint()  # bodies welded to the world do not collide
        body.add_geom(**shape)
    pair = spec.compile()
    c_data = mujoco.MjData(pair)
    mujoco.mj_forward(pair, c_data)
    c_dist = min(c_data.contact[i].dist for i in range(c_data.ncon))
    np.testing.assert_allclose(c_dist, min(pressed), atol=1e-6)  # the pair posed alone is the scene's pair
    out = jax.jit(mjx.forward)(mjx.put_model(pair), mjx.put_data(pair, mujoco.MjData(pair)))
    np.testing.assert_allclose(np.asarray(out._impl.contact.dist).min(), c_dist, atol=2e-5)


# ----- Lift ----------------------------------------------------------------------------------------
def test_lift_sizes_and_observation_equal_robosuite_at_the_same_state(lift):
    env = lift["env"]
    assert (env.observation_size, env.action_size) == (53, 4)
    state = lift["reset_to"](lift["qpos"], lift["qvel"], jax.random.PRNGKey(0))
    assert state.obs.shape == (53,) and state.obs.dtype == jnp.float32
    np.testing.assert_allclose(state.obs, lift["rs_obs"], atol=1e-5)
    assert set(state.metrics) == {"reach", "grasp", "lift", "success", "diverged"}
    assert float(state.done) == 0 and float(state.truncated) == 0 and int(state.info["steps"]) == 0


def test_lift_reward_terms_on_constructed_states(lift):
    env, reset_to, reward = lift["env"], lift["reset_to"], lift["reward"]
    key, cube = jax.random.PRNGKey(0), env.task.cube_qpos
    start = reset_to(lift["qpos"], lift["qvel"], key)
    r, m = reward(start.pipeline_state)
    assert float(m["grasp"]) == 0 and float(m["lift"]) == 0 and 0 < float(m["reach"]) < 1
    np.testing.assert_allclose(r, m["reach"] / 2.25, rtol=1e-6)

    eef = np.asarray(start.pipeline_state.site_xpos[env.task.eef_site])
    at_eef = reset_to(_with(lift["qpos"], cube, eef), lift["qvel"], key)
    _, m = reward(at_eef.pipeline_state)
    np.testing.assert_allclose(m["reach"], 1.0, atol=1e-5)

    lifted = reset_to(_with(lift["qpos"], cube + 2, [env.task.table_z + 0.1]), lift["qvel"], key)
    r, m = reward(lifted.pipeline_state)
    assert float(r) == 1.0 and float(m["success"]) == 1 and float(m["lift"]) == 1

    # Close the fingers a little and centre the cube between the pads: both pads penetrate it.
    closed = _with(lift["qpos"], env.task.grip_qpos[0], [0.008])
    closed = _with(closed, env.task.grip_qpos[1], [-0.008])
    pads = reset_to(closed, lift["qvel"], key).pipeline_state.geom_xpos[env.task.pad_geoms]
    grasped = reset_to(_with(closed, cube, np.asarray(pads).mean(0)), lift["qvel"], key)
    r, m = reward(grasped.pipeline_state)
    assert float(m["grasp"]) == 1 and float(m["lift"]) == 1 and float(r) == 1.0  # held in the air: lifted
    one_pad = reset_to(_with(closed, cube, np.asarray(pads[0]) + (pads[0] - pads[1]) * 0.9), lift["qvel"], key)
    assert float(reward(one_pad.pipeline_state)[1]["grasp"]) == 0


def _with(qpos, start, values):
    out = np.array(qpos, copy=True)
    out[start:start + len(values)] = values
    return out


def test_lift_step_controls_and_auto_reset(lift):
    env, step = lift["env"], lift["step"]
    states = [lift["reset_to"](lift["qpos"], lift["qvel"], jax.random.PRNGKey(i)) for i in (1, 2)]
    actions = [jnp.array([1.0, 0.0, 0.0, 1.0]), jnp.array([-1.0, 0.0, 0.0, -1.0])]
    firsts = [step(s, a) for s, a in zip(states, actions)]

    for start, first in zip(states, firsts):
        assert first.obs.shape == (53,) and first.reward.shape == () and np.all(np.isfinite(first.obs))
        np.testing.assert_array_equal(first.info["final_obs"], first.obs)
        assert float(first.done) == 0 and int(first.info["steps"]) == 1
    dx = [float(f.obs[EEF][0] - s.obs[EEF][0]) for s, f in zip(states, firsts)]
    assert dx[0] > 0.005 and dx[1] < -0.005  # +x action moves the hand +x, -x moves it -x
    grip = slice(-4, -2)  # robot0_gripper_qpos inside the observation: +1 closes the fingers
    assert float(jnp.abs(firsts[0].obs[grip]).sum()) < float(jnp.abs(firsts[1].obs[grip]).sum())

    # The last step of an episode: step counters set to one short of the horizon
    last = lambda s: s.replace(info={**s.info, "steps": jnp.int32(env.config.horizon - 1)})  # noqa: E731
    ends = [step(last(first), action) for first, action in zip(firsts, actions)]
    for end in ends:
        assert float(end.done) == 1 and float(end.truncated) == 1 and int(end.info["steps"]) == 0
        # a new episode, re-randomised: another cube position, arm near the initial joints, grip reset
        assert np.linalg.norm(end.info["final_obs"][:3] - end.obs[:3]) > 1e-3
        assert np.abs(np.asarray(end.obs[10:17]) - env.task.init_arm).max() < 0.1
        assert float(jnp.abs(end.info["grip"]).max()) == 0
        assert np.all(np.isfinite(end.reward)) and set(end.metrics) == {"reach", "grasp", "lift", "success", "diverged"}
    assert np.linalg.norm(ends[0].obs[:3] - ends[1].obs[:3]) > 1e-3  # different per episode key

    again = step(ends[0], actions[0])  # the next episode runs on
    assert float(again.done) == 0 and int(again.info["steps"]) == 1


def test_a_diverged_step_restarts_the_env_and_says_so(lift):
    """A state MJX cannot integrate (here: the cube flung at 500 m/s) ends the episode as a truncation with
    diverged = 1, zero reward and terms, the last sound observation as final_obs, and a fresh episode."""
    env, step = lift["env"], lift["step"]
    qvel = lift["qvel"].copy()
    qvel[env.mj_model.jnt_dofadr[env.mj_model.joint(env.robosuite_env.cube.joints[0]).id]] = 500.0
    flung = lift["reset_to"](lift["qpos"], qvel, jax.random.PRNGKey(5))
    out = step(flung, jnp.zeros(4))
    assert float(out.metrics["diverged"]) == 1 and float(out.done) == 1 and float(out.truncated) == 1
    assert float(out.reward) == 0 and all(float(v) == 0 for k, v in out.metrics.items() if k != "diverged")
    np.testing.assert_array_equal(out.info["final_obs"], flung.obs)
    assert int(out.info["steps"]) == 0 and np.all(np.isfinite(out.obs))
    assert float(env.task.diverged(out.pipeline_state)) == 0  # the restarted physics is sound
    calm = step(lift["reset_to"](lift["qpos"], lift["qvel"], jax.random.PRNGKey(5)), jnp.zeros(4))
    assert float(calm.metrics["diverged"]) == 0 and float(calm.done) == 0


def _dot_precisions(jaxpr) -> list:
    """The precision of every dot_general in a jaxpr and its sub-jaxprs (scan, cond, pjit bodies)."""
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            found.append(eqn.params["precision"])
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                if isinstance(sub, jax.extend.core.ClosedJaxpr):
                    found += _dot_precisions(sub.jaxpr)
                elif isinstance(sub, jax.extend.core.Jaxpr):
                    found += _dot_precisions(sub)
    return found


def test_physics_matmuls_are_float32(lift):
    """Every matmul of MJX's physics and the OSC controller is traced at PhysicsConfig.matmul_precision ("highest"
    by default): at JAX's default an Ampere/Hopper GPU rounds their inputs to TF32. Only MJX's box-box collider
    asks for HIGH itself."""
    env = lift["env"]
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    highest, high = (jax.lax.Precision.HIGHEST,) * 2, (jax.lax.Precision.HIGH,) * 2
    # step holds the whole physics and, in its auto-reset branch, the episode start that reset runs too
    precisions = _dot_precisions(jax.make_jaxpr(env.step)(state, jnp.zeros(4)).jaxpr)
    assert precisions.count(highest) > 20 and set(precisions) <= {highest, high}, set(precisions)


def test_initial_state_distribution_matches_robosuite_samplers(lift, door):
    keys = jax.random.split(jax.random.PRNGKey(3), 400)
    env = lift["env"]
    qpos, _, _ = jax.jit(jax.vmap(env.task.sample_initial))(keys)
    noise = np.asarray(qpos[:, env.task.arm_qpos]) - env.task.init_arm
    assert 0.017 < noise.std() < 0.023 and abs(noise.mean()) < 0.005
    cube = np.asarray(qpos[:, env.task.cube_qpos:env.task.cube_qpos + 7])
    assert np.abs(cube[:, :2]).max() <= 0.03 and np.abs(cube[:, :2]).max() > 0.025
    np.testing.assert_allclose(cube[:, 2], 0.8 + 0.01 + 0.021, atol=1e-6)
    yaw = 2 * np.arctan2(cube[:, 6], cube[:, 3])
    assert np.ptp(np.mod(yaw, 2 * np.pi)) > 5.5
    np.testing.assert_allclose(np.linalg.norm(cube[:, 3:], axis=1), 1, atol=1e-6)

    env = door["env"]
    _, placement, _ = jax.jit(jax.vmap(env.task.sample_initial))(keys)
    pos, quat = np.asarray(placement["door_pos"]), np.asarray(placement["door_quat"])
    assert np.all((pos[:, 0] >= -0.13) & (pos[:, 0] <= -0.11)) and np.all(np.abs(pos[:, 1] + 0.35) <= 0.01)
    np.testing.assert_allclose(pos[:, 2], 1.1, atol=1e-6)
    angle = 2 * np.arctan2(quat[:, 3], quat[:, 0])
    assert np.all((angle >= -np.pi / 2 - 0.25 - 1e-5) & (angle <= -np.pi / 2 + 1e-5))


# ----- Door ----------------------------------------------------------------------------------------
def test_door_sizes_and_observation_equal_robosuite_at_the_same_state(door):
    env = door["env"]
    assert (env.observation_size, env.action_size) == (57, 4)
    state = door["reset_to"](door["qpos"], door["qvel"], jax.random.PRNGKey(0), door["placement"])
    np.testing.assert_allclose(state.obs, door["rs_obs"], atol=1e-5)
    assert set(state.metrics) == {"reach", "handle", "open", "success", "diverged"}


def test_door_reward_terms_on_constructed_states(door):
    env, reset_to, reward = door["env"], door["reset_to"], door["reward"]
    key, placement = jax.random.PRNGKey(0), door["placement"]
    start = reset_to(door["qpos"], door["qvel"], key, placement)
    r, m = reward(start.pipeline_state)
    handle_to_eef = np.asarray(start.obs[10:13])
    np.testing.assert_allclose(m["reach"], 1 - np.tanh(10 * np.linalg.norm(handle_to_eef)), rtol=1e-5)
    np.testing.assert_allclose(r, 0.25 * m["reach"], rtol=1e-6)
    assert float(m["open"]) == 0 and float(m["handle"]) == 0

    turned = reset_to(_with(door["qpos"], env.task.latch_qpos, [-np.pi / 4]), door["qvel"], key, placement)
    r, m = reward(turned.pipeline_state)
    np.testing.assert_allclose(m["handle"], 0.5, rtol=1e-5)
    np.testing.assert_allclose(r, 0.25 * m["reach"] + 0.125, rtol=1e-5)

    opened = reset_to(_with(door["qpos"], env.task.hinge_qpos, [0.35]), door["qvel"], key, placement)
    r, m = reward(opened.pipeline_state)
    assert float(r) == 1.0 and float(m["open"]) == 1 and float(m["success"]) == 1


@pytest.mark.slow
@pytest.mark.timeout(3600)  # 16 min on a 2-core CPU (MJX compiles two vmapped steps)
@pytest.mark.parametrize("cls", [Lift, Door])
def test_step_jit_vmap_over_two_envs_and_auto_reset(cls):
    """jit(vmap(step)) over 2 envs (compiling it takes 10+ minutes on CPU; the fast tests cover the rest)."""
    env = cls(horizon=2)
    reset = jax.jit(env.reset)
    state = stack(*[reset(k) for k in jax.random.split(jax.random.PRNGKey(0), 2)])
    step = jax.jit(jax.vmap(env.step))
    actions = jnp.array([[1.0, 0.0, 0.0, 1.0], [-1.0, 0.0, 0.0, -1.0]])
    first = step(state, actions)
    assert first.obs.shape == (2, env.observation_size) and np.all(np.asarray(first.done) == 0)
    dx = first.obs[:, EEF][:, 0] - state.obs[:, EEF][:, 0]
    assert dx[0] > 0.005 and dx[1] < -0.005
    second = step(first, actions)
    assert np.all(np.asarray(second.truncated) == 1) and np.all(np.asarray(second.info["steps"]) == 0)
    assert np.all(np.abs(np.asarray(second.info["final_obs"] - second.obs)).max(1) > 1e-4)


def test_physics_config_parses_overrides_and_keeps_the_20hz_control_step():
    from envs.scene import PhysicsConfig

    config = PhysicsConfig.parse("timestep=0.002,substeps=25,iterations=10", engine="mujoco")
    assert (config.timestep, config.substeps, config.iterations) == (0.002, 25, 10)
    assert PhysicsConfig.parse("", engine="mujoco") == PhysicsConfig()
    with pytest.raises(ValueError, match="20 Hz"):
        PhysicsConfig.parse("timestep=0.004,substeps=10", engine="mjx")
    with pytest.raises(ValueError, match="field one of timestep"):
        PhysicsConfig.parse("dt=0.001", engine="mjx")
    with pytest.raises(ValueError, match="solver must be one of"):
        PhysicsConfig(solver="pgs")


@pytest.mark.timeout(1800)  # compiling the unrolled solver at the default iterations takes minutes on a CPU
@pytest.mark.parametrize("physics", [pytest.param("iterations=2,ls_iterations=2", id="small"),
                                     pytest.param("", id="default", marks=pytest.mark.slow)])
def test_unrolled_solver_equals_mjx_solve_and_has_no_data_dependent_loop(lift, physics):
    """envs.solver.solve: MJX's result bit for bit on a Lift state in contact (the cube on the table), with no
    while loop or cond left in the solver (what lets a GPU run a physics step without waiting for the host). The
    small case unrolls two solver iterations of two line-search trips each: the same code at a size that compiles
    faster. The state is the module's compiled step's (its constraint rows are those of the step's last substep):
    both solvers get the same input, and no third MJX pipeline is compiled for it."""
    from mujoco import mjx

    from envs import solver

    m = Lift(physics=scene.PhysicsConfig.parse(physics, engine="mjx")).model
    start = lift["reset_to"](lift["qpos"], lift["qvel"], jax.random.PRNGKey(0))
    d = lift["step"](start, jnp.zeros(4)).pipeline_state
    ref, out = jax.jit(mjx.solve)(m, d), jax.jit(solver.solve)(m, d)
    assert float(jnp.abs(ref.qfrc_constraint).max()) > 0  # the solver had constraints to solve
    for field in ("qacc", "qfrc_constraint"):
        np.testing.assert_array_equal(np.asarray(getattr(out, field)), np.asarray(getattr(ref, field)))
    text = str(jax.make_jaxpr(solver.solve)(m, d))
    assert " while[" not in text and " cond[" not in text
    assert " while[" in str(jax.make_jaxpr(mjx.solve)(m, d))  # what it replaces


def test_unrolled_physics_is_a_physics_override():
    from envs.scene import PhysicsConfig

    assert (PhysicsConfig.parse("unrolled=1", engine="mjx").unrolled
            and not PhysicsConfig.parse("unrolled=false", engine="mjx").unrolled)
    with pytest.raises(ValueError, match="bad physics override"):
        PhysicsConfig.parse("unrolled=maybe", engine="mjx")


def test_each_engine_simulates_at_its_own_defaults_and_overrides_go_over_them(lift):
    """MJX's line search passes the fidelity gates at 8 trips, C MuJoCo's needs 50 (docs/design.md, "Physics
    defaults"): an MJX env built without physics takes MJX's, a native env C MuJoCo's, and an override of either
    engine's defaults is kept as given."""
    from envs import make
    from envs.scene import ENGINE_DEFAULTS, PhysicsConfig

    assert ENGINE_DEFAULTS["mjx"] == {"ls_iterations": 8} and ENGINE_DEFAULTS["mujoco"] == {}
    assert lift["env"].config.physics == PhysicsConfig.for_engine("mjx") == PhysicsConfig(ls_iterations=8)
    assert lift["env"].model.opt.ls_iterations == 8  # what MJX steps with
    native = make("Lift", backend="mujoco")
    assert native.task.config.physics == PhysicsConfig.for_engine("mujoco") == PhysicsConfig()
    assert native.task.mj_model.opt.ls_iterations == 50
    assert PhysicsConfig.parse("ls_iterations=50", engine="mjx") == PhysicsConfig()
    assert PhysicsConfig.parse("iterations=20", engine="mjx") == PhysicsConfig(iterations=20, ls_iterations=8)
    assert Lift(physics=PhysicsConfig()).config.physics.ls_iterations == 50  # one given whole is kept whole
    with pytest.raises(ValueError, match="unknown engine 'robosuite'; valid: mujoco, mjx"):
        PhysicsConfig.for_engine("robosuite")
