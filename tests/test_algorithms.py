"""The algorithm registry: every name maps to exactly the settings docs/design.md defines, and configs validate."""
import dataclasses

import pytest

from dspear_jax import algorithms, learners, replay

# name: (critic_stream, actor_stream, anchor, candidates, critic_loss, actor, n_critics, policy_delay, target_noise)
EXPECTED = {
    "dspear": ("priority", "inverse", "adaptive", 4, "huber", "tanh_gaussian", 2, 1, 0.0),
    "sac": ("uniform", "shared", "none", 4, "mse", "tanh_gaussian", 2, 1, 0.0),
    "td3": ("uniform", "shared", "none", 4, "mse", "deterministic", 2, 2, 0.2),
    "ddpg": ("uniform", "shared", "none", 4, "mse", "deterministic", 1, 1, 0.0),
    "no-dual-stream": ("priority", "shared", "adaptive", 4, "huber", "tanh_gaussian", 2, 1, 0.0),
    "no-low-actor": ("priority", "uniform", "adaptive", 4, "huber", "tanh_gaussian", 2, 1, 0.0),
    "no-high-critic": ("uniform", "inverse", "adaptive", 4, "huber", "tanh_gaussian", 2, 1, 0.0),
    "fixed-anchor": ("priority", "inverse", "fixed", 4, "huber", "tanh_gaussian", 2, 1, 0.0),
    "mse": ("priority", "inverse", "adaptive", 4, "mse", "tanh_gaussian", 2, 1, 0.0),
    "global": ("priority", "inverse", "adaptive", 0, "huber", "tanh_gaussian", 2, 1, 0.0),
}


def test_names_are_the_paper_algorithms_and_ablations():
    assert algorithms.names() == tuple(EXPECTED)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_each_algorithm_has_exactly_its_settings(name):
    c = algorithms.get(name)
    r = c.replay
    got = (r.critic_stream, r.actor_stream, r.anchor, r.candidates, c.critic_loss, c.actor, c.n_critics,
           c.policy_delay, c.target_noise)
    assert got == EXPECTED[name]
    # Shared settings of every algorithm (docs/design.md "Settings of every algorithm" and the paper's Table II).
    assert (c.hidden, c.actor_lr, c.critic_lr, c.alpha_lr, c.gamma, c.tau) == ((256, 256), 3e-4, 3e-4, 3e-4, 0.99, 0.005)
    assert (r.batch_size, r.alpha_critic, r.beta_actor, r.lambda_min, r.n_cv, r.eps) == (256, 1.0, 1.0, 0.5, 1000, 1e-6)
    assert c.huber_delta == 0.1 and not r.importance_weights
    assert r.capacity == algorithms.PAPER_CAPACITY
    if c.actor == "deterministic":
        assert c.exploration_noise == 0.1
    if name == "td3":
        assert c.target_noise_clip == 0.5


def test_ablations_change_only_what_they_name():
    base = algorithms.get("dspear")

    def differences(config):
        learner = {f.name for f in dataclasses.fields(config) if f.name != "replay"
                   and getattr(config, f.name) != getattr(base, f.name)}
        replayed = {f.name for f in dataclasses.fields(config.replay)
                    if getattr(config.replay, f.name) != getattr(base.replay, f.name)}
        return learner | replayed

    assert differences(algorithms.get("no-dual-stream")) == {"actor_stream"}
    assert differences(algorithms.get("no-low-actor")) == {"actor_stream"}
    assert differences(algorithms.get("no-high-critic")) == {"critic_stream"}
    assert differences(algorithms.get("fixed-anchor")) == {"anchor"}
    assert differences(algorithms.get("mse")) == {"critic_loss"}
    assert differences(algorithms.get("global")) == {"candidates"}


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
