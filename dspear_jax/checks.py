"""Shape and dtype checks at the public boundaries (replay, losses, environment steps), in one place.

Each check runs chex on the argument's static shape or dtype, so under ``jit`` it costs nothing at run time: it
fires once, at trace time. A failed check raises a one-line ValueError that names the function, the argument,
what it got and what was expected, e.g. ``replay.add: transitions.obs has shape (53, 8), expected (batch, 53)``,
instead of chex's multi-line AssertionError or, worse, a silent broadcast.

An expected shape is a tuple of ints and names: an int must match exactly, a name (a str such as ``"batch"``)
stands for an axis of any length and is printed as given.
"""
from __future__ import annotations

from typing import Any, Sequence

import chex
import jax.numpy as jnp


def format_shape(dims: Sequence[Any]) -> str:
    """A shape as Python prints a tuple, with names for free axes: (batch, 53), (batch,), ()."""
    dims = [str(d) for d in dims]
    return f"({dims[0]},)" if len(dims) == 1 else f"({', '.join(dims)})"


def expect_shape(where: str, name: str, x: Any, expected: Sequence[int | str], hint: str = "") -> None:
    """One-line ValueError unless ``x`` has shape ``expected`` (ints; a str names an axis of any length).

    ``where`` names the function (``"replay.add"``), ``name`` the argument; ``hint`` (e.g. " (one env's action)")
    is appended to the message.
    """
    try:
        chex.assert_shape(x, [None if isinstance(d, str) else d for d in expected])
    except AssertionError:
        raise ValueError(f"{where}: {name} has shape {format_shape(jnp.shape(x))}, expected "
                         f"{format_shape(expected)}{hint}") from None


def expect_dtype(where: str, name: str, x: Any, kind: Any, described: str) -> None:
    """One-line ValueError unless ``x``'s dtype is of ``kind`` (``int``, ``float``, a dtype; chex's
    ``assert_type``); ``described`` says what was expected, e.g. "an integer dtype"."""
    try:
        chex.assert_type(x, kind)
    except AssertionError:
        raise ValueError(f"{where}: {name} has dtype {jnp.result_type(x)}, expected {described}") from None
