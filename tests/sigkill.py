"""A CLI in a process of its own, SIGKILLed the first time its run folder shows each of several moments and
resumed each time, to its end (tests/test_train.py, tests/test_stop_resume.py)."""
import os
import signal
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def kill_at_moments_and_resume(main: str, out: str, fresh: list[str], resume: list[str], moments: dict,
                               env: dict) -> list[str]:
    """Launch ``python -c`` calling ``main`` (``"module:function"``, a CLI ``main(argv) -> int``) with ``fresh``
    (then ``resume`` once ``out`` holds a config), SIGKILL it the first time ``moments[name](out)`` holds, and
    relaunch, until a launch finishes; the names of the moments killed at, in order. A fast machine may finish
    before a later moment comes."""
    module, function = main.split(":")
    launch = [sys.executable, "-c", f"import sys; from {module} import {function}; sys.exit({function}(sys.argv[1:]))"]
    killed = []
    for name, reached in [*moments.items(), ("never", None)]:
        argv = resume if os.path.exists(os.path.join(out, "config.json")) else fresh
        proc = subprocess.Popen(launch + argv, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        while proc.poll() is None:
            if reached and reached(out):
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                killed.append(name)
                break
            time.sleep(0.002)
        if proc.returncode != -signal.SIGKILL:
            assert proc.returncode == 0, proc.stderr.read().decode()[-3000:]
            if name == "never" or not os.path.exists(os.path.join(out, "table.md")):
                continue
            break  # it finished before this moment came: what was killed so far is checked
    return killed
