"""What every benchmark records: the machine it ran on, and its JSON report."""
from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys

import jax


def machine() -> dict:
    device = jax.devices()[0]
    return {"device": f"{device.platform}:{device.device_kind}", "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "jax": jax.__version__}


def commit() -> str:
    """The checkout's commit (with "+dirty" where tracked files changed), or "unknown" outside a git checkout."""
    try:
        run = lambda *cmd: subprocess.run(["git", *cmd], capture_output=True, text=True, check=True).stdout.strip()
        return run("rev-parse", "HEAD") + ("+dirty" if run("status", "--porcelain", "--untracked-files=no") else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_report(path, args, results) -> None:
    """JSON {machine, command, commit, date, args, results} at ``path`` (folders created)."""
    os.makedirs(os.path.dirname(str(path)) or ".", exist_ok=True)
    report = {"machine": machine(), "command": " ".join(["python", *sys.orig_argv[1:]]), "commit": commit(),
              "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "args": {k: str(v) if not isinstance(v, (int, float, str, bool, type(None))) else v
                       for k, v in vars(args).items()},
              "results": results}
    with open(path, "w") as f:
        json.dump(report, f, indent=2)
    print(f"wrote {path}")


def physics(variant: str):
    """The MJX scene's ``envs.scene.PhysicsConfig`` from ``"field=value,..."`` overrides of MJX's defaults ("" is
    MJX's default config)."""
    from envs.scene import PhysicsConfig

    try:
        return PhysicsConfig.parse(variant, engine="mjx")
    except ValueError as err:
        raise SystemExit(str(err)) from None
