"""envs.osc against robosuite 1.5.1's own OSC_POSITION and grip on C-MuJoCo states (no MJX compile)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import osc

robosuite = pytest.importorskip("robosuite")


def _osc_lift():
    """robosuite Lift with OSC_POSITION set as docs/design.md says (BASIC composite, right arm replaced)."""
    from robosuite.controllers import load_composite_controller_config, load_part_controller_config

    config = load_composite_controller_config(controller="BASIC", robot="Panda")
    arm = load_part_controller_config(default_controller="OSC_POSITION")
    arm["gripper"] = config["body_parts"]["right"]["gripper"]
    config["body_parts"]["right"] = arm
    return robosuite.make("Lift", robots="Panda", controller_configs=config, has_renderer=False,
                          has_offscreen_renderer=False, use_camera_obs=False, reward_shaping=True,
                          control_freq=20, horizon=500)


@pytest.fixture(scope="module")
def moving_env():
    """A robosuite Lift a few random steps after reset, so that joint velocities are non-zero."""
    np.random.seed(0)
    env = _osc_lift()
    env.reset()
    for _ in range(5):
        env.step(np.random.uniform(-1, 1, 4))
    return env


@pytest.mark.parametrize("action", [[0.0, 0.0, 0.0], [1.0, -0.4, 0.7], [-3.0, 2.0, 0.2]])
def test_arm_torques_match_robosuite(moving_env, action):
    env, action = moving_env, np.array(action)
    robot = env.robots[0]
    ctrl = robot.composite_controller.part_controllers["right"]
    env.sim.forward()
    robot.composite_controller.update_state()
    ctrl.update(force=True)
    base_mat = env.sim.data.get_site_xmat("robot0_right_center")
    ctrl.set_goal(action)
    expected = ctrl.run_controller()  # robosuite clips to the ctrl range only afterwards, in Robot.control

    cfg = osc.OscConfig()
    with jax.enable_x64(True):
        goal_pos, goal_mat = osc.set_goal(jnp.asarray(action), ctrl.ref_pos, ctrl.ref_ori_mat, base_mat, cfg)
        torques = osc.arm_torques(
            mass=ctrl.mass_matrix, jac_pos=ctrl.J_pos, jac_ori=ctrl.J_ori,
            bias=env.sim.data.qfrc_bias[ctrl.qvel_index], joint_pos=ctrl.joint_pos, joint_vel=ctrl.joint_vel,
            eef_pos=ctrl.ref_pos, eef_mat=ctrl.ref_ori_mat, goal_pos=goal_pos, goal_mat=goal_mat,
            initial_joint=ctrl.initial_joint, cfg=cfg)
        np.testing.assert_allclose(goal_pos, ctrl.origin_pos + ctrl.origin_ori @ ctrl.goal_pos, atol=1e-12)
        np.testing.assert_allclose(np.asarray(torques), expected, rtol=1e-6, atol=1e-6)
    assert np.abs(expected - np.asarray(ctrl.torque_compensation)).max() > 1e-3  # the test is not vacuous


def test_orientation_error_is_zero_for_equal_and_axis_for_small_rotation():
    angle = 1e-3
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    np.testing.assert_allclose(osc.orientation_error(jnp.eye(3), jnp.eye(3)), 0.0, atol=1e-7)
    np.testing.assert_allclose(osc.orientation_error(jnp.asarray(rot, jnp.float32), jnp.eye(3)),
                               [0, 0, angle], atol=1e-6)


def test_grip_matches_panda_gripper_and_simple_grip():
    from robosuite.models.grippers.panda_gripper import PandaGripper

    gripper = PandaGripper(idn=0)
    gripper.current_action = np.zeros(2)
    ctrl_range = np.array([[0.0, 0.04], [-0.04, 0.0]])  # Panda finger actuators
    command = jnp.zeros(2)
    for a in [1.0, 0.3, 0.0, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, -0.2]:
        expected = gripper.format_action(np.array([a]))
        command = osc.grip_command(command, jnp.asarray(a), osc.OscConfig())
        np.testing.assert_allclose(command, expected, atol=1e-6)
    np.testing.assert_allclose(osc.grip_ctrl(jnp.array([-1.0, 1.0]), ctrl_range), [0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(osc.grip_ctrl(jnp.array([1.0, -1.0]), ctrl_range), [0.04, -0.04], atol=1e-7)


@pytest.mark.parametrize("n", [3, 6, 7])
def test_spd_inverse_equals_numpy_inverse_and_is_finite_when_singular(n):
    rng = np.random.default_rng(n)
    for _ in range(5):
        basis = rng.normal(size=(n, n))
        a = basis @ basis.T + 1e-2 * np.eye(n)  # SPD, condition numbers up to ~1e4
        expected = np.linalg.inv(a)
        with jax.enable_x64(True):
            np.testing.assert_allclose(osc.spd_inverse(jnp.asarray(a)), expected, rtol=1e-9, atol=1e-9)
        scale = np.abs(expected).max()
        np.testing.assert_allclose(osc.spd_inverse(jnp.asarray(a, jnp.float32)) / scale, expected / scale,
                                   atol=2e-3)
    singular = np.outer(np.arange(1.0, n + 1), np.arange(1.0, n + 1))  # rank 1
    assert np.isfinite(np.asarray(osc.spd_inverse(jnp.asarray(singular, jnp.float32)))).all()


def test_spd_inverse_of_a_near_singular_matrix_is_bounded_in_float32():
    """A condition number of 1e9 (an arm at a singular pose): float32 factors it into garbage; the damped inverse
    stays finite and below 1 / (CONDITIONING * the largest diagonal entry), and inverts the well-conditioned
    directions."""
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    a = (q * np.array([1e-9, 0.02, 0.07, 0.2, 1.0, 1.6])) @ q.T
    inverse = np.asarray(osc.spd_inverse(jnp.asarray(a, jnp.float32)), np.float64)
    assert np.isfinite(inverse).all()
    bound = 1.0 / (osc.CONDITIONING * np.abs(np.diagonal(a)).max())
    assert np.abs(inverse).max() <= 1.01 * bound
    well = q[:, 1:]  # the directions with eigenvalues >= 0.02
    np.testing.assert_allclose(well.T @ inverse @ a @ well, np.eye(5), atol=1e-2)
