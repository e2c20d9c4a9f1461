"""The transition stored in replay and consumed by the learners."""
from __future__ import annotations

import jax
from flax import struct


@struct.dataclass
class Transition:
    """One environment step (s, a, r, s', terminal, truncated); batched with a leading axis.

    ``terminal`` stops bootstrapping; ``truncated`` (the horizon) does not: learners bootstrap through it.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminal: jax.Array
    truncated: jax.Array
