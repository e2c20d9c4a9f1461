"""The single run: its config, state and logs, and the pure pieces of one run's training computation. This module owns
``TrainConfig``, ``RunState``, ``ChunkLog`` (built by ``chunk_log`` on both paths) and ``make_train``; everything that
runs many of them is built on it: ``dspear_jax.group`` (several algorithms' batches of runs as one compiled computation,
chunk by chunk, evaluations in ``dspear_jax.lanes``), ``dspear_jax.host_loop`` (environments stepped on the host)
and ``dspear_jax.runner`` (the loop that trains, checkpoints and logs them). Nothing here imports those.

``make_train(learner_config, train_config, env)`` returns a ``Trainer`` of pure functions for ONE run (seed):

    trainer.init(key)                             -> RunState
    trainer.choose_action(run, obs, step)         -> (RunState, K actions: uniform-random in warm-up, else the policy's)
    trainer.record(run, action, outcome, step)    -> (RunState, stats): store K transitions, then K updates
    trainer.act(learner, obs, key, deterministic) -> actions

Seeds (and configs that differ only in numbers, e.g. a λ_min sweep through ``ReplayState.params``) are a vmap of
these over runs; ``start_step`` stays shared and unbatched, so the warm-up test is a real branch (``lax.cond``)
under vmap instead of a select that would run the updates anyway. Host work (logging, checkpoints, progress) happens
only between chunks (``loop.train`` drives them).

With ``envs_per_seed`` K > 1 an iteration steps K environments, stores K transitions and does K updates: the
update-to-data ratio stays 1 and the step budget is unchanged.

The environment is any object of the contract ``envs.base.Env``: ``reset(key)``, ``step(state, action)``,
``observation_size``, ``action_size`` and ``horizon``, whose states carry ``obs``, ``reward``, ``done``,
``truncated`` and ``info["final_obs"]`` (the observation that ended the step, before an auto-reset replaced
``obs``). A state's ``metrics["diverged"]``, where the env reports it, counts the training envs whose simulation
diverged (and restarted) in each chunk: ``ChunkLog.train_diverged``.
``dspear_jax`` imports only that contract of ``envs`` (``envs.base``), no environment.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from dspear_jax import lanes as eval_lanes, learners, replay
from dspear_jax.transition import Transition
from envs.base import Env


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The protocol of one run (defaults: the paper's).

    Attributes:
      total_steps: environment steps per run (seed).
      warmup_steps: first steps taken with uniform-random actions and no updates.
      envs_per_seed: K environments stepped per iteration, each followed by one update (UTD ratio 1).
      eval_every: environment steps between evaluations; also the length of one compiled chunk.
      eval_episodes: deterministic evaluation episodes per evaluation, run as a batch of parallel envs.
      capacity: replay slots; None means ``total_steps`` (no overwrite, as in the paper).
    """

    total_steps: int = 250_000
    warmup_steps: int = 5_000
    envs_per_seed: int = 1
    eval_every: int = 5_000
    eval_episodes: int = 10
    capacity: int | None = None

    def __post_init__(self):
        def need(ok, message):
            if not ok:
                raise ValueError(f"TrainConfig: {message}")

        for name in ("total_steps", "warmup_steps", "envs_per_seed", "eval_every", "eval_episodes"):
            value = getattr(self, name)
            need(isinstance(value, int) and value >= (0 if name == "warmup_steps" else 1),
                 f"{name} must be a positive int, got {value!r}")
        need(self.eval_every % self.envs_per_seed == 0,
             f"eval_every ({self.eval_every}) must be a multiple of envs_per_seed ({self.envs_per_seed})")
        need(self.total_steps % self.eval_every == 0,
             f"total_steps ({self.total_steps}) must be a multiple of eval_every ({self.eval_every})")
        need(self.warmup_steps < self.total_steps,
             f"warmup_steps ({self.warmup_steps}) must be below total_steps ({self.total_steps})")
        need(self.capacity is None or self.capacity >= self.envs_per_seed,
             f"capacity must hold at least one iteration's {self.envs_per_seed} transitions")

    @property
    def n_chunks(self) -> int:
        return self.total_steps // self.eval_every

    @property
    def buffer_capacity(self) -> int:
        return self.total_steps if self.capacity is None else self.capacity


@struct.dataclass
class RunState:
    """Everything one run needs to continue: learner, replay, its K environments, RNG, step, episode sums."""

    learner: learners.TrainState
    buffer: replay.ReplayState
    env_state: Any  # K environment states (leading axis K)
    key: jax.Array
    step: jax.Array  # int32, environment steps taken
    episode_return: jax.Array  # float32[K], return of each env's current training episode
    evals: Any = None  # EvalLanes: the evaluations in flight (None when the envs are host-stepped)


@struct.dataclass
class ChunkLog:
    """What a chunk reports to the host. ``metrics`` are learner metrics averaged over the chunk's updates."""

    step: jax.Array  # int32, environment steps at the end of the chunk (0: no chunk, an empty pipeline slot)
    eval_returns: jax.Array  # float32[eval_episodes]
    eval_metrics: dict[str, jax.Array]  # per-episode mean of each env metric (e.g. success), [eval_episodes]
    train_return: jax.Array  # float32, mean return of training episodes finished in the chunk (NaN if none)
    train_diverged: jax.Array  # float32, training env steps of the chunk whose simulation diverged (env restarted)
    metrics: dict[str, jax.Array]
    finite: jax.Array  # bool, all learner parameters finite at the end of the chunk


def summarise(stats, axis: int, xp=jnp) -> tuple[dict, tuple]:
    """Iterations' statistics from ``Trainer.record`` (each run's, stacked on ``axis``) -> (learner metrics averaged
    over each run's updates, (sum and count of each run's finished training-episode returns, count of its diverged
    env steps)). ``xp``: ``jnp`` inside a computation, ``np`` on the host, where numpy sums the iterations (its
    pairwise sums along ``axis`` 1 are what the host-stepped runs have always logged)."""
    metrics, trained, (ret_sum, ret_count, diverged) = stats
    weight = trained.astype(xp.float32)
    metrics = jax.tree.map(lambda x: (x * weight).sum(axis) / xp.maximum(weight.sum(axis), 1.0), metrics)
    return metrics, (ret_sum.sum(axis), ret_count.sum(axis), diverged.sum(axis))


def chunk_log(step, summary: tuple[dict, tuple], params, eval_returns, eval_metrics: dict, xp=jnp) -> ChunkLog:
    """The log of a chunk of runs (leading axis: runs) at ``step``: its iterations' ``summary`` (``summarise``'s),
    whether every leaf of ``params`` is finite per run, and its evaluation (zeros where the fused computation's lanes
    fill it in later). ``xp`` as for ``summarise``."""
    metrics, (ret_sum, count, diverged) = summary
    finite = xp.all(xp.stack([xp.all(xp.isfinite(x), axis=tuple(range(1, x.ndim))) for x in jax.tree.leaves(params)]),
                    axis=0)
    return ChunkLog(step=step, eval_returns=eval_returns, eval_metrics=eval_metrics,
                    train_return=xp.where(count > 0, ret_sum / xp.maximum(count, 1.0), xp.nan),
                    train_diverged=diverged, metrics=metrics, finite=finite)


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The pure pieces of one run's training computation; see the module docstring."""

    learner_config: learners.LearnerConfig
    train_config: TrainConfig
    env: Env
    init: Callable[[jax.Array], RunState]
    choose_action: Callable[..., tuple[RunState, jax.Array]]  # (run, obs, step) -> (run, K actions)
    record: Callable[..., tuple[RunState, tuple]]  # (run, action, K env States, step): store K transitions, K updates
    act: Callable[..., jax.Array]  # (learner, obs, key, deterministic) -> actions
    lanes: int  # evaluation lanes L a fused computation needs (``lanes.EvalLanes``)


def _check_env(env) -> None:
    missing = [name for name in ("reset", "step", "observation_size", "action_size", "horizon")
               if not hasattr(env, name)]
    if missing:
        raise TypeError(f"make_train: the environment lacks {missing}; it needs reset(key), step(state, action), "
                        "observation_size, action_size and horizon (see envs.base.Env)")


def make_train(learner_config: learners.LearnerConfig, train_config: TrainConfig, env: Env,
               host_stepped: bool = False) -> Trainer:
    """Build one run's training computation for ``env`` (jit and vmap its functions at the call site).

    ``host_stepped``: ``env`` is stepped outside the computation (robosuite: ``dspear_jax.host_loop``); then ``init``
    leaves ``RunState.env_state`` as the K current observations (zeros until the host resets its envs) and
    only ``choose_action``/``record`` are used.
    """
    _check_env(env)
    cfg = train_config
    if cfg.warmup_steps < learner_config.replay.batch_size:
        raise ValueError(f"warmup_steps ({cfg.warmup_steps}) must be at least the batch size "
                         f"({learner_config.replay.batch_size}): the first update samples a full batch")
    learner_config = dataclasses.replace(
        learner_config, replay=dataclasses.replace(learner_config.replay, capacity=cfg.buffer_capacity))
    k_envs = cfg.envs_per_seed
    update = learners.make_update(learner_config)
    act = learners.make_policy(learner_config)
    obs_size, action_size = env.observation_size, env.action_size
    reset_many = jax.vmap(env.reset)

    # Enough evaluation lanes that each evaluation's horizon steps fit in the iterations of L chunks.
    lanes = -(-env.horizon // (cfg.eval_every // k_envs))

    def init_learner(key: jax.Array):
        ts = learners.init_train_state(learner_config, obs_size, action_size, key)
        example = Transition(obs=jnp.zeros(obs_size), action=jnp.zeros(action_size), reward=jnp.float32(0),
                             next_obs=jnp.zeros(obs_size), terminal=jnp.float32(0), truncated=jnp.float32(0))
        return ts, replay.init(learner_config.replay, example)

    def init(key: jax.Array) -> RunState:
        k_learner, k_env, k_run = jax.random.split(key, 3)
        ts, rs = init_learner(k_learner)
        env_state = (jnp.zeros((k_envs, obs_size)) if host_stepped
                     else reset_many(jax.random.split(k_env, k_envs)))
        evals = None if host_stepped else empty_lanes(ts, jax.random.fold_in(k_env, 1))
        return RunState(learner=ts, buffer=rs, env_state=env_state, key=k_run, step=jnp.int32(0),
                        episode_return=jnp.zeros(k_envs), evals=evals)

    def empty_lanes(ts: learners.TrainState, key: jax.Array) -> eval_lanes.EvalLanes:
        """L lanes marked done (so they never count) holding an empty log (step 0)."""
        done = jax.vmap(lambda k: eval_lanes.fresh(env, cfg.eval_episodes, ts.actor_params, k).replace(
            steps=jnp.int32(env.horizon)))(jax.random.split(key, lanes))
        no_eval = jnp.zeros(cfg.eval_episodes)
        pending = ChunkLog(step=jnp.int32(0), eval_returns=no_eval, eval_metrics={m: no_eval for m in done.metric_sums},
                           train_return=jnp.float32(jnp.nan), train_diverged=jnp.float32(0),
                           metrics=jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shapes),
                           finite=jnp.bool_(True))
        return done.replace(pending=jax.tree.map(lambda x: jnp.broadcast_to(x, (lanes,) + x.shape), pending))

    def learn(ts, rs, key):
        """K updates (one per environment step of this iteration); metrics averaged over them."""
        def one(carry, k):
            ts, rs = carry
            ts, rs, metrics = update(ts, rs, k)
            return (ts, rs), metrics

        (ts, rs), metrics = jax.lax.scan(one, (ts, rs), jax.random.split(key, k_envs))
        return ts, rs, jax.tree.map(jnp.mean, metrics)

    # Shapes of the metrics, for the warm-up branch that does no update.
    metric_shapes = jax.eval_shape(lambda key: learn(*init_learner(key), key)[2], jax.random.PRNGKey(0))

    def choose_action(run: RunState, obs: jax.Array, step: jax.Array):
        """The K actions for ``obs``: uniform-random during warm-up, else the exploring policy's."""
        k_act, k_random, k_next = jax.random.split(run.key, 3)
        policy_action = act(run.learner, obs, k_act, False)
        random_action = jax.random.uniform(k_random, policy_action.shape, minval=-1.0, maxval=1.0)
        return run.replace(key=k_next), jnp.where(step < cfg.warmup_steps, random_action, policy_action)

    def current_obs(run: RunState) -> jax.Array:
        return run.env_state if host_stepped else run.env_state.obs

    def record(run: RunState, action, outcome, step: jax.Array):
        """Store the K transitions from ``run``'s current observations and do K updates (none during warm-up).

        ``outcome`` is the step's env state (leading axis K): its ``reward``, ``done``, ``truncated``,
        ``info["final_obs"]`` and ``metrics["diverged"]`` (0 where the env does not report it) are read.
        The observations are read from ``run`` rather than passed in, so a caller that donates ``run`` never
        hands the same buffer in twice.
        """
        obs = current_obs(run)
        k_learn, k_next = jax.random.split(run.key)
        warm = step < cfg.warmup_steps
        truncated = outcome.truncated.astype(jnp.float32)
        done = outcome.done.astype(jnp.float32)
        diverged = outcome.metrics.get("diverged", jnp.zeros_like(outcome.reward))
        transition = Transition(obs=obs, action=action, reward=outcome.reward.astype(jnp.float32),
                                next_obs=outcome.info["final_obs"], terminal=done * (1.0 - truncated),
                                truncated=truncated)
        rs = replay.add(run.buffer, transition)
        zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shapes)
        ts, rs, metrics = jax.lax.cond(warm, lambda: (run.learner, rs, zeros),
                                       lambda: learn(run.learner, rs, k_learn))
        episode_return = run.episode_return + transition.reward
        finished = (jnp.sum(episode_return * done), jnp.sum(done), jnp.sum(diverged.astype(jnp.float32)))
        run = run.replace(learner=ts, buffer=rs, key=k_next, step=run.step + k_envs,
                          episode_return=episode_return * (1.0 - done))
        return run, (metrics, ~warm, finished)

    return Trainer(learner_config=learner_config, train_config=cfg, env=env, init=init,
                   choose_action=choose_action, record=record, act=act, lanes=lanes)
