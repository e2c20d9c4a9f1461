"""The algorithm registry, by behaviour: each ablation changes only what its definition names, the baselines sample
uniformly and unprioritised, the configs validate.

That every registered config builds a learner that runs an update (vmapped, under jit) is
tests/test_learners.py::test_update_runs_vmapped_under_jit_without_recompiling_and_seeds_differ, parametrized over
``algorithms.names()``.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dspear_jax import algorithms, learners, replay
from tests.stat_checks import goodness_of_fit_p

# What each entry changes, by definition (docs/design.md, "Baselines and ablations"): name -> (the entry it is
# derived from, the set of LearnerConfig / ReplayConfig fields where it differs from that entry).
DIFFERS_FROM = {
    # the baselines: one uniform batch (no anchor) for critic and actor, MSE; TD3 and DDPG are SAC's variations
    "sac": ("dspear", {"critic_stream", "actor_stream", "anchor", "critic_loss"}),
    "td3": ("sac", {"actor", "policy_delay", "target_noise", "target_noise_clip"}),  # deterministic, delayed, smoothed
    "ddpg": ("sac", {"actor", "n_critics"}),  # deterministic, one critic
    # the ablations of D-SPEAR
    "no-dual-stream": ("dspear", {"actor_stream"}),  # the actor stream shares the critic batch
    "no-low-actor": ("dspear", {"actor_stream"}),  # the actor stream is uniform
    "no-high-critic": ("dspear", {"critic_stream"}),  # the critic stream is uniform
    "fixed-anchor": ("dspear", {"anchor"}),  # λ = λ_min, not adapted to the CV
    "mse": ("dspear", {"critic_loss"}),  # MSE critic loss instead of Huber
    "global": ("dspear", {"candidates"}),  # candidates 0: streams from the whole buffer (sum-trees)
}
BASELINES = ("sac", "td3", "ddpg")


def differing_fields(config, base) -> set[str]:
    """Names of the LearnerConfig fields, and of its ReplayConfig's, where ``config`` and ``base`` differ."""
    learner = {f.name for f in dataclasses.fields(config)
               if f.name != "replay" and getattr(config, f.name) != getattr(base, f.name)}
    replayed = {f.name for f in dataclasses.fields(config.replay)
                if getattr(config.replay, f.name) != getattr(base.replay, f.name)}
    return learner | replayed


def test_every_registered_algorithm_is_dspear_or_says_what_it_changes():
    assert algorithms.names()[0] == "dspear" and set(algorithms.names()) == {"dspear"} | set(DIFFERS_FROM)
    assert algorithms.names()[1:1 + len(BASELINES)] == BASELINES  # D-SPEAR and the baselines first


@pytest.mark.parametrize("name", list(DIFFERS_FROM))
def test_each_algorithm_differs_from_its_base_in_exactly_the_fields_it_names(name):
    base, fields = DIFFERS_FROM[name]
    assert differing_fields(algorithms.get(name), algorithms.get(base)) == fields


def test_dspear_has_the_settings_every_algorithm_shares():
    """docs/design.md, "Settings of every algorithm", and the paper's Table II; no entry changes them (above)."""
    c = algorithms.get("dspear")
    r = c.replay
    assert (c.hidden, c.actor_lr, c.critic_lr, c.alpha_lr, c.gamma, c.tau) == ((256, 256), 3e-4, 3e-4, 3e-4, 0.99, 0.005)
    assert (r.batch_size, r.alpha_critic, r.beta_actor, r.lambda_min, r.n_cv, r.eps) == (256, 1.0, 1.0, 0.5, 1000, 1e-6)
    assert c.huber_delta == 0.1 and not r.importance_weights and r.capacity == algorithms.PAPER_CAPACITY


# ----- the baselines sample uniformly, whatever the priorities --------------------------------------------------
N, FILLED, CAPACITY, DRAWS = 32, 32, 64, 500  # 500 batches · 32 = 16,000 draws per stream, 500 per slot expected
SKEWED = np.logspace(-3, 3, FILLED)  # |δ| over six decades: both prioritised streams are far from uniform


def samples(name):
    """DRAWS batches of ``name``'s replay over a half-filled buffer of SKEWED priorities (fixed seed)."""
    cfg = dataclasses.replace(algorithms.get(name).replay, capacity=CAPACITY, batch_size=N)
    state = replay.add(replay.init(cfg, {"x": jnp.zeros(())}), {"x": jnp.arange(FILLED, dtype=jnp.float32)})
    state = replay.set_priorities(state, jnp.arange(FILLED), jnp.asarray(SKEWED, jnp.float32))
    keys = jax.random.split(jax.random.key(0), DRAWS)
    return jax.jit(jax.vmap(replay.sample, in_axes=(None, 0)))(state, keys)


@pytest.mark.parametrize("name", BASELINES)
def test_baselines_draw_one_uniform_unweighted_batch_whatever_the_priorities(name):
    out = samples(name)
    assert bool(jnp.all(out.valid))
    uniform = np.ones(FILLED)  # over the filled slots; goodness_of_fit_p also fails on an empty slot drawn
    assert goodness_of_fit_p(out.critic_idx, uniform) > 1e-3
    np.testing.assert_array_equal(out.actor_idx, out.critic_idx)  # the actor trains on the critic's batch
    assert int(jnp.max(out.n_anchor)) == 0
    assert bool(jnp.all(out.critic_weight == 1.0)) and bool(jnp.all(out.actor_weight == 1.0))


def test_the_uniformity_check_rejects_dspears_prioritised_batches():
    """Power of the check above: on the same buffer D-SPEAR's two batches are far from uniform, and differ."""
    out = samples("dspear")
    assert goodness_of_fit_p(out.critic_idx, np.ones(FILLED)) < 1e-9
    assert goodness_of_fit_p(out.actor_idx, np.ones(FILLED)) < 1e-9
    assert not np.array_equal(out.actor_idx, out.critic_idx)


# ----- lookup and validation --------------------------------------------------------------------------------------
def test_unknown_name_lists_the_valid_ones():
    with pytest.raises(ValueError, match="unknown algorithm 'dspeer'.*dspear, sac, td3, ddpg"):
        algorithms.get("dspeer")


def test_capacity_is_set_by_replace():
    config = algorithms.get("sac")
    sized = dataclasses.replace(config, replay=dataclasses.replace(config.replay, capacity=1_000))
    assert sized.replay.capacity == 1_000 and algorithms.get("sac").replay.capacity == algorithms.PAPER_CAPACITY


@pytest.mark.parametrize(
    "changes,message",
    [
        (dict(actor="gaussian"), "actor must be one of"),
        (dict(critic_loss="l1"), "critic_loss must be one of"),
        (dict(hidden=[256, 256]), "hidden must be a non-empty tuple"),
        (dict(hidden=()), "hidden must be a non-empty tuple"),
        (dict(n_critics=0), "n_critics must be an int >= 1"),
        (dict(policy_delay=0), "policy_delay must be an int >= 1"),
        (dict(huber_delta=0.0), "huber_delta must be > 0"),
        (dict(critic_lr=-1.0), "critic_lr must be > 0"),
        (dict(tau=0.0), "tau must lie in"),
        (dict(gamma=1.5), "gamma must lie in"),
        (dict(exploration_noise=-0.1), "exploration_noise must be >= 0"),
        (dict(target_noise=0.2), "set target_noise=0"),  # SAC samples its target action
        (dict(replay="uniform"), "replay must be a replay.ReplayConfig"),
    ],
)
def test_config_validation_says_what_to_fix(changes, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(algorithms.get("sac"), **changes)


def test_configs_are_hashable_and_frozen():
    config = algorithms.get("dspear")
    assert hash(config) == hash(dataclasses.replace(config))  # usable as a static jit argument
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.gamma = 0.9  # type: ignore[misc]
    assert isinstance(config, learners.LearnerConfig) and isinstance(config.replay, replay.ReplayConfig)
