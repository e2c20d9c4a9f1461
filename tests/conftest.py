"""Test-wide settings: a persistent XLA compilation cache, so MJX programs compile once per machine.

A clean CI run compiles everything once; the cache only saves later runs on the same machine.
Set JAX_COMPILATION_CACHE_DIR to move it.
"""
import os
import pathlib

import jax

jax.config.update("jax_compilation_cache_dir", os.environ.get(
    "JAX_COMPILATION_CACHE_DIR", str(pathlib.Path.home() / ".cache" / "dspear_jax" / "xla")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
