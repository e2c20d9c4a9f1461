"""Test-wide settings: quicker compiles, and a persistent XLA compilation cache.

The suite is compile-bound on a CPU (most tests build a small training program and run it briefly), so XLA's
LLVM back end runs at -O1: the pendulum programs compile ~40% faster and run as fast (benchmarks/NOTES.md §14;
-O0 compiles faster still, but MJX's reset_to then ran for over 5 minutes), and XLA:CPU emits its fusions with its
older LLVM IR emitters instead of the MLIR fusion emitters (``--xla_cpu_use_fusion_emitters=false``): the same
programs, 1.75x fewer CPU-seconds for the learner, parity and group tests (benchmarks/NOTES.md §24). Tests compare
programs built under the same flags; XLA_FLAGS that already set either flag win. Subprocesses the tests start
inherit the flags.

A clean CI run compiles everything once; the cache only saves later runs on the same machine.
Set JAX_COMPILATION_CACHE_DIR to move it.
"""
import os
import pathlib

# Read when the backend starts; a flag the user's XLA_FLAGS already sets wins.
for flag, value in (("xla_backend_optimization_level", "1"), ("xla_cpu_use_fusion_emitters", "false")):
    if flag not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --{flag}={value}".strip()

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ.get(
    "JAX_COMPILATION_CACHE_DIR", str(pathlib.Path.home() / ".cache" / "dspear_jax" / "xla")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

import pytest  # noqa: E402

# Files whose tests compile the same programs share one worker and run one after the other, so the later file's
# compiles are hits in the persistent cache instead of running at the same time on both cores: test_envs_mjx and
# test_parity (MJX Lift's and Door's reset_to and Lift's step, about a minute of compiling each), test_evaluate and
# test_policy (the fused pendulum run of tests/pendulum_env.READ_RUN_FLAGS). Every other file is a group of its
# own, which makes pytest-xdist's ``--dist loadgroup`` (pyproject.toml) schedule as ``--dist loadfile`` would.
SHARED_WORKER = {"test_envs_mjx.py": "mjx_envs", "test_parity.py": "mjx_envs",
                 "test_evaluate.py": "read_run", "test_policy.py": "read_run"}


def pytest_collection_modifyitems(items):
    for item in items:
        item.add_marker(pytest.mark.xdist_group(SHARED_WORKER.get(item.path.name, item.path.name)))
