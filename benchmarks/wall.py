"""The wall-clock and CPU time of one command as a user runs it (the README's smoke, the test suite), with the
load it ran under and the size of the folder it wrote.

    python -m benchmarks.wall --out benchmarks/results/smoke_cpu.json --size-of runs/smoke -- \
        python -m experiments.lift --seeds 1 --steps 2000 --warmup 1000 --eval-every 1000 --eval-episodes 2 --out runs/smoke
    python -m benchmarks.wall --out benchmarks/results/suite_cpu.json --cwd CLEAN_CLONE --empty-cache -- pytest -q

CPU time is the command's and its children's user + system seconds (what a quiet machine of as many cores would
roughly spread over them); the load averages before and after say how quiet this one was. ``--empty-cache`` runs
the command with a fresh, empty JAX compilation cache (JAX_COMPILATION_CACHE_DIR), as on a first install.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

from benchmarks import common


def folder_bytes(path: str) -> int:
    return sum(os.path.getsize(os.path.join(root, name)) for root, _, names in os.walk(path) for name in names)


def measure(command: list[str], cwd: str | None = None, env: dict | None = None) -> dict:
    """Run ``command`` to its end; its exit status, wall and CPU seconds, and the load averages around it."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load_before = os.getloadavg()
    start = time.perf_counter()
    code = subprocess.run(command, cwd=cwd, env=env).returncode
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"returncode": code, "wall_s": round(wall, 1),
            "cpu_s": round(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime, 1),
            "load_average_1min_before": round(load_before[0], 2), "load_average_1min_after": round(os.getloadavg()[0], 2)}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="python -m benchmarks.wall", description=__doc__.split("\n\n")[0],
                                     usage="python -m benchmarks.wall --out OUT.json [OPTIONS] -- COMMAND ...")
    parser.add_argument("--out", required=True, help="JSON report path")
    parser.add_argument("--cwd", default=None, help="run the command in this folder")
    parser.add_argument("--size-of", default=None, help="a folder the command writes: its size is reported")
    parser.add_argument("--empty-cache", action="store_true", help="a fresh, empty JAX compilation cache")
    split = argv.index("--") if "--" in argv else len(argv)
    args = parser.parse_args(argv[:split])  # --help ends here
    if split >= len(argv) - 1:
        print("error: give the command after --, e.g. python -m benchmarks.wall --out OUT.json -- pytest -q",
              file=sys.stderr)
        return 2
    command = argv[split + 1:]
    if args.size_of and os.path.exists(args.size_of):
        print(f"error: {args.size_of} exists; remove it or name another folder, so that its size is this run's",
              file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, **({"JAX_COMPILATION_CACHE_DIR": cache} if args.empty_cache else {})}
        results = {"measured": " ".join(command), "cwd": os.path.abspath(args.cwd or "."),
                   "empty_cache": args.empty_cache, **measure(command, args.cwd, env)}
    if args.size_of:
        results["folder_mib"] = round(folder_bytes(args.size_of) / 2**20, 1)
    print(" | ".join(f"{k} {v}" for k, v in results.items() if k not in ("measured", "cwd")))
    common.write_report(args.out, args, results)
    return results["returncode"]


if __name__ == "__main__":
    sys.exit(main())
