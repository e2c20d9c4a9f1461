"""experiments.render: headless MuJoCo frames of robosuite's Lift, the CLI's video/still files and its refusals."""
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from experiments import render

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY_XML = """<mujoco><worldbody><light pos="0 0 3"/><camera name="cam" pos="0 -1 0.3" xyaxes="1 0 0 0 0.3 1"/>
<geom type="plane" size="1 1 0.1" rgba="0.2 0.3 0.4 1"/><body name="b" pos="0 0 0.1"><freejoint/>
<geom type="box" size="0.05 0.05 0.05" rgba="1 0 0 1" group="1"/></body></worldbody></mujoco>"""


def _probe(code: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO,
                          env=env if env is not None else {**os.environ, "MUJOCO_GL": "egl"})


@pytest.fixture(scope="module", autouse=True)
def egl():
    """Skip (with the reason) where MuJoCo cannot open an EGL context; probed in a child process, since a failed
    context can take its process down."""
    result = _probe("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); "
                    "mujoco.Renderer(m, 8, 8).close()")
    if result.returncode != 0:
        tail = " ".join(result.stderr.split()[-30:])
        pytest.skip(f"MuJoCo cannot render with MUJOCO_GL=egl here (no EGL/Mesa?): {tail}")


def pushing(obs):
    """A fixed action that moves the arm (OSC deltas +x, -z) and closes the gripper."""
    return np.array([1.0, 0.0, -1.0, 1.0])


def test_frames_of_robosuite_lift():
    f = render.frames("Lift", "robosuite", pushing, 3, 64, 48, seed=0)
    assert f.shape == (4, 48, 64, 3) and f.dtype == np.uint8
    for frame in f:
        assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20  # a scene, not one colour
    for a, b in zip(f[:-1], f[1:]):  # the arm moves every step
        assert np.any(a != b)


def test_episode_returns_are_the_robosuite_evaluation_s():
    """The rendered episode is experiments.evaluate's episode 0 of that seed: the same reset, the same return."""
    from dspear_jax import algorithms, learners
    from dspear_jax.episodes import evaluation_keys, play_episode
    import envs

    config = algorithms.get("td3")
    ts = learners.init_train_state(config, 53, 4, jax.random.PRNGKey(1))
    act = learners.make_policy(config)
    returns = []
    for _ in render.iter_frames("Lift", "robosuite", lambda obs: np.asarray(act(ts, obs, jax.random.PRNGKey(0), True)),
                                steps=5, width=16, height=16, seed=2, returns=returns):
        pass
    greedy = jax.jit(lambda obs: act(ts, obs, jax.random.PRNGKey(0), True))
    expected = [float(play_episode(envs.make("Lift", backend="robosuite", horizon=5), greedy,
                                   evaluation_keys(2, 1)[0])[0])]
    assert returns == pytest.approx(expected, abs=1e-6)


def test_cli_writes_video_and_still_and_refuses_to_overwrite(tmp_path, capsys):
    """A policy file (random TD3 actor on Lift's 53 observations) to .mp4 + .png, then .gif; no silent overwrite."""
    from dspear_jax import algorithms, learners, policy

    config = algorithms.get("td3")
    ts = learners.init_train_state(config, 53, 4, jax.random.PRNGKey(0))
    path = str(tmp_path / "td3.policy")
    policy.export(path, config, ts, obs_size=53, meta={"algorithm": "td3", "seed": 0, "task": "Lift", "steps": 0})
    mp4, png, gif = (str(tmp_path / f"out.{s}") for s in ("mp4", "png", "gif"))
    small = ["--steps", "3", "--width", "64", "--height", "48"]

    assert render.main([path, *small, "--out", mp4, "--still", png]) == 0
    out = capsys.readouterr().out
    assert "td3 seed 0 on Lift (robosuite) episode 0: return" in out and f"wrote {mp4}" in out
    from PIL import Image

    still = np.asarray(Image.open(png).convert("RGB"))
    assert still.shape == (48, 64, 3) and still.std() > 0
    if render.mp4_backend() == "opencv":
        import cv2

        cap, n = cv2.VideoCapture(mp4), 0
        while cap.read()[0]:
            n += 1
        assert n == 4  # the reset frame and one per step
    assert os.path.getsize(mp4) > 0

    size = os.path.getsize(mp4)
    assert render.main([path, *small, "--out", mp4]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {mp4} exists; pass --overwrite to replace it"
    assert os.path.getsize(mp4) == size

    assert render.main([path, *small, "--out", gif, "--still", png, "--still-step", "0", "--overwrite"]) == 0
    with Image.open(gif) as g:
        assert g.n_frames == 4 and g.size == (64, 48)
    assert not np.array_equal(np.asarray(Image.open(png).convert("RGB")), still)  # the reset frame, not the last


def test_cli_refusals_are_one_line(tmp_path, capsys, monkeypatch):
    missing = str(tmp_path / "nothing")
    cases = [
        ([missing, "--out", str(tmp_path / "a.mp4")], "no such run directory or policy file"),
        ([missing], "nothing to write"),
        ([missing, "--out", str(tmp_path / "a.avi")], "write .mp4 or .gif"),
        ([missing, "--out", str(tmp_path / "a.mp4"), "--steps", "-1"], "--steps >= 0"),
        ([missing, "--still", str(tmp_path / "a.png"), "--steps", "3", "--still-step", "4"], "--still-step"),
    ]
    for argv, message in cases:
        assert render.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err and message in err, (argv, err)
    monkeypatch.setattr(render, "mp4_backend", lambda: None)
    assert render.main([missing, "--out", str(tmp_path / "a.mp4")]) == 2
    assert "pip install imageio imageio-ffmpeg" in capsys.readouterr().err


def test_unknown_camera_lists_the_scene_s_cameras():
    import mujoco

    model = mujoco.MjModel.from_xml_string(TINY_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with render.SceneRenderer(32, 24, camera="cam") as r:
        frame = r.render(model, data)
    assert frame.shape == (24, 32, 3) and len(np.unique(frame.reshape(-1, 3), axis=0)) > 2
    with pytest.raises(ValueError, match="no camera 'nope'; its cameras: cam"):
        render.SceneRenderer(32, 24, camera="nope").render(model, data)


def test_egl_even_when_mujoco_was_imported_before_mujoco_gl_was_set():
    """In a full test run another module imports mujoco first (MUJOCO_GL unset: MuJoCo picks GLFW, which needs a
    display); the renderer still uses EGL."""
    code = ("import mujoco, os; assert 'MUJOCO_GL' not in os.environ; from experiments import render; "
            f"m = mujoco.MjModel.from_xml_string({TINY_XML!r}); d = mujoco.MjData(m); mujoco.mj_forward(m, d); "
            "r = render.SceneRenderer(16, 16, camera='cam'); f = r.render(m, d); r.close(); "
            "print(f.shape, int(f.std() > 0))")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    result = _probe(code, env)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().splitlines()[-1] == "(16, 16, 3) 1"


@pytest.mark.slow
def test_frames_of_mjx_lift_in_both_scenes():
    """The MJX state rendered in robosuite's visual scene and in the dieted collision scene (minutes on a CPU: the
    MJX reset and step compile)."""
    visual = render.frames("Lift", "mjx", pushing, 1, 48, 32, seed=0)
    collision = render.frames("Lift", "mjx", pushing, 1, 48, 32, seed=0, scene="collision")
    for f in (visual, collision):
        assert f.shape == (2, 32, 48, 3) and f.dtype == np.uint8
        assert len(np.unique(f[0].reshape(-1, 3), axis=0)) > 5 and np.any(f[0] != f[1])
    assert np.any(visual != collision)
