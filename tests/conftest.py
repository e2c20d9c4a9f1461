"""Test-wide settings: quicker compiles, and a persistent XLA compilation cache.

The suite is compile-bound on a CPU (most tests build a small training computation and run it briefly), so XLA's
LLVM back end runs at -O1: the pendulum computations compile ~40% faster and run as fast (benchmarks/NOTES.md §14;
-O0 compiles faster still, but MJX's reset_to then ran for over 5 minutes), and XLA:CPU emits its fusions with its
older LLVM IR emitters instead of the MLIR fusion emitters (``--xla_cpu_use_fusion_emitters=false``): the same
computations, 1.75x fewer CPU-seconds for the learner, parity and group tests (benchmarks/NOTES.md §24). Tests compare
computations built under the same flags; XLA_FLAGS that already set either flag win. Subprocesses the tests start
inherit the flags.

The cache keeps every computation, however quickly it compiled (JAX's default keeps those over 1 s only): a test
that launches a run several times (killed and resumed, in this process or in a fresh one) then compiles each of
its sub-second computations once instead of at every launch. A clean CI run compiles everything once; the cache
saves later runs on the same machine too. Set JAX_COMPILATION_CACHE_DIR to move it.
"""
import os

# Read when the backend starts; a flag the user's XLA_FLAGS already sets wins.
for flag, value in (("xla_backend_optimization_level", "1"), ("xla_cpu_use_fusion_emitters", "false")):
    if flag not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --{flag}={value}".strip()

# An environment variable, so that the subprocesses the tests start keep every computation too.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import jax  # noqa: E402

from dspear_jax import compile_cache  # noqa: E402

compile_cache.enable()  # the command lines' folder (dspear_jax/compile_cache.py), or JAX_COMPILATION_CACHE_DIR's
jax.config.update("jax_persistent_cache_min_compile_time_secs",  # also where jax was imported before this file
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

import pytest  # noqa: E402

# Files whose tests compile the same computations share one worker and run one after the other, so the later file's
# compiles are hits in the persistent cache instead of running at the same time on both cores: test_envs_mjx and
# test_parity (MJX Lift's and Door's reset_to and Lift's step, about a minute of compiling each), test_evaluate and
# test_policy (the fused pendulum run of tests/pendulum_env.READ_RUN_FLAGS). Every other file is a group of its
# own, as pytest-xdist's ``--dist loadfile`` would make it (pyproject.toml asks for ``--dist loadgroup``).
SHARED_WORKER = {"test_envs_mjx.py": "mjx_envs", "test_parity.py": "mjx_envs",
                 "test_evaluate.py": "read_run", "test_policy.py": "read_run"}

# The longest groups first (quiet: benchmarks/results/suite_cpu_durations_session30.txt), so the two workers end
# together: a worker nearly done with its groups takes the next in this order (pyproject.toml's
# --no-loadscope-reorder keeps it; xdist's own order is by number of tests, which put the three-test, four-minute
# test_stop_resume late). The groups not named follow in collection order.
LONGEST_FIRST = ("test_train.py", "mjx_envs", "test_group.py", "test_stop_resume.py", "test_runner.py",
                 "test_learners.py", "test_native.py", "read_run", "test_benchmarks.py", "test_replay.py",
                 "test_fidelity.py", "test_snippets.py", "test_host_workers.py")


def pytest_collection_modifyitems(items):
    group = {item: SHARED_WORKER.get(item.path.name, item.path.name) for item in items}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(group[item]))
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(group[item], len(rank)))  # stable: each file's tests keep their order
