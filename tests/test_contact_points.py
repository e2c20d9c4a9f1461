"""MJX's contact points of box and mesh pairs against C MuJoCo's (envs.contact_points)."""
import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import collision_driver

from envs import contact_points, make, scene

# Three shapes resting on a ground box, each slightly pressed in: a box on an edge (C MuJoCo: 2 points), a cube
# mesh on a corner (1 point), a box flat on a face (4 points).
_CUBE = " ".join(f"{x} {y} {z}" for z in (-.02, .02) for y in (-.02, .02) for x in (-.02, .02))
SHAPES = f"""<mujoco><asset><mesh name="cube" vertex="{_CUBE}"/></asset><worldbody>
  <geom name="ground" type="box" size="0.5 0.5 0.05" pos="0 0 -0.05"/>
  <body pos="0 0 0.0273" euler="45 0 0"><freejoint/><geom name="edge_box" type="box" size="0.02 0.02 0.02"/></body>
  <body pos="0.2 0 0.0335" euler="45 35.26 0"><freejoint/><geom name="corner_mesh" type="mesh" mesh="cube"/></body>
  <body pos="-0.2 0 0.0195"><freejoint/><geom name="flat_box" type="box" size="0.02 0.02 0.02"/></body>
</worldbody></mujoco>"""


def _points(model, geom1, geom2, dist, pos) -> dict[str, np.ndarray]:
    """The contact positions (dist < 0) of each shape with the ground, by the shape's name."""
    points = {}
    for g1, g2, d, p in zip(geom1, geom2, dist, pos):
        if d < 0:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g2 if g1 == 0 else g1))
            points.setdefault(name, []).append(p)
    return {name: np.array(p) for name, p in points.items()}


@pytest.fixture(scope="module")
def shapes():
    """(model, C MuJoCo's points, MJX's points per setting)."""
    model = mujoco.MjModel.from_xml_string(SHAPES)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    c = data.contact
    c_points = _points(model, c.geom1, c.geom2, c.dist, c.pos)
    mjx_points = {}
    for setting in scene.CONTACT_POINTS:
        with contact_points.contact_points(setting):
            con = jax.jit(mjx.forward)(mjx.put_model(model), mjx.put_data(model, data))._impl.contact
        mjx_points[setting] = _points(model, *map(np.asarray, (con.geom1, con.geom2, con.dist, con.pos)))
    return model, c_points, mjx_points


def test_c_mujoco_points_make_what_c_mujoco_makes(shapes):
    _, c_points, mjx_points = shapes
    assert {name: len(p) for name, p in c_points.items()} == {"edge_box": 2, "corner_mesh": 1, "flat_box": 4}
    for name, points in c_points.items():
        ours = mjx_points["mujoco"][name]
        assert len(ours) == len(points), name
        # each of C's points has one of ours within 1 mm (the engines place a point at slightly different depths)
        gaps = np.linalg.norm(points[:, None] - ours[None], axis=-1).min(axis=1)
        assert gaps.max() < 1e-3, (name, gaps)


def test_mjx_own_points_repeat_and_spread(shapes):
    """Why the setting exists: MJX's own colliders make four points for the edge and the corner."""
    _, c_points, mjx_points = shapes
    assert len(mjx_points["mjx"]["edge_box"]) == 4 and len(mjx_points["mjx"]["corner_mesh"]) == 4
    assert len(mjx_points["mjx"]["flat_box"]) == len(c_points["flat_box"])


def test_the_swap_is_undone_on_exit_and_on_error():
    table = collision_driver._COLLISION_FUNC
    before = dict(table)
    with pytest.raises(RuntimeError):
        with contact_points.mujoco_points():
            assert table[contact_points.BOX_PAIR] is not before[contact_points.BOX_PAIR]
            raise RuntimeError("inside")
    assert table == before


def test_env_traces_with_its_setting():
    """A Lift env of "mujoco" points sizes fewer contact rows than one of MJX's own (one row per mesh pair)."""
    rows = {}
    for setting in scene.CONTACT_POINTS:
        env = make("Lift", backend="mjx", physics=scene.PhysicsConfig(contact_points=setting))
        state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
        rows[setting] = state.pipeline_state._impl.contact.dist.shape[0]
    assert rows["mujoco"] < rows["mjx"]
    assert collision_driver._COLLISION_FUNC[contact_points.BOX_PAIR].ncon == 4  # MJX's own again outside


def test_bad_setting_is_refused():
    with pytest.raises(ValueError, match="contact_points must be one of"):
        scene.PhysicsConfig(contact_points="manifold")
