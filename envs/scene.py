"""robosuite's task MJCF -> a compiled MuJoCo model that MJX can step fast (the collision diet).

The scene is taken from the installed robosuite package at run time (``robosuite.make(...)``,
``model.get_xml()``), parsed with ``mujoco.MjSpec`` and transformed by a table of edits
(``LIFT_DIET``/``DOOR_DIET``) plus ``build_model``. Every change is listed in docs/scene_diet.md.
The joint, actuator and site layout is untouched, so qpos/qvel/ctrl are interchangeable with robosuite's.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any

import mujoco
import numpy as np

# Contact bitmasks. MuJoCo tests (contype_a & conaffinity_b) | (contype_b & conaffinity_a), so with
# these bits the only candidate pairs are gripper-object, gripper-table, object-table, object-floor and
# latch-frame.
GRIPPER = dict(contype=2, conaffinity=0)
OBJECT = dict(contype=1, conaffinity=2)      # a free object (the cube): touches gripper and table
FIXTURE = dict(contype=0, conaffinity=2)     # door parts: touched by the gripper only
LATCH = dict(contype=0, conaffinity=2 | 4)   # latch parts: gripper, and the frame post that locks them
# The latch tip keeps its cylinder's shape (a box's corners would catch on the post after the handle has cleared it)
# as a prism, a convex mesh, which MJX collides exactly; a cylinder it collides with the capsule post only
# approximately, missing the rim pressed on it. It meets the frame post (a capsule) only. What each shape did:
# docs/scene_diet.md (edit 8) and docs/design.md, "Task-level fidelity".
LATCH_TIP = dict(contype=0, conaffinity=4)
# Sides of the latch tip's prism, its vertices on robosuite's cylinder rim: one sits where the rim meets the post at
# robosuite's start 0, so that there the prism is the cylinder's distance from the post; between vertices it lies
# just inside the rim.
LATCH_TIP_SIDES = 16
# The handle base (a cylinder the hand and fingers press on) as a prism too: as a capsule its rounded ends pressed the
# hand otherwise than robosuite's flat ones (Door's seed-0 policy 73.1 on C MuJoCo, 79.4 as the prism, robosuite's
# 88.5; docs/design.md, "Task-level fidelity").
HANDLE_BASE_SIDES = 16
FRAME = dict(contype=4, conaffinity=0)
TABLE = dict(contype=0, conaffinity=1 | 2)
FLOOR = dict(contype=0, conaffinity=1)       # robosuite's arena plane at z = 0, for objects (the arm cannot reach it)



@dataclasses.dataclass(frozen=True)
class GeomEdit:
    """One kept collision geom. Geoms not named in a diet are deleted (visual ones included).

    Fields:
      name: geom name in robosuite's compiled scene.
      bits: contype/conaffinity dict (one of the constants above).
      shape: ``None`` keeps the geom's type and size (a mesh its mesh); a cylinder's shape can be replaced, since
        MJX cannot collide cylinders with boxes and collides them with capsules only approximately:
        ``("capsule", (radius, half_length))`` keeps its pose (its axis stays the capsule's), ``("prism",
        (sides,))`` makes it a convex mesh, the prism whose ``sides``-gon ends have their vertices on the
        cylinder's end circles.
    """

    name: str
    bits: dict[str, int]
    shape: tuple[str, tuple[float, ...]] | None = None


# The hand and fingers keep robosuite's convex meshes (102 and 18 vertices): as a capsule and two boxes they
# pressed and hooked the door's handle otherwise than robosuite's, and Door's learned policies scored 28% off
# (docs/scene_diet.md).
_GRIPPER_GEOMS = (
    GeomEdit("gripper0_right_hand_collision", GRIPPER),
    GeomEdit("gripper0_right_finger1_pad_collision", GRIPPER),
    GeomEdit("gripper0_right_finger2_pad_collision", GRIPPER),
    GeomEdit("gripper0_right_finger1_collision", GRIPPER),
    GeomEdit("gripper0_right_finger2_collision", GRIPPER),
    GeomEdit("table_collision", TABLE),
    GeomEdit("floor", FLOOR),
)
LIFT_DIET = _GRIPPER_GEOMS + (GeomEdit("cube_g0", OBJECT),)
DOOR_DIET = _GRIPPER_GEOMS + (
    GeomEdit("Door_panel", FIXTURE),
    GeomEdit("Door_handle", FIXTURE),
    GeomEdit("Door_handle_base", FIXTURE, shape=("prism", (HANDLE_BASE_SIDES,))),
    GeomEdit("Door_latch", LATCH),
    GeomEdit("Door_latch_tip", LATCH_TIP, shape=("prism", (LATCH_TIP_SIDES,))),
    GeomEdit("Door_l_frame", FRAME, shape=("capsule", (0.03, 0.3))),
)
DIETS = {"Lift": LIFT_DIET, "Door": DOOR_DIET}
CONTROL_DT = 0.05  # s: robosuite's 20 Hz control


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """Simulation settings of the scene on MJX and C MuJoCo. The field defaults are C MuJoCo's; ``for_engine`` gives
    each engine's (``ENGINE_DEFAULTS``): each passes the task-level fidelity gates on its engine.

    Fields:
      timestep: physics step in seconds (robosuite: 0.002).
      substeps: physics steps per control step (robosuite at 20 Hz: 25).
      solver: "newton" or "cg" (those MJX's JAX backend supports).
      iterations: constraint solver iterations (robosuite: 100). 10, with 50 line-search iterations, is the
        cheapest setting that passes the task-level fidelity gates on C MuJoCo (``envs.fidelity``): the solves
        converge within 10 there, so 10 and 100 step alike. What fewer do: docs/design.md, "Physics defaults".
      ls_iterations: line-search iterations per solver iteration (robosuite: 50; MJX's default 8). MJX runs them
        as a fixed-length scan, all of them under vmap, so they are most of the solver's cost on a GPU.
      tolerance: solver early-exit tolerance (robosuite: 1e-8).
      cone: friction cone, "elliptic" (robosuite) or "pyramidal".
      unrolled: run the constraint solver with every iteration and line-search trip taken, unrolled, converged
        values kept by selects (``envs.solver``): the same result, no data-dependent loop or branch, so a GPU
        never waits for the host inside a physics step; longer to compile.
      cube_half_size: Lift cube half-size in m. robosuite re-samples it from U[0.020, 0.022] at every hard
        reset; MJX needs one model, so the midpoint is used (mass and inertia follow at density 1000).
      matmul_precision: JAX matmul precision the physics and the controller are traced with. "highest" is float32
        throughout; "default" lets an Ampere or Hopper GPU round every matmul's inputs to TF32 (10 mantissa
        bits), which C MuJoCo never does and a contact solver does not tolerate (docs/design.md, "Physics precision
        and diverged states"). The learners keep JAX's default either way.
      max_speed: a step whose state has any |qvel| above this (m/s or rad/s) or any non-finite qpos/qvel has
        diverged: the env restarts and reports ``metrics["diverged"] = 1`` (C MuJoCo resets at 1e10; the Panda's
        joints are limited to ~2.6 rad/s, so 100 is far beyond any sound state of these scenes).
      collision: "diet", the collision geoms of ``DIETS`` (what MJX can step fast; docs/scene_diet.md), or
        "robosuite", every collision geom of robosuite's scene with its own shape and contact bits, for measuring
        what the diet changes (C MuJoCo only: MJX does not collide robosuite's cylinders with boxes).
      contact_points: the points MJX's contacts of box and mesh pairs keep: "mujoco", those C MuJoCo (and so
        robosuite) makes, a mesh pair's deepest point and a box pair's distinct points; "mjx", MJX's own four a
        pair, which held the cube otherwise than robosuite's fingers (``envs.contact_points``). C MuJoCo's
        backend makes its own points either way.
    """

    timestep: float = 0.002
    substeps: int = 25
    solver: str = "newton"
    iterations: int = 10
    ls_iterations: int = 50
    tolerance: float = 1e-8
    cone: str = "elliptic"
    cube_half_size: float = 0.021
    unrolled: bool = False
    matmul_precision: str = "highest"
    max_speed: float = 100.0
    collision: str = "diet"
    contact_points: str = "mujoco"

    def __post_init__(self):
        control_dt = self.timestep * self.substeps
        if self.timestep <= 0 or self.substeps < 1 or abs(control_dt - CONTROL_DT) > 1e-9:
            raise ValueError(f"timestep × substeps must be the 20 Hz control step ({CONTROL_DT} s) the tasks and "
                             f"the controller assume; got {self.timestep} × {self.substeps}")
        if self.solver not in _SOLVERS or self.cone not in _CONES:
            raise ValueError(f"solver must be one of {sorted(_SOLVERS)} and cone one of {sorted(_CONES)}; got "
                             f"{self.solver!r}, {self.cone!r}")
        if self.matmul_precision not in _PRECISIONS:
            raise ValueError(f"matmul_precision must be one of {_PRECISIONS}; got {self.matmul_precision!r}")
        if not self.max_speed > 0:
            raise ValueError(f"max_speed must be > 0; got {self.max_speed}")
        if self.collision not in COLLISION_SETS:
            raise ValueError(f"collision must be one of {COLLISION_SETS}; got {self.collision!r}")
        if self.contact_points not in CONTACT_POINTS:
            raise ValueError(f"contact_points must be one of {CONTACT_POINTS}; got {self.contact_points!r}")
        if self.iterations < 1 or self.ls_iterations < 1:
            raise ValueError(f"iterations and ls_iterations must be >= 1; got {self.iterations}, "
                             f"{self.ls_iterations}")

    @classmethod
    def for_engine(cls, engine: str, **fields) -> "PhysicsConfig":
        """The config ``engine`` ("mjx" | "mujoco") simulates with by default (``ENGINE_DEFAULTS`` over the field
        defaults above), with ``fields`` over it."""
        if engine not in ENGINE_DEFAULTS:
            raise ValueError(f"unknown engine {engine!r}; valid: {', '.join(ENGINE_DEFAULTS)}")
        return cls(**{**ENGINE_DEFAULTS[engine], **fields})

    @classmethod
    def parse(cls, overrides: str, *, engine: str) -> "PhysicsConfig":
        """A config from ``"field=value,..."`` overrides of ``engine``'s defaults ("" is its default config)."""
        types = {f.name: type(getattr(cls(), f.name)) for f in dataclasses.fields(cls)}
        values = {}
        for item in filter(None, overrides.split(",")):
            name, _, value = item.partition("=")
            try:
                if types.get(name) is bool and value.lower() not in ("0", "1", "true", "false"):
                    raise ValueError(value)
                values[name] = value.lower() in ("1", "true") if types.get(name) is bool else types[name](value)
            except (KeyError, ValueError):
                raise ValueError(f"bad physics override {item!r}: use field=value with field one of "
                                 f"{', '.join(types)}") from None
        return cls.for_engine(engine, **values)


# Where an engine's default differs from the field defaults of PhysicsConfig (C MuJoCo's): the cheapest setting that
# passes every task-level fidelity gate on that engine (``envs.fidelity``). MJX's line search passes them at 8 trips,
# which halves its step on a GPU; C MuJoCo's throws the cube there (docs/design.md, "Physics defaults").
ENGINE_DEFAULTS = {"mujoco": {}, "mjx": {"ls_iterations": 8}}
_PRECISIONS = ("highest", "high", "default")
COLLISION_SETS = ("diet", "robosuite")
CONTACT_POINTS = ("mujoco", "mjx")
_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}


@functools.lru_cache(maxsize=None)
def robosuite_task(task: str) -> Any:
    """robosuite's own Lift or Door (Panda, default controller), built once per process.

    Used for its MJCF and for the placement sampler and initial joints it is configured with; the
    controller config does not change the scene.
    """
    import robosuite  # heavy and chatty: imported only when a scene is built

    if task not in DIETS:
        raise ValueError(f"unknown task {task!r}; choose one of {sorted(DIETS)}")
    return robosuite.make(task, robots="Panda", has_renderer=False, has_offscreen_renderer=False,
                          use_camera_obs=False, reward_shaping=True, control_freq=20, horizon=500)


def _mat(quat: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, dtype=np.float64))
    return out.reshape(3, 3)


def _quat_z_to(axis: np.ndarray) -> np.ndarray:
    """Quaternion rotating the local z axis onto ``axis``."""
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, np.asarray(axis, dtype=np.float64))
    return quat


def _apply(spec: mujoco.MjSpec, original: mujoco.MjModel, edit: GeomEdit) -> None:
    geom = spec.geom(edit.name)
    if geom is None:
        raise ValueError(f"robosuite's scene has no geom {edit.name!r}: the diet table in envs/scene.py "
                         "no longer matches the installed robosuite; update it")
    geom.contype, geom.conaffinity = edit.bits["contype"], edit.bits["conaffinity"]
    geom.material = ""
    if edit.shape is None:
        return
    kind, size = edit.shape
    gid = mujoco.mj_name2id(original, mujoco.mjtObj.mjOBJ_GEOM, edit.name)
    if original.geom_type[gid] != mujoco.mjtGeom.mjGEOM_CYLINDER:
        raise ValueError(f"geom {edit.name!r} is not a cylinder; a shape edit replaces cylinders only")
    geom.pos, geom.quat = original.geom_pos[gid], original.geom_quat[gid]
    geom.fromto = np.full(6, np.nan)  # the pose is given by pos/quat now
    if kind == "capsule":
        geom.type, geom.size = mujoco.mjtGeom.mjGEOM_CAPSULE, [*size, 0.0]
        return
    radius, half = original.geom_size[gid][:2]
    angles = 2 * np.pi * np.arange(size[0]) / size[0]
    rim = np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1)
    ends = [np.column_stack([rim, np.full(size[0], z)]) for z in (-half, half)]
    mesh = spec.add_mesh(name=f"{edit.name}_prism", uservert=np.concatenate(ends).ravel().tolist())
    geom.type, geom.meshname = mujoco.mjtGeom.mjGEOM_MESH, mesh.name


def build_model(task: str, physics: PhysicsConfig = PhysicsConfig()) -> mujoco.MjModel:
    """Compile robosuite's ``task`` scene with ``physics``'s collision set (the diet by default) and settings."""
    xml = robosuite_task(task).model.get_xml()
    original = mujoco.MjSpec.from_string(xml).compile()
    spec = mujoco.MjSpec.from_string(xml)

    # Freeze every body's inertia at robosuite's values, so deleting or reshaping geoms changes no dynamics.
    for body in spec.bodies[1:]:
        bid = mujoco.mj_name2id(original, mujoco.mjtObj.mjOBJ_BODY, body.name)
        body.explicitinertial = True
        body.mass, body.ipos, body.iquat = original.body_mass[bid], original.body_ipos[bid], original.body_iquat[bid]
        body.inertia = original.body_inertia[bid]

    diet = {edit.name: edit for edit in DIETS[task]}
    meshes = list(spec.meshes)  # robosuite's, before the diet adds any
    for geom in list(spec.geoms):
        if physics.collision == "robosuite" and (geom.contype or geom.conaffinity):
            geom.material = ""
        elif physics.collision == "diet" and geom.name in diet:
            _apply(spec, original, diet[geom.name])
        else:
            spec.delete(geom)
    kept = {geom.meshname for geom in spec.geoms if geom.type == mujoco.mjtGeom.mjGEOM_MESH}
    # sensors are unused; textures, materials and the other meshes only served deleted geoms
    for element in [*spec.sensors, *spec.materials, *spec.textures, *(m for m in meshes if m.name not in kept)]:
        spec.delete(element)

    if task == "Lift":
        _set_cube(spec, physics.cube_half_size)

    opt = spec.option
    opt.timestep = physics.timestep
    # robosuite's air (density 1.2, viscosity 2e-5) stays: without it the hand sliding on the door panel parts
    # from robosuite's within a few steps and Door's learned policies do not transfer (docs/design.md)
    if physics.solver not in _SOLVERS or physics.cone not in _CONES:
        raise ValueError(f"solver must be one of {sorted(_SOLVERS)} and cone one of {sorted(_CONES)}")
    opt.solver, opt.cone = _SOLVERS[physics.solver], _CONES[physics.cone]
    opt.iterations, opt.ls_iterations, opt.tolerance = physics.iterations, physics.ls_iterations, physics.tolerance
    opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    model = spec.compile()
    _check_layout(original, model)
    return model


def _set_cube(spec: mujoco.MjSpec, half: float) -> None:
    """A cube of half-size ``half`` at robosuite's density 1000 (BoxObject's default)."""
    spec.geom("cube_g0").size = [half] * 3
    body = spec.body("cube_main")
    body.mass = 1000.0 * (2 * half) ** 3
    body.inertia = [body.mass * (2 * half) ** 2 / 6] * 3
    body.ipos, body.iquat = [0, 0, 0], [1, 0, 0, 0]


def _check_layout(original: mujoco.MjModel, model: mujoco.MjModel) -> None:
    """The diet must leave robosuite's state and control layout intact."""
    for field in ("nq", "nv", "nu", "njnt", "nbody", "nsite"):
        if getattr(original, field) != getattr(model, field):
            raise AssertionError(f"the collision diet changed {field}: the scene no longer matches robosuite's layout")
    names = lambda m, obj, n: [mujoco.mj_id2name(m, obj, i) for i in range(n)]
    for obj, n in ((mujoco.mjtObj.mjOBJ_JOINT, model.njnt), (mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu),
                   (mujoco.mjtObj.mjOBJ_SITE, model.nsite), (mujoco.mjtObj.mjOBJ_BODY, model.nbody)):
        if names(original, obj, n) != names(model, obj, n):
            raise AssertionError(f"the collision diet reordered {obj.name}: ids no longer match robosuite's")
