"""The command lines' persistent compilation cache: a default folder, never over one already chosen."""
import jax
import pytest

from dspear_jax import compile_cache


@pytest.fixture
def no_cache_chosen(monkeypatch):
    before = jax.config.jax_compilation_cache_dir
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    jax.config.update("jax_compilation_cache_dir", None)
    yield
    jax.config.update("jax_compilation_cache_dir", before)


def test_the_default_folder_is_used_when_none_is_chosen(no_cache_chosen):
    assert compile_cache.enable() == str(compile_cache.DEFAULT_DIR)
    assert jax.config.jax_compilation_cache_dir == str(compile_cache.DEFAULT_DIR)


def test_a_folder_the_caller_chose_is_kept(no_cache_chosen, tmp_path):
    jax.config.update("jax_compilation_cache_dir", str(tmp_path))
    assert compile_cache.enable() == str(tmp_path)


def test_an_empty_environment_variable_keeps_the_cache_off(no_cache_chosen, monkeypatch):
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "")
    assert compile_cache.enable() is None
    assert not jax.config.jax_compilation_cache_dir
