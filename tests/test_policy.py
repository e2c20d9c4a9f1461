"""dspear_jax.policy: exported policy files act exactly as the checkpoint's learner, hold only the actor, refuse to
overwrite, and reject bad observations and corrupt or foreign files with one-line errors."""
import glob
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dspear_jax import checkpoint, learners, policy
from experiments import cli, resume, rundir
from tests.pendulum_env import READ_RUN_FLAGS, PendulumEnv, cli_main_on_pendulum

FLAGS = [*READ_RUN_FLAGS, "--backend", "mjx", "--seed", "3"]  # seeds 3 and 4
OBS_SIZE = 3  # the pendulum's


def one_line(err) -> bool:
    return "\n" not in str(err.value) and len(str(err.value)) > 0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """(run_dir, the policy files the run wrote, {(label, seed): (learner config, one run's TrainState)}) of a tiny
    pendulum run, the states restored from its checkpoint."""
    out = str(tmp_path_factory.mktemp("runs") / "pendulum")
    assert cli_main_on_pendulum(["--out", out, *FLAGS]) == 0
    paths = sorted(glob.glob(os.path.join(out, "policies", "*.policy")))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cli, "make_env", lambda name, backend, physics=None: PendulumEnv())
        args = resume.saved_args(out)
        runner = cli.restoring_runner(args, rundir.resume_state(out))
        runs, _ = checkpoint.restore(rundir.checkpoint_dir(out), runner.template())
    states = {}
    for label, (algo, first) in runner.labels.items():
        for i in range(args.seeds):
            ts = jax.tree.map(lambda x, r=first + i: x[r], runs[algo].learner)
            states[(label, args.seed + i)] = (runner.trainers[algo].learner_config, ts)
    return out, paths, states


def test_a_run_writes_one_file_per_algorithm_and_seed(run):
    out, paths, states = run
    assert sorted(os.path.basename(p) for p in paths) == sorted(
        f"{label}_seed{seed}.policy" for label, seed in states)
    assert all(os.path.dirname(p) == os.path.join(out, "policies") for p in paths)
    kinds = set()
    for path in paths:
        pi = policy.load(path)
        meta = pi.meta
        assert (meta["algorithm"], meta["seed"]) in states
        assert meta["task"] == "Lift" and meta["steps"] == 400 and meta["learner"] == meta["algorithm"]
        assert rundir.policy_filename(meta["algorithm"], meta["seed"]) == os.path.basename(path)
        assert meta["dspear_jax_version"] == policy.library_version()
        assert pi.obs_size == OBS_SIZE and pi.action_size == 1 and pi.hidden == (64, 64)
        kinds.add(pi.actor)
    assert kinds == {"tanh_gaussian", "deterministic"}


def test_loaded_policy_acts_exactly_as_the_checkpoint(run):
    _, paths, states = run
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(64, OBS_SIZE)).astype(np.float32) * 2
    for path in paths:
        pi = policy.load(path)
        config, ts = states[(pi.meta["algorithm"], pi.meta["seed"])]
        assert pi.actor == config.actor
        expected = np.asarray(learners.make_policy(config)(ts, jnp.asarray(obs), jax.random.PRNGKey(7), True))
        got = pi.act(obs)
        assert isinstance(got, np.ndarray) and got.shape == (64, 1) and got.dtype == np.float32
        np.testing.assert_allclose(got, expected, atol=1e-6, rtol=0)
        np.testing.assert_allclose(pi.act(jnp.asarray(obs)), expected, atol=1e-6, rtol=0)  # jax in, numpy out
        single = pi(obs[5])
        assert isinstance(single, np.ndarray) and single.shape == (1,)
        np.testing.assert_allclose(single, expected[5], atol=1e-6, rtol=0)
        assert np.all(np.abs(got) <= 1.0)
    # The seeds' policies differ (each file holds its own seed's actor).
    actions = {os.path.basename(p): policy.load(p).act(obs) for p in paths}
    assert len({a.tobytes() for a in actions.values()}) == len(paths)


def test_file_holds_the_actor_only(run):
    """Its size is the actor's float32 parameters plus a small header: no critics, optimiser state or replay
    (the critics alone would be twice the actor's bytes, Adam's state twice the parameters)."""
    _, paths, states = run
    for path in paths:
        pi = policy.load(path)
        _, ts = states[(pi.meta["algorithm"], pi.meta["seed"])]
        n_actor = sum(x.size for x in jax.tree.leaves(ts.actor_params))
        n_critic = sum(x.size for x in jax.tree.leaves(ts.critic_params))
        assert pi.n_parameters == n_actor
        size = os.path.getsize(path)
        assert 4 * n_actor < size <= 4 * n_actor + 4096, (size, n_actor)
        assert size < 4 * n_critic  # far from anything holding the critics
        header = policy.read_header(path)
        assert set(header) == {"format", "format_version", "actor", "parameters", "payload", "meta"}
        assert header["format_version"] == policy.FORMAT_VERSION and header["parameters"] == n_actor


def test_paper_sized_policy_is_small():
    """A 2x256 actor on Lift's 53 observations: about 0.3 MB (the bound of the brief: well under 5 MB)."""
    from dspear_jax import algorithms

    for name in ("dspear", "td3"):
        config = algorithms.get(name)
        pi = policy.from_train_state(config, learners.init_train_state(config, 53, 4, jax.random.PRNGKey(0)),
                                     obs_size=53)
        assert len(pi.to_bytes()) <= 4 * pi.n_parameters + 4096 < 5 * 2**20


def test_export_refuses_to_overwrite(run, tmp_path):
    out, paths, states = run
    (label, seed), (config, ts) = next(iter(states.items()))
    path = str(tmp_path / "p.policy")
    policy.export(path, config, ts, obs_size=OBS_SIZE, meta={"algorithm": label, "seed": seed})
    with pytest.raises(FileExistsError) as err:
        policy.export(path, config, ts, obs_size=OBS_SIZE, meta={"algorithm": "other"})
    assert one_line(err) and "overwrite=True" in str(err.value) and path in str(err.value)
    assert policy.load(path).meta["algorithm"] == label
    policy.export(path, config, ts, obs_size=OBS_SIZE, meta={"algorithm": "other"}, overwrite=True)
    assert policy.load(path).meta["algorithm"] == "other"
    assert os.listdir(tmp_path) == ["p.policy"]  # no temporary file left behind


def test_bad_observation_shapes_raise_one_line(run):
    pi = policy.load(run[1][0])
    for shape in [(), (4,), (2, 4), (0,), (2, 2, OBS_SIZE)]:
        with pytest.raises(ValueError) as err:
            pi.act(np.zeros(shape, np.float32))
        assert one_line(err) and f"[{OBS_SIZE}] or [batch, {OBS_SIZE}]" in str(err.value), shape


def test_batched_or_mismatched_train_state_is_refused(run):
    _, _, states = run
    config, ts = next(iter(states.values()))
    batched = jax.tree.map(lambda x: jnp.stack([x, x]), ts)
    with pytest.raises(ValueError, match="batch of 2 runs") as err:
        policy.from_train_state(config, batched, obs_size=OBS_SIZE)
    assert one_line(err)
    with pytest.raises(ValueError, match="obs_size=5") as err:
        policy.from_train_state(config, ts, obs_size=5)
    assert one_line(err)
    with pytest.raises(ValueError, match="JSON"):
        policy.from_train_state(config, ts, obs_size=OBS_SIZE, meta={"array": np.zeros(2)})


def test_corrupt_and_foreign_files_raise_one_line_naming_the_path(run, tmp_path):
    good = open(run[1][0], "rb").read()
    end = good.index(b"\n", len(policy.MAGIC))
    header = json.loads(good[len(policy.MAGIC):end])

    def rewrite(**changes):
        return policy.MAGIC + json.dumps({**header, **changes}).encode() + good[end:]

    flipped = bytearray(good)
    flipped[-10] ^= 0xFF
    cases = {
        "empty": b"",
        "garbage": os.urandom(300),
        "json": json.dumps({"format": "dspear-jax-policy"}).encode(),
        "truncated": good[:-100],
        "header_cut": good[:end - 5],
        "flipped": bytes(flipped),
        "header_not_json": policy.MAGIC + b"{not json\n" + good[end + 1:],
        "other_format": rewrite(format="something-else"),
        "newer_version": rewrite(format_version=policy.FORMAT_VERSION + 1),
        "wrong_shapes": rewrite(actor={**header["actor"], "obs_size": header["actor"]["obs_size"] + 1}),
        "unknown_actor": rewrite(actor={**header["actor"], "kind": "transformer"}),
        "no_payload_field": policy.MAGIC + json.dumps({k: v for k, v in header.items() if k != "payload"}).encode()
        + good[end:],
    }
    for name, data in cases.items():
        path = str(tmp_path / f"{name}.policy")
        open(path, "wb").write(data)
        with pytest.raises(ValueError) as err:
            policy.load(path)
        assert one_line(err) and path in str(err.value), (name, str(err.value))
    assert "upgrade" in str(pytest.raises(ValueError, policy.load, str(tmp_path / "newer_version.policy")).value)
    assert "sha256" in str(pytest.raises(ValueError, policy.load, str(tmp_path / "flipped.policy")).value)


def test_loads_in_a_fresh_process_without_the_run_or_experiments(run, tmp_path):
    """The file alone suffices: copied away from its run, it loads where only dspear_jax.policy is imported."""
    src = run[1][0]
    path = str(tmp_path / "copy.policy")
    open(path, "wb").write(open(src, "rb").read())
    obs = np.linspace(-1, 1, 4 * OBS_SIZE, dtype=np.float32).reshape(4, OBS_SIZE)
    code = ("import sys, json, numpy as np; from dspear_jax import policy; "
            f"pi = policy.load({path!r}); a = pi.act(np.array({obs.tolist()!r}, np.float32)); "
            "assert not any(m == 'experiments' or m.startswith(('experiments.', 'envs')) for m in sys.modules), "
            "'imported experiments/envs'; print(json.dumps(a.tolist()))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                            cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                            env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert result.returncode == 0, result.stderr[-2000:]
    np.testing.assert_allclose(np.array(json.loads(result.stdout.strip().splitlines()[-1])),
                               policy.load(src).act(obs), atol=1e-6, rtol=0)


def test_render_picks_a_run_directory_s_policy(run):
    """experiments.render's SOURCE: a run directory gives its first label and seed unless --algo/--seed choose."""
    from experiments import render

    out, paths, states = run
    first = render.pick_policy(out)
    assert (first.meta["algorithm"], first.meta["seed"]) == next(iter(states)) == ("dspear", 3)
    chosen = render.pick_policy(out, "td3", 4)
    assert (chosen.actor, chosen.meta["algorithm"], chosen.meta["seed"]) == ("deterministic", "td3", 4)
    obs = np.ones((2, OBS_SIZE), np.float32)
    exported = policy.load(os.path.join(out, "policies", "td3_seed4.policy"))
    np.testing.assert_array_equal(chosen.act(obs), exported.act(obs))
    for kwargs, message in (({"algo": "sac"}, "no algorithm 'sac'; it has: dspear, td3"),
                            ({"algo": "td3", "seed": 9}, "no seed 9 of td3; its seeds: 3, 4")):
        with pytest.raises(ValueError, match=message):
            render.pick_policy(out, **kwargs)
    with pytest.raises(ValueError, match="holds algorithm 'dspear', not 'td3'"):
        render.pick_policy(os.path.join(out, "policies", "dspear_seed3.policy"), algo="td3")
