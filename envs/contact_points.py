"""MJX's contact points of box and mesh pairs reduced to the points C MuJoCo makes.

Two MJX colliders make more points than C MuJoCo (and so robosuite) does at the states of Lift and Door
(``benchmarks.contacts``, at robosuite's own states along its episodes):
- a convex mesh with a box or a mesh (``convex_convex``): a four-point manifold, three or four distinct points
  spread over ~1.5 cm where a robosuite finger touches the cube, where C MuJoCo makes one point, the deepest of
  MJX's (the same depth and normal);
- two boxes (``box_box``): always four points, which are C MuJoCo's points with one of them repeated (a finger pad
  on the cube or on the door's handle: C's two points, one of them twice or three times in MJX, equal to ~1e-7 m),
  so that one point pressed two or three times as stiffly.
Those extra points held the cube otherwise than robosuite's fingers: a policy learned in robosuite lost its
highest lifts on MJX (docs/design.md, "Task-level fidelity"). ``mujoco_points()`` swaps MJX's colliders of those
pairs for ones that keep the deepest point of a mesh pair (one contact row per pair instead of four) and only the
distinct points of a box pair (a repeat gets MJX's "no contact" distance, as a missed point has).

MJX picks a pair's collider from a module table by geom types when it sizes the contact arrays (``make_data``,
``make_constraint``) and when it collides (``fwd_position``); the swap holds while the context is entered, so an
env enters it around everything it traces (compiled steps keep what they were traced with) and MJX's table is
restored for every other model.
"""
from __future__ import annotations

import contextlib

import jax.numpy as jnp
from mujoco.mjx._src import collision_driver
from mujoco.mjx._src.types import GeomType

MESH_PAIRS = ((GeomType.BOX, GeomType.MESH), (GeomType.MESH, GeomType.MESH))
BOX_PAIR = (GeomType.BOX, GeomType.BOX)
_NO_CONTACT = jnp.finfo(jnp.float32).max  # the distance MJX's colliders give a point that is not a contact
_SAME_POINT = 1e-6  # m: two points of a pair closer than this are one point


def deepest_point(collide):
    """``collide`` (an MJX collider of ``ncon`` points a pair) keeping each pair's deepest point only."""
    ncon = collide.ncon

    def one(m, d, key, geom):
        dist, pos, frame = collide(m, d, key, geom)  # pair-major: pair i owns rows i*ncon ... i*ncon + ncon - 1
        pairs = geom.shape[0]
        rows = jnp.arange(pairs) * ncon + jnp.argmin(dist.reshape(pairs, ncon), axis=1)
        return dist[rows], pos[rows], frame[rows]

    one.ncon = 1
    return one


def distinct_points(collide):
    """``collide`` with every point that repeats an earlier point of its pair turned into no contact."""
    ncon = collide.ncon

    def distinct(m, d, key, geom):
        dist, pos, frame = collide(m, d, key, geom)
        points = pos.reshape(-1, ncon, 3)
        # [pair, point, other point]; MJX's repeats agree to ~1e-7 m (float rounding), distinct points are mm apart
        same = jnp.linalg.norm(points[:, :, None, :] - points[:, None, :, :], axis=-1) < _SAME_POINT
        repeat = jnp.any(jnp.tril(same, k=-1), axis=-1).reshape(-1)  # equals a point before it
        return jnp.where(repeat, _NO_CONTACT, dist), pos, frame

    distinct.ncon = ncon
    return distinct


_MUJOCO_POINTS = {**{types: deepest_point(collision_driver._COLLISION_FUNC[types]) for types in MESH_PAIRS},
                  BOX_PAIR: distinct_points(collision_driver._COLLISION_FUNC[BOX_PAIR])}


@contextlib.contextmanager
def mujoco_points():
    """While entered, MJX collides mesh and box pairs with C MuJoCo's points (above); its own on exit."""
    table = collision_driver._COLLISION_FUNC
    saved = {types: table[types] for types in _MUJOCO_POINTS}
    table.update(_MUJOCO_POINTS)
    try:
        yield
    finally:
        table.update(saved)


def contact_points(setting: str):
    """The context an MJX env of ``PhysicsConfig.contact_points`` traces under: "mujoco" (C MuJoCo's points)
    or "mjx" (MJX's own)."""
    return mujoco_points() if setting == "mujoco" else contextlib.nullcontext()
