"""What every benchmark records: the machine it ran on, and its JSON report."""
from __future__ import annotations

import json
import os
import platform

import jax


def machine() -> dict:
    device = jax.devices()[0]
    return {"device": f"{device.platform}:{device.device_kind}", "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "jax": jax.__version__}


def write_report(path, args, results) -> None:
    """JSON {machine, args, results} at ``path`` (folders created)."""
    os.makedirs(os.path.dirname(str(path)) or ".", exist_ok=True)
    with open(path, "w") as f:
        json.dump({"machine": machine(), "args": {k: str(v) if not isinstance(v, (int, float, str, bool, type(None)))
                                                   else v for k, v in vars(args).items()}, "results": results},
                  f, indent=2)
    print(f"wrote {path}")


def physics(variant: str):
    """``envs.scene.PhysicsConfig`` from ``"field=value,..."`` overrides ("" is the default config)."""
    from envs.scene import PhysicsConfig

    try:
        return PhysicsConfig.parse(variant)
    except ValueError as err:
        raise SystemExit(str(err)) from None
