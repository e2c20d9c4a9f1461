"""Third-party start-up chatter (envs.quiet) is gone from the training process and from every host env worker, and
nothing else robosuite logs or MJX prints is."""
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHATTER = ("No private macro file", "private macro file", "setup_macros.py", "robosuite_models", "mink-based",
           "Loading controller configuration", "Failed to import warp", "Failed to import mujoco_warp",
           "overflow encountered in cast")

# robosuite built here and in two spawned workers (the CLI's --workers path); MJX imported and its box-box collision
# traced (the cast warning); then a robosuite warning and an MJX-import print that are not chatter must still show.
SCRIPT = """
import functools, logging
import jax, jax.numpy as jp, numpy as np
import envs
from dspear_jax import host_workers
from experiments.tasks import make_env
envs.make("Lift", backend="robosuite")
with host_workers.open_envs(functools.partial(make_env, "Lift", "robosuite"), [2], workers=2) as pool:
    pool.banks[0].reset(np.asarray(jax.random.split(jax.random.PRNGKey(0), 2)))
from mujoco import mjx
from mujoco.mjx._src import collision_convex
jax.jit(lambda x: jp.where(jp.isinf(x), jp.finfo(float).max, x))(jp.zeros(3))  # box_box's constant
logging.getLogger("robosuite_logs").warning("a warning of substance")
print("still printed")
"""


def test_robosuite_and_mjx_start_up_lines_are_dropped_in_the_process_and_its_workers():
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, cwd=ROOT, timeout=300)
    said = proc.stdout + proc.stderr
    assert proc.returncode == 0, said
    assert not [c for c in CHATTER if c in said], said
    assert "a warning of substance" in proc.stderr and "still printed" in proc.stdout, said
