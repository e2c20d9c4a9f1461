"""Bundle what the GPU machine lacks into .whl/ (git-ignored): wheels, plus a trimmed robosuite.

The wheels are those of the packages below at the versions installed here (the project's pins), for the GPU
machine's Python 3.12 on manylinux x86_64; JAX, flax, optax and chex are there already.

The robosuite wheel (150 MB, every robot's meshes) exceeds what a device call can carry (64 MiB), so this copies
the installed package's code and only the asset files that the Lift and Door scenes reference (found from the
models' own XML). Run here (`python tools/device_bundle.py`), then carry `.whl`; `tools/device_setup.sh` installs it there.
"""
import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import tarfile

import robosuite

from envs.robosuite_env import RobosuiteConfig, RobosuiteEnv

ROOT = os.path.dirname(robosuite.__file__)
DEST = os.path.join(".whl", "site", "robosuite")
ARCHIVE = os.path.join(".whl", "robosuite_trimmed.tar.xz")  # the meshes compress 4x

PACKAGES = ("mujoco", "mujoco-mjx", "glfw", "pyopengl", "trimesh", "termcolor", "tyro", "docstring_parser",
            "typeguard", "tensorboardX", "flashbax", "cpprb", "pynput", "python-xlib", "mink")
PLATFORMS = ("manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64", "any")

pins = [f"{name}=={importlib.metadata.version(name)}" for name in PACKAGES]
subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--only-binary=:all:", "--python-version", "3.12",
                "--no-deps", "-d", ".whl", *[f"--platform={p}" for p in PLATFORMS], *pins], check=True)
print("wheels:", ", ".join(pins))

used = set()
for task in ("Lift", "Door"):
    xml = RobosuiteEnv(task, RobosuiteConfig()).raw.model.get_xml()
    used |= {os.path.realpath(p) for p in re.findall(r'file="([^"]+)"', xml)}

shutil.rmtree(DEST, ignore_errors=True)
for dirpath, _, files in os.walk(ROOT):
    for name in files:
        src = os.path.join(dirpath, name)
        keep = (name.endswith((".py", ".xml", ".json", ".yaml", ".txt")) and "/demos/" not in src) \
            or os.path.realpath(src) in used
        if keep and "__pycache__" not in src:
            dst = os.path.join(DEST, os.path.relpath(src, ROOT))
            os.makedirs(os.path.dirname(dst), exist_ok=True)
            shutil.copy2(src, dst)
with tarfile.open(ARCHIVE, "w:xz") as tar:
    tar.add(DEST, arcname="robosuite")
shutil.rmtree(os.path.dirname(DEST))
print(f"{len(used)} referenced asset files; trimmed robosuite in {ARCHIVE}")
