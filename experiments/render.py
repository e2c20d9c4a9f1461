"""Videos and stills of a trained policy, rendered headless with MuJoCo.

    python -m experiments.render runs/lift --out lift.mp4                     # first algorithm, first seed
    python -m experiments.render runs/lift --algo td3 --seed 1 --episodes 3 --out td3.mp4
    python -m experiments.render runs/lift/policies/dspear_seed0.policy --still lift.png --steps 60

SOURCE is a run directory (the policies it wrote at its last checkpoint, ``experiments.rundir``; ``--algo`` picks a
label of the run, ``--seed`` one of its seeds) or a ``.policy`` file (``dspear_jax.policy``). Each episode starts
from the reset ``experiments.evaluate`` uses for that seed's episode e (key ``PRNGKey(10_000 * seed + e)``,
``dspear_jax.episodes.evaluation_keys``) and is played as it plays it (``dspear_jax.episodes.play``), so with the
robosuite backend and ``--steps 500`` the video shows exactly the episodes of the robosuite evaluation; the policy
acts deterministically.

Backends: ``robosuite`` (default) steps robosuite 1.5.1 itself and renders its own scene; ``mjx`` steps the MJX
re-creation (jitted: minutes of compilation on a CPU) and renders the MJX state's qpos/qvel (``mj_forward``) in
robosuite's full visual scene (same joint layout, Door's placement and Lift's cube size applied), or with
``--scene collision`` in the dieted collision scene MJX actually simulates (``envs.scene``).

Outputs: ``--out FILE.mp4`` (imageio + imageio-ffmpeg if installed: H.264; else OpenCV, a robosuite
dependency: MPEG-4 part 2 "mp4v", which VLC/ffmpeg/most players show but some browsers do not), ``--out
FILE.gif`` (Pillow), ``--still FILE.png`` (one frame, ``--still-step``). Existing files are kept unless
``--overwrite``. Rendering uses EGL (``MUJOCO_GL=egl`` unless set): no display needed, a CPU with Mesa will do.
"""
from __future__ import annotations

import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported (MuJoCo picks its GL backend on import)

import argparse  # noqa: E402
import collections  # noqa: E402
import copy  # noqa: E402
from typing import Callable, Iterator  # noqa: E402

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from dspear_jax import compile_cache, episodes as episodes_lib, policy as policy_lib  # noqa: E402
from experiments import rundir  # noqa: E402

BACKENDS = ("robosuite", "mjx")
SCENES = ("visual", "collision")
DEFAULT_CAMERA = "sideview"  # shows the arm, the table and the cube / door from the side (robosuite's cameras)
FPS = 20  # robosuite's 20 Hz control: real time
VIDEO_SUFFIXES = (".mp4", ".gif")


class RenderError(RuntimeError):
    """Rendering or writing failed for a reason the user can fix (reported as one line)."""


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


# ----- the policy to render ---------------------------------------------------------------------------------

def pick_policy(source: str, algo: str | None = None, seed: int | None = None) -> policy_lib.Policy:
    """The policy to render: a ``.policy`` file (``algo``/``seed``, if given, must match its meta) or one of a run
    directory's (default: its first label, first seed)."""
    if os.path.isfile(source):
        pi = policy_lib.load(source)
        for name, want in (("algorithm", algo), ("seed", seed)):
            if want is not None and pi.meta.get(name) != want:
                raise ValueError(f"{source} holds {name} {pi.meta.get(name)!r}, not {want!r} (--algo/--seed choose "
                                 "among a run directory's policies)")
        return pi
    if not os.path.isdir(source):
        raise FileNotFoundError(f"{source}: no such run directory or policy file")
    policies = rundir.read_policies(source)
    labels = list(dict.fromkeys(p.meta["algorithm"] for p in policies))
    algo = labels[0] if algo is None else algo
    seeds = [p.meta["seed"] for p in policies if p.meta["algorithm"] == algo]
    if not seeds:
        raise ValueError(f"{source} has no algorithm {algo!r}; it has: {', '.join(labels)}")
    seed = seeds[0] if seed is None else seed
    for p in policies:
        if p.meta["algorithm"] == algo and p.meta["seed"] == seed:
            return p
    raise ValueError(f"{source} has no seed {seed} of {algo}; its seeds: {', '.join(map(str, seeds))}")


# ----- rendering ----------------------------------------------------------------------------------------------

def _new_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer``, on EGL when MuJoCo was imported (by another module) before MUJOCO_GL was set."""
    from mujoco.rendering.classic import gl_context

    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    chosen = getattr(gl_context, "_MUJOCO_GL", None)
    try:
        if chosen == "" and sys.platform.startswith("linux"):
            # MuJoCo picked GLFW at import (MUJOCO_GL unset then), which needs a display: use EGL as promised. The
            # Renderer keeps the context it made, so swapping the class only for its construction suffices.
            from mujoco import egl

            saved = gl_context.GLContext
            gl_context.GLContext = egl.GLContext
            try:
                return mujoco.Renderer(model, height, width)
            finally:
                gl_context.GLContext = saved
        return mujoco.Renderer(model, height, width)
    except Exception as err:  # EGL/OSMesa/GLFW raise their own types
        raise RenderError(f"MuJoCo could not open an offscreen OpenGL context (MUJOCO_GL="
                          f"{os.environ.get('MUJOCO_GL', '')!r}): {_one_line(err)}; on a headless machine install "
                          "EGL (libegl1 + Mesa) or try MUJOCO_GL=osmesa") from None


class SceneRenderer:
    """Renders (model, data) pairs from one camera; a new model (robosuite's hard reset) gets a new GL context."""

    def __init__(self, width: int, height: int, camera: str = DEFAULT_CAMERA, scene: str = "visual"):
        if scene not in SCENES:
            raise ValueError(f"scene must be one of {SCENES}, got {scene!r}")
        if width < 1 or height < 1:
            raise ValueError(f"width and height must be >= 1, got {width}x{height}")
        self.width, self.height, self.camera = width, height, camera
        self.option = mujoco.MjvOption()
        # robosuite's geoms: group 0 collision, group 1 visual; sites (grip markers, ...) hidden.
        self.option.geomgroup[:] = 0
        self.option.geomgroup[1 if scene == "visual" else 0] = 1
        self.option.sitegroup[:] = 0
        self._model = None
        self._renderer = None
        self._camera_id = -1

    def _open(self, model: mujoco.MjModel) -> None:
        self.close()
        camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
        if camera_id < 0:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
            raise ValueError(f"the scene has no camera {self.camera!r}; its cameras: {', '.join(names)}")
        self._renderer = _new_renderer(model, self.height, self.width)
        self._model, self._camera_id = model, camera_id

    def render(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """uint8 [height, width, 3] of ``data`` (its positions must be current: after a step or mj_forward)."""
        if model is not self._model:
            self._open(model)
        self._renderer.update_scene(data, camera=self._camera_id, scene_option=self.option)
        return np.array(self._renderer.render(), dtype=np.uint8, copy=True)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer, self._model = None, None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _RobosuiteView:
    """robosuite stepped on the host (its own ``reset`` and ``step``); frames of its own sim
    (``env.raw.sim.model._model`` / ``.data._data``)."""

    def __init__(self, env_name: str, horizon: int):
        import envs

        self.env = envs.make(env_name, backend="robosuite", horizon=horizon)
        self.observation_size, self.horizon = self.env.observation_size, self.env.horizon
        self.reset, self.step = self.env.reset, self.env.step

    def scene(self, kind: str, state):
        sim = self.env.raw.sim  # rebuilt by every hard reset: read it each frame (it holds ``state``'s physics)
        return sim.model._model, sim.data._data


class _MjxView:
    """The MJX env behind its jitted ``reset`` and ``step``; frames from a state's qpos/qvel in a C MuJoCo model of the
    same layout."""

    def __init__(self, env_name: str, horizon: int):
        import envs

        self.env = envs.make(env_name, backend="mjx", horizon=horizon)
        self.observation_size, self.horizon = self.env.observation_size, self.env.horizon
        self.reset, self.step = jax.jit(self.env.reset), jax.jit(self.env.step)
        self._models: dict[str, mujoco.MjModel] = {}
        self._data: dict[str, mujoco.MjData] = {}

    def _model(self, kind: str) -> mujoco.MjModel:
        if kind not in self._models:
            rs = self.env.robosuite_env
            if kind == "collision":
                model = copy.deepcopy(self.env.mj_model)  # what MJX simulates (envs.scene's diet)
            else:  # robosuite's full scene: same joints, bodies and sites (envs.scene._check_layout)
                model = mujoco.MjSpec.from_string(rs.model.get_xml()).compile()
                if self.env.task.name == "Lift":  # MJX's cube size (robosuite samples one per hard reset)
                    half = self.env.config.physics.cube_half_size
                    for name in (*rs.cube.contact_geoms, *rs.cube.visual_geoms):
                        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
                        if gid >= 0 and model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_BOX:
                            model.geom_size[gid] = half
            if model.nq != self.env.mj_model.nq or model.nv != self.env.mj_model.nv:
                raise RenderError(f"the {kind} scene's qpos/qvel layout differs from the MJX model's")
            self._models[kind], self._data[kind] = model, mujoco.MjData(model)
        return self._models[kind]

    def scene(self, kind: str, state):
        model = self._model(kind)
        data = self._data[kind]
        placement = state.info.get("placement") or {}
        if "door_pos" in placement:  # robosuite places the door in the model, so does MJX (per episode)
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, self.env.robosuite_env.door.root_body)
            model.body_pos[body] = np.asarray(placement["door_pos"])
            model.body_quat[body] = np.asarray(placement["door_quat"])
        data.qpos[:] = np.asarray(state.pipeline_state.qpos)
        data.qvel[:] = np.asarray(state.pipeline_state.qvel)
        mujoco.mj_forward(model, data)
        return model, data


def iter_frames(env_name: str, backend: str, act: Callable[[np.ndarray], np.ndarray], *, steps: int,
                width: int, height: int, seed: int = 0, episodes: int = 1, camera: str = DEFAULT_CAMERA,
                scene: str = "visual", returns: list | None = None) -> Iterator[np.ndarray]:
    """Frames (uint8 [height, width, 3]) of ``episodes`` deterministic episodes of ``steps`` control steps each
    (``dspear_jax.episodes.play``, the evaluation's episode): per episode the reset state, then the state after
    each step (``steps + 1`` frames; fewer where the env ends the episode first, as MJX does on a diverged state).
    ``act(obs) -> action[action_size]``. The env gets a horizon of ``steps + 1``, so no episode auto-resets
    mid-video. Each episode's return (float32, as the evaluation sums it) is appended to ``returns`` when it ends."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if steps < 0 or episodes < 1:
        raise ValueError(f"steps must be >= 0 and episodes >= 1, got {steps} and {episodes}")
    renderer = SceneRenderer(width, height, camera, scene)  # checks the sizes before the env is built
    view = (_RobosuiteView if backend == "robosuite" else _MjxView)(env_name, horizon=steps + 1)
    obs_size = getattr(act, "obs_size", None)
    if obs_size is not None and obs_size != view.observation_size:
        raise ValueError(f"the policy observes {obs_size} values, {env_name} gives {view.observation_size}: it was "
                         "trained on another task (pass the right --env)")
    with renderer:
        for key in episodes_lib.evaluation_keys(seed, episodes):
            for state, played in episodes_lib.play(view, act, key, steps):
                yield renderer.render(*view.scene(scene, state))
            if returns is not None:
                returns.append(float(played.total))


def frames(env_name: str, backend: str, act: Callable[[np.ndarray], np.ndarray], steps: int, width: int,
           height: int, seed: int = 0, *, episodes: int = 1, camera: str = DEFAULT_CAMERA,
           scene: str = "visual") -> np.ndarray:
    """uint8 [episodes * (steps + 1), height, width, 3]: ``iter_frames`` collected."""
    return np.stack(list(iter_frames(env_name, backend, act, steps=steps, width=width, height=height, seed=seed,
                                     episodes=episodes, camera=camera, scene=scene)))


# ----- writing ------------------------------------------------------------------------------------------------

class _Mp4ImageioWriter:
    def __init__(self, path: str, fps: int):
        import imageio.v2 as imageio

        self._writer = imageio.get_writer(path, format="FFMPEG", fps=fps, codec="libx264", quality=8,
                                          macro_block_size=1, pixelformat="yuv420p")

    def append(self, frame: np.ndarray) -> None:
        h, w = frame.shape[:2]  # yuv420p needs even sizes: repeat the last row/column where odd
        self._writer.append_data(np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge"))

    def close(self) -> None:
        self._writer.close()


class _Mp4OpenCvWriter:
    def __init__(self, path: str, fps: int, width: int, height: int):
        import cv2

        self._cv2 = cv2
        self._writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        if not self._writer.isOpened():
            raise RenderError(f"OpenCV could not open an mp4 writer for {path}; pip install imageio imageio-ffmpeg")

    def append(self, frame: np.ndarray) -> None:
        self._writer.write(self._cv2.cvtColor(frame, self._cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        self._writer.release()


class _GifWriter:
    def __init__(self, path: str, fps: int):
        self.path, self.fps, self._frames = path, fps, []

    def append(self, frame: np.ndarray) -> None:
        from PIL import Image

        self._frames.append(Image.fromarray(frame))

    def close(self) -> None:
        if self._frames:
            self._frames[0].save(self.path, save_all=True, append_images=self._frames[1:],
                                 duration=max(1, round(1000 / self.fps)), loop=0)


def mp4_backend() -> str | None:
    """"imageio" (H.264), "opencv" (mp4v) or None: what writes .mp4 here."""
    try:
        import imageio.v2  # noqa: F401
        import imageio_ffmpeg  # noqa: F401

        return "imageio"
    except ImportError:
        pass
    try:
        import cv2  # noqa: F401

        return "opencv"
    except ImportError:
        return None


def video_writer(path: str, fps: int, width: int, height: int):
    """A writer (``append(frame)``, ``close()``) for ``path`` by its suffix: .mp4 or .gif."""
    suffix = os.path.splitext(path)[1].lower()
    if suffix == ".gif":
        return _GifWriter(path, fps)
    if suffix != ".mp4":
        raise ValueError(f"--out {path}: write .mp4 or .gif")
    backend = mp4_backend()
    if backend is None:
        raise RenderError("writing .mp4 needs imageio and imageio-ffmpeg (pip install imageio imageio-ffmpeg) or "
                          "OpenCV; --out FILE.gif works with Pillow alone")
    return _Mp4ImageioWriter(path, fps) if backend == "imageio" else _Mp4OpenCvWriter(path, fps, width, height)


def save_still(path: str, frame: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(frame).save(path)


# ----- command line -------------------------------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m experiments.render", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("source", metavar="RUN_DIR_OR_POLICY_FILE")
    p.add_argument("--algo", help="a run directory's algorithm label (default: its first)")
    p.add_argument("--seed", type=int, help="a run directory's seed (default: its first)")
    p.add_argument("--env", choices=("Lift", "Door"), help="task (default: the policy's, from its meta)")
    p.add_argument("--backend", choices=BACKENDS, default="robosuite")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--steps", type=int, default=500, help="control steps per episode (default: the 500-step horizon)")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--camera", default=DEFAULT_CAMERA, help="a camera of the scene: frontview, agentview, sideview, "
                   "birdview, robot0_robotview, robot0_eye_in_hand")
    p.add_argument("--scene", choices=SCENES, default="visual",
                   help="visual: robosuite's meshes; collision: the collision geoms (mjx: the dieted MJX scene)")
    p.add_argument("--fps", type=int, default=FPS)
    p.add_argument("--out", help="video file, .mp4 or .gif")
    p.add_argument("--still", help="also save one frame as an image (.png)")
    p.add_argument("--still-step", type=int, default=-1,
                   help="which frame of the first episode --still saves (0 = the reset state; -1 = its last)")
    p.add_argument("--overwrite", action="store_true", help="replace existing --out/--still files")
    return p


def main(argv=None) -> int:
    compile_cache.enable()
    a = _parser().parse_args(argv)
    try:
        if not a.out and not a.still:
            raise ValueError("nothing to write: pass --out FILE.mp4|FILE.gif and/or --still FILE.png")
        if a.episodes < 1 or a.steps < 0 or a.fps < 1 or a.width < 1 or a.height < 1:
            raise ValueError("--episodes, --fps, --width and --height must be >= 1 and --steps >= 0")
        if not -(a.steps + 1) <= a.still_step <= a.steps:
            raise ValueError(f"--still-step must lie in [-{a.steps + 1}, {a.steps}] (an episode has {a.steps + 1} "
                             "frames)")
        for path in (a.out, a.still):
            if path and os.path.exists(path) and not a.overwrite:
                raise FileExistsError(f"{path} exists; pass --overwrite to replace it")
        if a.out and os.path.splitext(a.out)[1].lower() not in VIDEO_SUFFIXES:
            raise ValueError(f"--out {a.out}: write .mp4 or .gif")
        if a.out and os.path.splitext(a.out)[1].lower() == ".mp4" and mp4_backend() is None:
            raise RenderError("writing .mp4 needs imageio and imageio-ffmpeg (pip install imageio imageio-ffmpeg); "
                              "--out FILE.gif works with Pillow alone")
        pi = pick_policy(a.source, a.algo, a.seed)
        env_name = a.env or pi.meta.get("task")
        if env_name not in ("Lift", "Door"):
            raise ValueError(f"{a.source} does not name its task (meta task {env_name!r}): pass --env Lift|Door")
        seed = int(pi.meta.get("seed", 0))
        for path in (a.out, a.still):
            if path:
                os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        writer = video_writer(a.out, a.fps, a.width, a.height) if a.out else None
        # --still-step k < 0 counts from the first episode's end: keep its last -k frames.
        tail = collections.deque(maxlen=-a.still_step) if a.still and a.still_step < 0 else None
        returns = []
        try:
            for i, frame in enumerate(iter_frames(env_name, a.backend, pi, steps=a.steps, width=a.width,
                                                  height=a.height, seed=seed, episodes=a.episodes, camera=a.camera,
                                                  scene=a.scene, returns=returns)):
                if writer:
                    writer.append(frame)
                if a.still and i <= a.steps:  # the first episode's frames
                    if tail is not None:
                        tail.append(frame)
                    elif i == a.still_step:
                        save_still(a.still, frame)
        finally:
            if writer:
                writer.close()
        if tail:
            save_still(a.still, tail[0])
    except (ValueError, FileExistsError, FileNotFoundError, RenderError) as err:
        print(f"error: {_one_line(err)}", file=sys.stderr)
        return 2
    what = f"{pi.meta.get('algorithm', pi.actor)} seed {seed} on {env_name} ({a.backend})"
    for e, r in enumerate(returns):
        print(f"{what} episode {e}: return {r:.2f} over {a.steps} steps")
    for path in (a.out, a.still):
        if path:
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
