"""The training program: warm-up, one update per environment step, periodic evaluation, in compiled chunks.

``make_train(learner_config, train_config, env)`` returns a ``Trainer`` of pure functions for ONE run (seed):

    trainer.init(key)                     -> RunState
    trainer.chunk(run_state, start_step)  -> (RunState, completed ChunkLog, this chunk's ChunkLog)
    trainer.drain(run_state)              -> (RunState, the last L ChunkLogs)

A chunk is ``eval_every`` environment steps; its evaluation then runs in a lane during the next chunks
(``EvalLanes``), so a chunk completes the log of the chunk L earlier and ``drain`` the last ones.

Seeds (and configs that differ only in numbers, e.g. a λ_min sweep through ``ReplayState.params``) are
``jax.vmap(trainer.chunk, in_axes=(0, None))``; several algorithms' batches of runs are one ``Group``, whose
chunk steps all their environments as one batch; ``start_step`` is shared and unbatched, so the warm-up test stays a
real branch (``lax.cond``) under vmap instead of a select that would run the updates anyway. Host work (logging,
checkpoints, progress) happens only between chunks (``experiments/`` drives them).

With ``envs_per_seed`` K > 1 an iteration steps K environments, stores K transitions and does K updates: the
update-to-data ratio stays 1 and the step budget is unchanged.

The environment is any object with ``reset(key)``, ``step(state, action)``, ``observation_size``,
``action_size`` and ``horizon`` whose states carry ``obs``, ``reward``, ``done``, ``truncated`` and
``info["final_obs"]`` (the observation that ended the step, before an auto-reset replaced ``obs``); see ``Env``.
``dspear_jax`` imports no environment package.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from dspear_jax import learners, replay
from dspear_jax.transition import Transition


class EnvState(Protocol):
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    info: dict[str, Any]


class Env(Protocol):
    """A pure-JAX environment with auto-reset inside ``step`` (MJX Lift/Door, or any jittable task)."""

    observation_size: int
    action_size: int
    horizon: int

    def reset(self, key: jax.Array) -> EnvState: ...

    def step(self, state: EnvState, action: jax.Array) -> EnvState: ...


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
    metrics: dict[str, jax.Array]
    finite: jax.Array  # bool, all learner parameters finite at the end of the chunk


@struct.dataclass
class EvalLanes:
    """The fused program's evaluations in flight: ``L`` lanes of ``eval_episodes`` environments each.

    An evaluation is ``horizon`` sequential environment steps: on a GPU, where a step's latency barely depends
    on the batch, running them after each chunk would cost as much as hundreds of training iterations. So the
    evaluation that follows chunk c is started in a lane and advanced one step per training iteration, in the same
    batched environment step as the training envs; ``L = ceil(horizon / iterations per chunk)`` lanes suffice,
    and the log of chunk c is complete, and reported, at the end of chunk c + L (``Group.drain`` finishes the
    last ones). Each lane holds the policy as it was when its chunk ended, so its episodes are those the
    sequential evaluation would run (to float rounding; ``Group.evaluate`` is one lane run alone).

    Leading axis L on every field; ``pending`` is the log of the chunk the lane evaluates (step 0: empty lane).
    """

    actor_params: Any  # the policy when the lane's chunk ended
    env_state: Any  # [L, eval_episodes] environment states
    key: jax.Array  # [L] the evaluation key (the sequential evaluation's)
    steps: jax.Array  # int32[L], environment steps taken (the lane is done at ``horizon``)
    alive: jax.Array  # float32[L, eval_episodes], 1 until the episode's first ``done``
    total: jax.Array  # float32[L, eval_episodes], return so far
    metric_sums: dict[str, jax.Array]  # float32[L, eval_episodes] per env metric, summed over the alive steps
    alive_steps: jax.Array  # float32[L, eval_episodes], the steps counted in ``metric_sums``
    pending: ChunkLog  # [L] the lane's chunk's log; its evaluation fields are filled when the lane is done


@struct.dataclass
class Outcome:
    """What one environment step reports to the learner (leading axis K)."""

    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    final_obs: jax.Array  # the observation the step reached, before an auto-reset replaced it

    @classmethod
    def of(cls, env_state) -> "Outcome":
        return cls(reward=env_state.reward, done=env_state.done, truncated=env_state.truncated,
                   final_obs=env_state.info["final_obs"])


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The compiled-program pieces of one run; see the module docstring. ``chunk``, ``train_steps`` and
    ``evaluate`` are those of a ``Group`` of this one run."""

    learner_config: learners.LearnerConfig
    train_config: TrainConfig
    env: Env
    init: Callable[[jax.Array], RunState]
    choose_action: Callable[..., tuple[RunState, jax.Array]]  # (run, obs, step) -> (run, K actions)
    record: Callable[..., tuple[RunState, tuple]]  # (run, action, Outcome, step): store K transitions, K updates
    act: Callable[..., jax.Array]  # (learner, obs, key, deterministic) -> actions
    lanes: int  # evaluation lanes L (EvalLanes)

    def chunk(self, run: RunState, start_step: jax.Array) -> tuple[RunState, ChunkLog, ChunkLog]:
        """(run, the log completed by this chunk (of the chunk L earlier; step 0 if none), this chunk's log
        without its evaluation)."""
        runs, done, current = Group({"": self}).chunk({"": _one(run)}, start_step)
        return _only(runs[""]), _only(done[""]), _only(current[""])

    def drain(self, run: RunState) -> tuple[RunState, ChunkLog]:
        """Finish the evaluations in flight: (run, their L logs, leading axis L, step 0 where a lane was empty)."""
        runs, logs = Group({"": self}).drain({"": _one(run)})
        return _only(runs[""]), _only(logs[""])

    def train_steps(self, run: RunState, start_step: jax.Array, n_steps: int):
        """``n_steps`` environment steps (static, a multiple of K) from ``start_step``, each with its update.

        Returns (run, metrics averaged over the updates, (sum, count) of finished training-episode returns).
        """
        runs, metrics, returns = Group({"": self}).train_steps({"": _one(run)}, start_step, n_steps)
        return _only(runs[""]), _only(metrics[""]), _only(returns[""])

    def evaluate(self, ts: learners.TrainState, key: jax.Array):
        """``eval_episodes`` deterministic episodes of ``horizon`` steps as a batch; (returns, metric means)."""
        return _only(Group({"": self}).evaluate({"": _one(ts)}, {"": key[None]})[""])


def _check_env(env) -> None:
    missing = [name for name in ("reset", "step", "observation_size", "action_size", "horizon")
               if not hasattr(env, name)]
    if missing:
        raise TypeError(f"make_train: the environment lacks {missing}; it needs reset(key), step(state, action), "
                        "observation_size, action_size and horizon (see dspear_jax.train.Env)")


def make_train(learner_config: learners.LearnerConfig, train_config: TrainConfig, env: Env,
               host_stepped: bool = False) -> Trainer:
    """Build one run's training program for ``env`` (jit and vmap its functions at the call site).

    ``host_stepped``: ``env`` is stepped outside the program (robosuite: ``dspear_jax.host_loop``); then ``init``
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

    def empty_lanes(ts: learners.TrainState, key: jax.Array) -> EvalLanes:
        """L lanes marked done (so they never count) holding an empty log (step 0)."""
        done = jax.vmap(lambda k: _fresh_lane(env, cfg.eval_episodes, ts.actor_params, k).replace(
            steps=jnp.int32(env.horizon)))(jax.random.split(key, lanes))
        no_eval = jnp.zeros(cfg.eval_episodes)
        pending = ChunkLog(step=jnp.int32(0), eval_returns=no_eval, eval_metrics={m: no_eval for m in done.metric_sums},
                           train_return=jnp.float32(jnp.nan),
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

        ``outcome`` holds the step's ``reward``, ``done``, ``truncated`` and ``final_obs`` (leading axis K).
        The observations are read from ``run`` rather than passed in, so a caller that donates ``run`` never
        hands the same buffer in twice.
        """
        obs = current_obs(run)
        k_learn, k_next = jax.random.split(run.key)
        warm = step < cfg.warmup_steps
        truncated = outcome.truncated.astype(jnp.float32)
        done = outcome.done.astype(jnp.float32)
        transition = Transition(obs=obs, action=action, reward=outcome.reward.astype(jnp.float32),
                                next_obs=outcome.final_obs, terminal=done * (1.0 - truncated), truncated=truncated)
        rs = replay.add(run.buffer, transition)
        zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shapes)
        ts, rs, metrics = jax.lax.cond(warm, lambda: (run.learner, rs, zeros),
                                       lambda: learn(run.learner, rs, k_learn))
        episode_return = run.episode_return + transition.reward
        finished = (jnp.sum(episode_return * done), jnp.sum(done))
        run = run.replace(learner=ts, buffer=rs, key=k_next, step=run.step + k_envs,
                          episode_return=episode_return * (1.0 - done))
        return run, (metrics, ~warm, finished)

    return Trainer(learner_config=learner_config, train_config=cfg, env=env, init=init,
                   choose_action=choose_action, record=record, act=act, lanes=lanes)


def _fresh_lane(env: Env, episodes: int, actor_params, key: jax.Array) -> EvalLanes:
    """One lane (no leading L axis, no pending log) about to evaluate ``actor_params``: ``episodes`` envs reset
    from ``key`` (the sequential evaluation's keys), nothing counted yet."""
    states = jax.vmap(env.reset)(jax.random.split(key, episodes))
    zeros = jnp.zeros(episodes)
    return EvalLanes(actor_params=actor_params, env_state=states, key=key, steps=jnp.int32(0),
                     alive=jnp.ones(episodes), total=zeros, metric_sums={m: zeros for m in states.metrics},
                     alive_steps=zeros, pending=None)


def _means(evals: EvalLanes) -> dict[str, jax.Array]:
    """Each metric's mean over the counted steps of each episode."""
    return {m: v / jnp.maximum(evals.alive_steps, 1.0) for m, v in evals.metric_sums.items()}


def _one(tree):
    return jax.tree.map(lambda x: x[None], tree)


def _only(tree):
    return jax.tree.map(lambda x: x[0], tree)


@dataclasses.dataclass(frozen=True)
class Group:
    """Several algorithms' batches of runs on one environment as ONE program.

    ``runs`` maps each algorithm to its runs batched on a leading axis (any size per algorithm). Every iteration
    each algorithm chooses its actions, then all environments of all runs of all algorithms step as one batch,
    then each algorithm stores and updates: on a GPU a small batch of MJX environments costs nearly what one
    does (the step is latency-bound), so stepping the algorithms' environments together instead of one
    algorithm after the other divides the environment time by the number of algorithms. The evaluations in
    flight (``EvalLanes``) join the same batch. Per run the result is that of the run alone (``Trainer.chunk``
    is the group of one algorithm's one run); ``evaluate`` runs one lane per run on its own.
    """

    trainers: Mapping[str, Trainer]

    def __post_init__(self):
        first = next(iter(self.trainers.values()), None)
        if first is None:
            raise ValueError("Group: no trainers")
        for name, t in self.trainers.items():
            if t.train_config != first.train_config or t.env is not first.env:
                raise ValueError(f"Group: {name!r} has another train config or environment than the first "
                                 "trainer; a group shares both")

    @property
    def _cfg(self) -> TrainConfig:
        return next(iter(self.trainers.values())).train_config

    @property
    def _env(self) -> Env:
        return next(iter(self.trainers.values())).env

    @property
    def _lanes(self) -> int:
        return next(iter(self.trainers.values())).lanes

    def _step_together(self, env_states: dict, actions: dict) -> dict:
        """One ``env.step`` over every (algorithm, run, env) at once; each algorithm's new states back."""
        names = list(self.trainers)
        sizes = [jax.tree.leaves(env_states[a])[0].shape[0] for a in names]
        step = jax.vmap(jax.vmap(self._env.step))  # over runs, then K envs
        if len(names) == 1:  # nothing to join: no stacked copy of the states
            return {names[0]: step(env_states[names[0]], actions[names[0]])}
        if len(set(sizes)) == 1:
            # Stacked on a new leading axis, so each algorithm's run axis keeps its sharding over devices
            # (concatenating sharded run axes would move runs between devices every step).
            stack = lambda trees: jax.tree.map(lambda *xs: jnp.stack(xs), *trees)  # noqa: E731
            stepped = jax.vmap(step)(stack([env_states[a] for a in names]), stack([actions[a] for a in names]))
            return {a: jax.tree.map(lambda x, i=i: x[i], stepped) for i, a in enumerate(names)}
        concat = lambda trees: jax.tree.map(lambda *xs: jnp.concatenate(xs), *trees)  # noqa: E731
        stepped = step(concat([env_states[a] for a in names]), concat([actions[a] for a in names]))
        offsets = np.cumsum([0] + sizes)
        return {a: jax.tree.map(lambda x, o=o, n=n: x[o:o + n], stepped)
                for a, o, n in zip(names, offsets[:-1], sizes)}

    def _lane_actions(self, learners_: dict, evals: dict) -> dict:
        """Each lane's deterministic actions from its own policy snapshot: {algo: [runs, L, episodes, A]}."""
        def of_run(t, ts, ev):
            return jax.vmap(lambda p, obs, k: t.act(ts.replace(actor_params=p), obs, k, True))(
                ev.actor_params, ev.env_state.obs, ev.key)

        return {a: jax.vmap(lambda ts, ev, t=t: of_run(t, ts, ev))(learners_[a], evals[a])
                for a, t in self.trainers.items()}

    @staticmethod
    def _flat(x: jax.Array) -> jax.Array:
        """[runs, L, episodes, ...] -> [runs, L * episodes, ...]: lanes as envs of one batch."""
        # Sizes spelled out, not -1: MJX states hold zero-size arrays, for which -1 is undefined.
        return x.reshape(x.shape[:1] + (x.shape[1] * x.shape[2],) + x.shape[3:])

    @staticmethod
    def _unflat(x: jax.Array, lanes: int) -> jax.Array:
        return x.reshape(x.shape[:1] + (lanes, x.shape[1] // lanes) + x.shape[2:])

    def _step_lanes(self, learners_: dict, evals: dict, n_steps: int) -> dict:
        """``n_steps`` steps of the lanes alone (no training envs), all algorithms' as one batch."""
        def one(evals, _):
            actions = self._lane_actions(learners_, evals)
            stepped = self._step_together({a: jax.tree.map(self._flat, ev.env_state) for a, ev in evals.items()},
                                          {a: self._flat(x) for a, x in actions.items()})
            return {a: jax.vmap(self._advance_lanes)(ev, jax.tree.map(
                lambda x, n=ev.steps.shape[1]: self._unflat(x, n), stepped[a])) for a, ev in evals.items()}, None

        return jax.lax.scan(one, evals, None, length=n_steps)[0]

    def _advance_lanes(self, evals: EvalLanes, stepped) -> EvalLanes:
        """One run's lanes after one step (``stepped``: their new env states); done lanes only keep stepping.
        Selected with ``where``, not multiplied by a mask, so nothing a done lane's envs do reaches its result."""
        counted = (evals.alive > 0) & (evals.steps < self._env.horizon)[:, None]
        add = lambda total, x: jnp.where(counted, total + x, total)  # noqa: E731
        return evals.replace(
            env_state=stepped, steps=jnp.minimum(evals.steps + 1, self._env.horizon),
            total=add(evals.total, stepped.reward),
            metric_sums={m: add(v, stepped.metrics[m]) for m, v in evals.metric_sums.items()},
            alive_steps=add(evals.alive_steps, 1.0),
            alive=jnp.where(counted & (stepped.done > 0), 0.0, evals.alive))

    def train_steps(self, runs: dict, start_step: jax.Array, n_steps: int):
        """``n_steps`` environment steps (static, a multiple of K) of every run from ``start_step``, each followed
        by its update, the evaluation lanes advancing one step in the same environment batch. Returns (runs,
        {algo: metrics averaged over each run's updates [runs]}, {algo: (sum, count) of each run's finished
        training-episode returns})."""
        k_envs, lanes = self._cfg.envs_per_seed, self._lanes

        def iteration(runs, step):
            acted = {a: jax.vmap(t.choose_action, in_axes=(0, 0, None))(runs[a], runs[a].env_state.obs, step)
                     for a, t in self.trainers.items()}
            lane_actions = self._lane_actions({a: r.learner for a, r in runs.items()},
                                              {a: r.evals for a, r in runs.items()})
            join = lambda train, lane: jnp.concatenate([train, self._flat(lane)], axis=1)  # noqa: E731
            # Per run, the K training envs then the L x episodes evaluation envs: one batch.
            stepped = self._step_together(
                {a: jax.tree.map(join, run.env_state, run.evals.env_state) for a, (run, _) in acted.items()},
                {a: join(action, lane_actions[a]) for a, (_, action) in acted.items()})
            out = {}
            for a, t in self.trainers.items():
                run, action = acted[a]
                train_state = jax.tree.map(lambda x: x[:, :k_envs], stepped[a])
                lane_state = jax.tree.map(lambda x: self._unflat(x[:, k_envs:], lanes), stepped[a])
                run, stats = jax.vmap(t.record, in_axes=(0, 0, 0, None))(run, action, Outcome.of(train_state), step)
                evals = jax.vmap(self._advance_lanes)(run.evals, lane_state)
                out[a] = (run.replace(env_state=train_state, evals=evals), stats)
            return {a: run for a, (run, _) in out.items()}, {a: stats for a, (_, stats) in out.items()}

        steps = start_step + k_envs * jnp.arange(n_steps // k_envs, dtype=jnp.int32)
        runs, stats = jax.lax.scan(iteration, runs, steps)
        metrics, returns = {}, {}
        for a, (m, trained, (ret_sum, ret_count)) in stats.items():  # leading axes [iterations, runs]
            weight = trained.astype(jnp.float32)
            metrics[a] = jax.tree.map(lambda x: jnp.sum(x * weight, 0) / jnp.maximum(jnp.sum(weight, 0), 1.0), m)
            returns[a] = (jnp.sum(ret_sum, 0), jnp.sum(ret_count, 0))
        return runs, metrics, returns

    def evaluate(self, learners_: dict, keys: dict) -> dict:
        """``eval_episodes`` deterministic episodes of ``horizon`` steps per run, at once (one lane each), all
        runs' episodes stepped together: {algo: (returns [runs, episodes], {metric: per-episode mean})}."""
        cfg, env = self._cfg, self._env
        lane = lambda ts, k: _one(_fresh_lane(env, cfg.eval_episodes, ts.actor_params, k))  # noqa: E731
        evals = {a: jax.vmap(lane)(learners_[a], keys[a]) for a in self.trainers}
        evals = self._step_lanes(learners_, evals, env.horizon)
        return {a: (ev.total[:, 0], jax.tree.map(lambda m: m[:, 0], _means(ev))) for a, ev in evals.items()}

    @staticmethod
    def _completed(evals: EvalLanes) -> ChunkLog:
        """Every lane's pending log with its evaluation filled in (leading axis L)."""
        return evals.pending.replace(eval_returns=evals.total, eval_metrics=_means(evals))

    def chunk(self, runs: dict, start_step: jax.Array) -> tuple[dict, dict, dict]:
        """``eval_every`` steps of every run; then this chunk's evaluation starts in a lane.

        Returns (runs, {algo: the log this chunk completed, that of the chunk L earlier, step 0 while the pipeline
        fills}, {algo: this chunk's log without its evaluation, for checks that must not wait}), logs batched
        over runs.
        """
        cfg = self._cfg
        runs, metrics, returns = self.train_steps(runs, start_step, cfg.eval_every)
        # The lane of chunk c is c mod L: the lane it reuses was started L chunks ago and has finished.
        lane = (start_step // cfg.eval_every) % self._lanes
        done, current, out = {}, {}, {}
        for a, t in self.trainers.items():
            run = runs[a]
            ret_sum, count = returns[a]
            params = (run.learner.actor_params, run.learner.critic_params)
            finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x), axis=tuple(range(1, x.ndim)))
                                        for x in jax.tree.leaves(params)]), axis=0)
            no_eval = jnp.zeros((run.step.shape[0], cfg.eval_episodes))  # [runs, episodes]
            current[a] = ChunkLog(step=run.step, eval_returns=no_eval,
                                  eval_metrics={m: no_eval for m in run.evals.metric_sums},
                                  train_return=jnp.where(count > 0, ret_sum / jnp.maximum(count, 1.0), jnp.nan),
                                  metrics=metrics[a], finite=finite)
            done[a] = jax.tree.map(lambda x: x[:, lane], jax.vmap(self._completed)(run.evals))
            out[a] = jax.vmap(lambda r, log, t=t: self._start_lane(t, r, log, lane))(run, current[a])
        return out, done, current

    def _start_lane(self, t: Trainer, run: RunState, log: ChunkLog, lane: jax.Array) -> RunState:
        """One run: its evaluation of the policy as it is now starts in ``lane`` (the sequential evaluation's
        keys: split from the run's key)."""
        k_eval, k_next = jax.random.split(run.key)
        fresh = _fresh_lane(t.env, self._cfg.eval_episodes, run.learner.actor_params, k_eval).replace(pending=log)
        return run.replace(key=k_next, evals=jax.tree.map(lambda f, v: f.at[lane].set(v), run.evals, fresh))

    def drain(self, runs: dict) -> tuple[dict, dict]:
        """Finish every evaluation in flight (``horizon`` more steps of the lanes alone, no training): (runs
        with empty lanes, {algo: ChunkLog [runs, L], step 0 where a lane was empty}). Order by ``step``."""
        evals = self._step_lanes({a: r.learner for a, r in runs.items()}, {a: r.evals for a, r in runs.items()},
                                 self._env.horizon)
        runs = {a: run.replace(evals=evals[a]) for a, run in runs.items()}
        logs = {a: jax.vmap(self._completed)(run.evals) for a, run in runs.items()}
        emptied = {a: run.replace(evals=run.evals.replace(
            pending=run.evals.pending.replace(step=jnp.zeros_like(run.evals.pending.step))))
            for a, run in runs.items()}
        return emptied, logs
