"""Actor-critic learners (SAC family with a tanh-Gaussian actor; TD3/DDPG with a deterministic actor).

One frozen ``LearnerConfig`` describes an algorithm (``algorithms.py`` names them); one ``TrainState`` holds
one seed's learner; ``make_update(config)`` returns the pure update step

    update(train_state, replay_state, key) -> (train_state, replay_state, metrics)

which samples the critic and actor batches through ``replay.sample``, takes a critic step, writes
max_j |δ_j| back as the critic batch's priorities, takes an actor (and temperature) step on the actor batch
and moves the targets by Polyak averaging. The caller jits it and vmaps it over seeds.

Static vs traced: every ``LearnerConfig`` field is static (baked into the compiled computation; a different value
compiles a new one). The replay's numeric settings (α_c, β_a, λ_min, ε) are arrays in ``ReplayState.params``
and can be varied per seed inside one vmapped computation.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from dspear_jax import losses, networks, replay

ACTORS = ("tanh_gaussian", "deterministic")
CRITIC_LOSSES = ("huber", "mse")

Metrics = dict[str, jax.Array]


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """One algorithm: its replay modes, networks, losses and optimisation settings.

    Defaults: docs/design.md, "Settings of every algorithm".

    Attributes:
      replay: how the critic and actor batches are drawn (see ``replay.ReplayConfig``); its capacity is set by
        the training computation with ``dataclasses.replace``.
      actor: "tanh_gaussian" (SAC: stochastic actor, entropy bonus, tuned temperature) or "deterministic"
        (TD3/DDPG: μ(s), no entropy term, Gaussian exploration noise).
      n_critics: critics in the ensemble; the target takes their minimum (2 = twin critics, 1 = DDPG).
      critic_loss: "huber" (Huber_δ(Q − y), D-SPEAR) or "mse" (½(Q − y)²).
      huber_delta: δ of the Huber critic loss (``critic_loss="huber"`` only).
      hidden: hidden layer widths of every MLP (actor and each critic).
      actor_lr: Adam learning rate of the actor.
      critic_lr: Adam learning rate of the critics.
      alpha_lr: Adam learning rate of the temperature α (tanh-Gaussian actor only).
      init_alpha: initial temperature α (tanh-Gaussian actor only).
      target_entropy: temperature target H̄; None means −dim(A).
      gamma: discount γ.
      tau: Polyak rate of the target networks, θ̄ ← τθ + (1 − τ)θ̄.
      policy_delay: the actor and the targets move every ``policy_delay`` updates (TD3: 2); critics every update.
      target_noise: std of the Gaussian noise added to the target action μ̄(s') (TD3 target smoothing: 0.2).
      target_noise_clip: the target noise is clipped to ±this (TD3: 0.5).
      exploration_noise: std of the Gaussian noise ``make_policy`` adds to μ(s) (deterministic actor only).
    """

    replay: replay.ReplayConfig
    actor: str = "tanh_gaussian"
    n_critics: int = 2
    critic_loss: str = "huber"
    huber_delta: float = 0.1
    hidden: tuple[int, ...] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    init_alpha: float = 1.0
    target_entropy: float | None = None
    gamma: float = 0.99
    tau: float = 0.005
    policy_delay: int = 1
    target_noise: float = 0.0
    target_noise_clip: float = 0.0
    exploration_noise: float = 0.1

    def __post_init__(self):
        def need(ok: bool, message: str):
            if not ok:
                raise ValueError(f"LearnerConfig: {message}")

        need(isinstance(self.replay, replay.ReplayConfig),
             f"replay must be a replay.ReplayConfig, got {type(self.replay).__name__}")
        need(self.actor in ACTORS, f"actor must be one of {ACTORS}, got {self.actor!r}")
        need(self.critic_loss in CRITIC_LOSSES, f"critic_loss must be one of {CRITIC_LOSSES}, got {self.critic_loss!r}")
        need(isinstance(self.hidden, tuple) and len(self.hidden) > 0
             and all(isinstance(w, int) and w > 0 for w in self.hidden),
             f"hidden must be a non-empty tuple of positive ints such as (256, 256), got {self.hidden!r}")
        for name in ("n_critics", "policy_delay"):
            value = getattr(self, name)
            need(isinstance(value, int) and value >= 1, f"{name} must be an int >= 1, got {value!r}")
        for name in ("huber_delta", "actor_lr", "critic_lr", "alpha_lr", "init_alpha"):
            need(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("target_noise", "target_noise_clip", "exploration_noise"):
            need(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)!r}")
        need(0.0 <= self.gamma <= 1.0, f"gamma must lie in [0, 1], got {self.gamma}")
        need(0.0 < self.tau <= 1.0, f"tau must lie in (0, 1], got {self.tau}")
        need(self.actor == "deterministic" or self.target_noise == 0.0,
             "target_noise smooths a deterministic target action; the tanh-Gaussian actor samples a' instead: "
             "set target_noise=0")


@struct.dataclass
class TrainState:
    """One seed's learner. Leaves are arrays (vmap over a leading seed axis); ``action_size`` is static.

    Fields:
      actor_params, critic_params: online networks (critic parameters stacked on the ensemble axis).
      target_critic_params: Polyak-averaged critics used in the target y.
      target_actor_params: Polyak-averaged μ̄ for the deterministic actor's target action; None for SAC.
      actor_opt_state, critic_opt_state: Adam states.
      log_alpha, alpha_opt_state: temperature log α (float32 scalar) and its Adam state; None for deterministic.
      step: int32, updates done so far (drives the policy delay).
      key: this seed's PRNG key for the training computation (acting, environment); ``update`` never reads it,
        its randomness comes from its ``key`` argument.
      action_size: dim(A).
    """

    actor_params: Any
    critic_params: Any
    target_critic_params: Any
    target_actor_params: Any
    actor_opt_state: Any
    critic_opt_state: Any
    log_alpha: jax.Array | None
    alpha_opt_state: Any
    step: jax.Array
    key: jax.Array
    action_size: int = struct.field(pytree_node=False)


def actor_module(kind: str, hidden: tuple[int, ...], action_size: int):
    """The actor network of ``LearnerConfig.actor`` ``kind`` (``policy`` rebuilds exported actors with it)."""
    if kind == "tanh_gaussian":
        return networks.TanhGaussianActor(hidden, action_size)
    return networks.DeterministicActor(hidden, action_size)


def deterministic_action(kind: str, actor, params, obs: jax.Array) -> jax.Array:
    """The evaluation action of ``actor`` (``actor_module``'s, of ``kind``): tanh(mean) of the tanh-Gaussian
    actor, μ(s) of the deterministic one; every deterministic episode acts with it (``make_policy``, ``policy``)."""
    if kind == "tanh_gaussian":
        mean, _ = actor.apply(params, obs)
        return jnp.tanh(mean)
    return actor.apply(params, obs)


def _actor(config: LearnerConfig, action_size: int):
    return actor_module(config.actor, config.hidden, action_size)


def _critics(config: LearnerConfig) -> networks.Critics:
    return networks.Critics(config.hidden, config.n_critics)


def _optimisers(config: LearnerConfig):
    return optax.adam(config.actor_lr), optax.adam(config.critic_lr), optax.adam(config.alpha_lr)


def _target_entropy(config: LearnerConfig, action_size: int) -> float:
    return -float(action_size) if config.target_entropy is None else config.target_entropy


def init_train_state(config: LearnerConfig, obs_size: int, action_size: int, key: jax.Array) -> TrainState:
    """Fresh networks, targets equal to them, Adam states and α = ``init_alpha``; jittable and vmappable."""
    k_actor, k_critic, k_state = jax.random.split(key, 3)
    obs, action = jnp.zeros((obs_size,), jnp.float32), jnp.zeros((action_size,), jnp.float32)
    actor_params = _actor(config, action_size).init(k_actor, obs)
    critic_params = _critics(config).init(k_critic, obs, action)
    actor_opt, critic_opt, alpha_opt = _optimisers(config)
    stochastic = config.actor == "tanh_gaussian"
    log_alpha = jnp.log(jnp.float32(config.init_alpha)) if stochastic else None
    return TrainState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=critic_params,
        target_actor_params=None if stochastic else actor_params,
        actor_opt_state=actor_opt.init(actor_params),
        critic_opt_state=critic_opt.init(critic_params),
        log_alpha=log_alpha,
        alpha_opt_state=alpha_opt.init(log_alpha) if stochastic else None,
        step=jnp.int32(0),
        key=k_state,
        action_size=action_size,
    )


def make_update(config: LearnerConfig) -> Callable[[TrainState, replay.ReplayState, jax.Array],
                                                   tuple[TrainState, replay.ReplayState, Metrics]]:
    """The update step for ``config`` (pure; jit and vmap it at the call site).

    Metrics (float32 scalars): critic_loss (per critic, batch mean), actor_loss, alpha (0 for deterministic
    actors), entropy (−mean log π of fresh actions on the actor batch; NaN for deterministic actors, whose
    entropy is undefined), lam, cv (from the replay), td_critic (mean max_j |δ_j| of the critic batch, the
    values written back), td_actor (mean stored |δ| of the actor batch when drawn), q_mean (mean Q(s, a) of
    the critic batch over critics).
    """
    actor_opt, critic_opt, alpha_opt = _optimisers(config)
    critics = _critics(config)
    stochastic = config.actor == "tanh_gaussian"

    def update(ts: TrainState, rs: replay.ReplayState, key: jax.Array):
        actor = _actor(config, ts.action_size)
        k_sample, k_target, k_actor = jax.random.split(key, 3)
        out = replay.sample(rs, k_sample)
        cb, ab = out.critic, out.actor
        alpha = jnp.exp(ts.log_alpha) if stochastic else jnp.float32(0.0)

        # Target y from the target critics at (s', a'); a' ~ π(·|s') or a smoothed μ̄(s').
        if stochastic:
            next_action, next_log_prob = networks.sample_tanh_gaussian(
                *actor.apply(ts.actor_params, cb.next_obs), k_target)
        else:
            next_action = actor.apply(ts.target_actor_params, cb.next_obs)
            if config.target_noise > 0:
                noise = config.target_noise * jax.random.normal(k_target, next_action.shape)
                noise = jnp.clip(noise, -config.target_noise_clip, config.target_noise_clip)
                next_action = jnp.clip(next_action + noise, -1.0, 1.0)
            next_log_prob = jnp.zeros(next_action.shape[:-1])
        next_qs = critics.apply(ts.target_critic_params, cb.next_obs, next_action)
        target = losses.sac_target(cb.reward, cb.terminal, next_qs, next_log_prob, alpha, config.gamma)

        # Critic step; its TD errors become the critic batch's new priorities.
        def critic_objective(params):
            qs = critics.apply(params, cb.obs, cb.action)
            loss, td = losses.critic_loss(qs, target, out.critic_weight, config.critic_loss, config.huber_delta)
            return loss, (td, qs)

        (critic_loss, (td, qs)), critic_grads = jax.value_and_grad(critic_objective, has_aux=True)(ts.critic_params)
        critic_updates, critic_opt_state = critic_opt.update(critic_grads, ts.critic_opt_state, ts.critic_params)
        critic_params = optax.apply_updates(ts.critic_params, critic_updates)
        td_abs = jnp.max(jnp.abs(td), axis=0)
        td_actor = jnp.mean(rs.td_abs[out.actor_idx])  # stored |δ| that drew the actor batch
        rs = replay.set_priorities(rs, out.critic_idx, td_abs)

        # Actor step on the actor batch, against the freshly updated critics.
        def actor_objective(params):
            if stochastic:
                action, log_prob = networks.sample_tanh_gaussian(*actor.apply(params, ab.obs), k_actor)
                loss = losses.sac_actor_loss(critics.apply(critic_params, ab.obs, action), log_prob, alpha,
                                             out.actor_weight)
                return loss, log_prob
            q_first = critics.apply(critic_params, ab.obs, actor.apply(params, ab.obs))[0]
            return losses.deterministic_actor_loss(q_first, out.actor_weight), jnp.zeros(q_first.shape)

        (actor_loss, log_prob), actor_grads = jax.value_and_grad(actor_objective, has_aux=True)(ts.actor_params)
        actor_updates, actor_opt_state = actor_opt.update(actor_grads, ts.actor_opt_state, ts.actor_params)
        actor_params = optax.apply_updates(ts.actor_params, actor_updates)
        new = dict(actor_params=actor_params, actor_opt_state=actor_opt_state)

        # Temperature step on the actor batch's log π, towards the target entropy.
        if stochastic:
            alpha_objective = lambda la: losses.temperature_loss(  # noqa: E731
                la, log_prob, _target_entropy(config, ts.action_size), out.actor_weight)
            alpha_updates, new["alpha_opt_state"] = alpha_opt.update(
                jax.grad(alpha_objective)(ts.log_alpha), ts.alpha_opt_state, ts.log_alpha)
            new["log_alpha"] = optax.apply_updates(ts.log_alpha, alpha_updates)

        # Polyak targets (from the updated online networks).
        new["target_critic_params"] = optax.incremental_update(critic_params, ts.target_critic_params, config.tau)
        if not stochastic:
            new["target_actor_params"] = optax.incremental_update(actor_params, ts.target_actor_params, config.tau)

        # Policy delay (TD3): the actor, temperature and targets keep their old values between actor updates.
        if config.policy_delay > 1:
            move = ts.step % config.policy_delay == 0
            new = {name: jax.tree.map(lambda a, b: jnp.where(move, a, b), value, getattr(ts, name))
                   for name, value in new.items()}

        ts = ts.replace(critic_params=critic_params, critic_opt_state=critic_opt_state, step=ts.step + 1, **new)
        metrics = {
            "critic_loss": critic_loss / config.n_critics,
            "actor_loss": actor_loss,
            "alpha": alpha,
            "entropy": -jnp.mean(log_prob) if stochastic else jnp.float32(jnp.nan),
            "lam": out.lam,
            "cv": out.cv,
            "td_critic": jnp.mean(td_abs),
            "td_actor": td_actor,
            "q_mean": jnp.mean(qs),
        }
        return ts, rs, metrics

    return update


def make_policy(config: LearnerConfig) -> Callable[[TrainState, jax.Array, jax.Array, bool], jax.Array]:
    """``act(train_state, obs, key, deterministic) -> action in [-1, 1]``.

    ``act`` takes the whole ``TrainState`` (it reads ``actor_params`` and the static ``action_size``); ``obs``
    may have any leading batch shape; ``deterministic`` is a Python bool (static). Exploration
    (deterministic=False): the tanh-Gaussian actor samples a ~ π(·|s); the deterministic actor adds
    N(0, exploration_noise²) to μ(s) and clips. Evaluation (deterministic=True): tanh(mean) or μ(s).
    """

    def act(ts: TrainState, obs: jax.Array, key: jax.Array, deterministic: bool) -> jax.Array:
        actor = _actor(config, ts.action_size)
        if deterministic:
            return deterministic_action(config.actor, actor, ts.actor_params, obs)
        if config.actor == "tanh_gaussian":
            return networks.sample_tanh_gaussian(*actor.apply(ts.actor_params, obs), key)[0]
        action = actor.apply(ts.actor_params, obs)
        noise = config.exploration_noise * jax.random.normal(key, action.shape)
        return jnp.clip(action + noise, -1.0, 1.0)

    return act
