"""The README's and docs' Python snippets run as written, with only what a CPU test cannot afford swapped out.

Each block is read from its document, so a snippet that drifts from the API fails here. The swaps are listed
per block (the pendulum for an MJX task, a few hundred steps for 50,000, the sizes that follow), and each swap's
text must still be in the block: a document that changes fails until its swap is updated. Blocks not run: the
MJX vector-env snippets of docs/gymnasium.md (a vmapped MJX step compiles for over 10 minutes on a CPU; the slow
tests of tests/test_gym.py cover that API).
"""
import pathlib
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests.pendulum_env import PendulumEnv

ROOT = pathlib.Path(__file__).resolve().parent.parent
TRAINING = "import envs\nfrom dspear_jax import algorithms, loop, runner, train"
REPLAY = "from dspear_jax import replay"
GYM_ONE_ENV = "import gymnasium, envs"
POLICY_FILES = "from experiments import rundir"
POLICY_LOAD = "from dspear_jax import policy\npi = policy.load"


def python_blocks(doc: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", (ROOT / doc).read_text(encoding="utf-8"), re.S | re.M)


def block(doc: str, start: str, swaps: dict[str, str] | None = None) -> str:
    """The one python block of ``doc`` that starts with ``start``, each swap applied (and required)."""
    found = [b for b in python_blocks(doc) if b.startswith(start)]
    assert len(found) == 1, f"{doc}: {len(found)} python blocks start with {start!r}"
    code = found[0]
    for old, new in (swaps or {}).items():
        assert old in code, f"{doc}: the snippet no longer holds {old!r}; update this test's swap"
        code = code.replace(old, new)
    return code


def run(code: str, namespace: dict | None = None) -> dict:
    namespace = {} if namespace is None else namespace
    exec(compile(code, "<snippet>", "exec"), namespace)
    return namespace


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The README's training snippet on the pendulum, in a fresh working folder (it writes runs/mine)."""
    cwd = tmp_path_factory.mktemp("snippets")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(cwd)
        import envs
        mp.setattr(envs, "make", lambda name, backend: PendulumEnv())
        namespace = run(block("README.md", TRAINING, {
            "total_steps=50_000, envs_per_seed=10": "total_steps=512, warmup_steps=256, eval_every=256, "
                                                    "eval_episodes=2, envs_per_seed=2"}))
    return cwd, namespace


def test_the_readme_training_snippet_trains_and_its_last_line_is_the_last_evaluation(trained):
    cwd, ns = trained
    returns = np.asarray(ns["result"].logs["dspear"][-1].eval_returns)
    assert returns.shape == (3, 2) and np.isfinite(returns).all()  # [3 seeds, eval_episodes]
    assert (cwd / "runs" / "mine" / "checkpoint").is_dir()
    assert ns["result"].steps_done == 512


def test_the_readme_replay_snippet_runs():
    example = {"obs": jnp.zeros(3), "reward": jnp.zeros(())}
    ns = run(block("README.md", REPLAY), {
        "example_transition": example, "key": jax.random.PRNGKey(0), "td_abs": jnp.linspace(0.1, 2.0, 256),
        "transitions": jax.tree.map(lambda x: jnp.ones((300, *x.shape)), example)})
    out = ns["out"]
    assert out.critic_idx.shape == out.actor_idx.shape == (256,) and int(out.critic_idx.max()) < 300
    assert out.critic["obs"].shape == (256, 3)


def test_the_policy_snippets_write_load_and_act(trained, monkeypatch):
    cwd, ns = trained
    monkeypatch.chdir(cwd)
    from experiments import rundir
    runs, result = ns["runs"], ns["result"]
    learners = {a: r.learner for a, r in result.runs.items()}
    rundir.write_policies("runs/lift", rundir.policies_of(runs, learners, result.steps_done, "Lift"))
    obs_size = int(PendulumEnv.observation_size)
    first = run(block("docs/policies.md", POLICY_FILES, {"obs_size=53": "obs_size=obs_size"}), {
        "obs_size": obs_size, "learner_config": runs.trainers["dspear"].learner_config,
        "train_state": jax.tree.map(lambda x: x[0], learners["dspear"])})
    assert [p.meta["algorithm"] for p in first["policies"]] == ["dspear"] * 3 + ["sac"] * 3
    assert (cwd / "p.policy").is_file()
    obs = np.zeros(obs_size, np.float32)
    second = run(block("docs/policies.md", POLICY_LOAD), {"obs": obs})
    np.testing.assert_allclose(second["action"], first["policies"][0].act(obs), atol=1e-6)
    assert second["action"].shape == (1,)


def test_the_gymnasium_one_env_snippet_steps_robosuite():
    ns = run(block("docs/gymnasium.md", GYM_ONE_ENV))
    assert ns["info"]["success"] in (0.0, 1.0) and ns["obs"].shape == (53,)
    ns["env"].close()
