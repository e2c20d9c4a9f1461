"""A persistent XLA compilation cache for the command lines.

A second launch (a resumed run, a rerun, another policy of the same task) loads what an earlier one compiled
instead of compiling it again: MJX's step alone takes minutes to compile on a CPU. JAX keeps no persistent cache
unless asked; the command lines ask for one in ``DEFAULT_DIR`` unless a folder is already chosen
(``JAX_COMPILATION_CACHE_DIR``, or ``jax_compilation_cache_dir`` set by the caller).
"""
from __future__ import annotations

import os
import pathlib

import jax

DEFAULT_DIR = pathlib.Path(os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache") / "dspear_jax" / "xla"


def enable() -> str | None:
    """Use ``DEFAULT_DIR`` as JAX's persistent compilation cache unless a folder is already chosen (an empty
    ``JAX_COMPILATION_CACHE_DIR`` keeps the cache off). Call it before anything compiles; returns the folder."""
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ and not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", str(DEFAULT_DIR))
    return jax.config.jax_compilation_cache_dir or None
