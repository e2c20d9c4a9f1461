"""dspear_jax.checkpoint: a save killed between any two of its file-system steps leaves a complete checkpoint."""
import os
import shutil
import types

import jax.numpy as jnp
import numpy as np
import pytest

from dspear_jax import checkpoint


class Killed(BaseException):
    """Stands in for SIGKILL: nothing after it runs (BaseException, so no ``except Exception`` swallows it)."""


def _file_ops(monkeypatch, kill_at: int | None, log: list):
    """Route the module's os/shutil calls that change the disk through a counter that raises at ``kill_at``."""
    def counted(name, real):
        def op(*args, **kwargs):
            if kill_at is not None and len(log) == kill_at:
                raise Killed(name)
            log.append(name)
            return real(*args, **kwargs)
        return op

    fake_os = types.SimpleNamespace(**{n: getattr(os, n) for n in dir(os) if not n.startswith("__")})
    for name in ("rename", "replace", "remove", "makedirs"):
        setattr(fake_os, name, counted(name, getattr(os, name)))
    fake_os.path = os.path
    monkeypatch.setattr(checkpoint, "os", fake_os)
    monkeypatch.setattr(checkpoint, "shutil", types.SimpleNamespace(rmtree=counted("rmtree", shutil.rmtree)))


def state(value: float):
    return {"x": jnp.arange(4.0) + value, "step": jnp.int32(value)}


def test_a_save_killed_between_any_two_steps_keeps_the_newest_complete_checkpoint(tmp_path, monkeypatch):
    reference = str(tmp_path / "reference")
    checkpoint.save(reference, state(1), {"chunks_done": 1})
    ops = []
    with monkeypatch.context() as m:
        _file_ops(m, None, ops)
        checkpoint.save(reference, state(2), {"chunks_done": 2})
    # host.json lands (os.replace): from then on the new checkpoint is complete; without that step, at the end
    committed = ops.index("replace") if "replace" in ops else len(ops) - 1
    assert len(ops) >= 6

    for kill_at in range(len(ops)):
        directory = str(tmp_path / f"killed_{kill_at}")
        checkpoint.save(directory, state(1), {"chunks_done": 1})
        with monkeypatch.context() as m:
            _file_ops(m, kill_at, [])
            with pytest.raises(Killed):
                checkpoint.save(directory, state(2), {"chunks_done": 2})
        expected = 2 if kill_at > committed else 1
        assert checkpoint.exists(directory) and checkpoint.read_host(directory)["chunks_done"] == expected, kill_at
        restored, host = checkpoint.restore(directory, state(0))
        np.testing.assert_array_equal(restored["x"], state(expected)["x"])
        # the run goes on: the next save completes and leaves no leftovers
        checkpoint.save(directory, state(3), {"chunks_done": 3})
        assert checkpoint.restore(directory, state(0))[1]["chunks_done"] == 3
        assert not os.path.exists(directory + ".saving") and not os.path.exists(directory + ".old")


def test_no_checkpoint_is_named_in_one_line(tmp_path):
    assert not checkpoint.exists(str(tmp_path / "none"))
    with pytest.raises(FileNotFoundError, match="no checkpoint in"):
        checkpoint.restore(str(tmp_path / "none"), state(0))


def test_the_host_dict_is_read_beside_a_save_that_swaps_its_folders_in(tmp_path, monkeypatch):
    """Another process reads a run's progress while the run saves: the save's complete ``.saving`` folder is found,
    then swapped in before it is opened (what tests/test_stop_resume.py's polling met on a loaded machine). The read
    finds the checkpoint again where it moved."""
    directory = str(tmp_path / "ckpt")
    checkpoint.save(directory, state(1), {"chunks_done": 1})
    os.rename(directory, directory + ".saving")  # a save's new checkpoint, complete, not yet swapped in
    found = checkpoint.latest

    def swapped_after_finding(d):
        path = found(d)
        if os.path.exists(directory + ".saving"):
            os.rename(directory + ".saving", directory)  # the writer's swap, between finding and opening
        return path

    monkeypatch.setattr(checkpoint, "latest", swapped_after_finding)
    assert checkpoint.read_host(directory)["chunks_done"] == 1
    with pytest.raises(FileNotFoundError, match="no checkpoint in"):
        checkpoint.read_host(str(tmp_path / "none"))
