"""Algorithm names → ``LearnerConfig``: D-SPEAR, its baselines and ablations are settings, not code.

Every entry differs from ``dspear`` or from ``sac`` only in the fields it names (docs/design.md, "Baselines and
ablations"). Capacity is a placeholder of 250,000 slots (the paper's whole run); the training computation sets
the real one with ``dataclasses.replace(config, replay=dataclasses.replace(config.replay, capacity=...))``.
"""
from __future__ import annotations

import dataclasses

from dspear_jax.learners import LearnerConfig
from dspear_jax.replay import ReplayConfig

PAPER_CAPACITY = 250_000

# D-SPEAR: priority critic stream, inverse-priority actor stream, adaptive anchor, 4N candidates, Huber δ=0.1.
_DSPEAR = LearnerConfig(
    replay=ReplayConfig(capacity=PAPER_CAPACITY, critic_stream="priority", actor_stream="inverse", anchor="adaptive"),
    critic_loss="huber",
)
# Baselines: one uniform batch shared by critic and actor, MSE critic.
_UNIFORM = ReplayConfig(capacity=PAPER_CAPACITY, critic_stream="uniform", actor_stream="shared", anchor="none")
_SAC = LearnerConfig(replay=_UNIFORM, critic_loss="mse")
_TD3 = LearnerConfig(
    replay=_UNIFORM, critic_loss="mse", actor="deterministic", n_critics=2,
    policy_delay=2, target_noise=0.2, target_noise_clip=0.5, exploration_noise=0.1,
)
_DDPG = LearnerConfig(replay=_UNIFORM, critic_loss="mse", actor="deterministic", n_critics=1, exploration_noise=0.1)


def _dspear_with(critic_loss: str | None = None, **replay_changes) -> LearnerConfig:
    config = dataclasses.replace(_DSPEAR, replay=dataclasses.replace(_DSPEAR.replay, **replay_changes))
    return config if critic_loss is None else dataclasses.replace(config, critic_loss=critic_loss)


_REGISTRY: dict[str, LearnerConfig] = {
    "dspear": _DSPEAR,
    "sac": _SAC,
    "td3": _TD3,
    "ddpg": _DDPG,
    "no-dual-stream": _dspear_with(actor_stream="shared"),  # the actor trains on B_C
    "no-low-actor": _dspear_with(actor_stream="uniform"),  # actor batch: anchor ∪ uniform
    "no-high-critic": _dspear_with(critic_stream="uniform"),  # critic batch: anchor ∪ uniform
    "fixed-anchor": _dspear_with(anchor="fixed"),  # λ = λ_min always
    "mse": _dspear_with(critic_loss="mse"),
    "global": _dspear_with(candidates=0),  # streams over the whole buffer via sum-trees
}


def names() -> tuple[str, ...]:
    """Every algorithm name, D-SPEAR and the baselines first, then the ablations."""
    return tuple(_REGISTRY)


def get(name: str) -> LearnerConfig:
    """The frozen config of algorithm ``name``; ValueError listing the valid names if there is none."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown algorithm {name!r}; choose one of: {', '.join(_REGISTRY)}")
    return _REGISTRY[name]
