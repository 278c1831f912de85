"""The compile-cache settings: the environment variable and set_cache_dir agree, and a path that
cannot be a folder says so.  Everything runs in this process, with JAX's cache settings restored."""

import re
import warnings

import jax
import pytest

import ped_jax as pj
from ped_jax import _cache

KEYS = ("jax_compilation_cache_dir", "jax_enable_compilation_cache",
        "jax_persistent_cache_min_compile_time_secs", "jax_persistent_cache_min_entry_size_bytes")


@pytest.fixture(autouse=True)
def jax_cache_config():
    """JAX's cache settings as they were before the test, whatever it changed (nothing compiles here)."""
    was = {k: getattr(jax.config, k) for k in KEYS}
    yield
    for k, v in was.items():
        jax.config.update(k, v)


def _unconfigured():
    """As at import, before ped_jax has set a cache: JAX has none."""
    jax.config.update("jax_compilation_cache_dir", None)
    jax.config.update("jax_enable_compilation_cache", False)


@pytest.mark.parametrize("off", ["", "  ", "off", "OFF", "0", "false", "no", "none"])
def test_set_cache_dir_and_the_variable_agree_on_what_means_off(off, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PED_JAX_CACHE_DIR", off)
    assert _cache.default_cache_dir() is None
    pj.set_cache_dir(str(tmp_path / "on"))
    pj.set_cache_dir(off)  # was: the working directory (''), or a folder named 'off' in it
    assert jax.config.jax_compilation_cache_dir is None and not jax.config.jax_enable_compilation_cache
    assert list(tmp_path.iterdir()) == [tmp_path / "on"]


def test_set_cache_dir_takes_a_path_object_as_a_folder(tmp_path):
    pj.set_cache_dir(tmp_path / "off")  # a Path is a path, even one named off
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "off") and (tmp_path / "off").is_dir()
    pj.set_cache_dir(None)
    assert jax.config.jax_compilation_cache_dir is None and not jax.config.jax_enable_compilation_cache


@pytest.mark.parametrize("under", [False, True], ids=["a file", "under a file"])
def test_a_variable_that_names_a_file_warns_once_that_the_cache_is_off(under, monkeypatch, tmp_path):
    blocker = tmp_path / "cache.txt"
    blocker.write_text("not a folder")
    path = blocker / "ped_jax" if under else blocker
    monkeypatch.setenv("PED_JAX_CACHE_DIR", str(path))
    _unconfigured()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _cache.configure_default()
        _cache.configure_default()  # as a second import would: no second warning
        assert _cache.default_cache_dir() == path
    assert len(caught) == 1, [str(w.message) for w in caught]
    text = str(caught[0].message)
    assert "PED_JAX_CACHE_DIR" in text and str(path) in text and "compile cache is off" in text
    assert f"{str(blocker)!r} is a file" in text
    assert jax.config.jax_compilation_cache_dir is None and not jax.config.jax_enable_compilation_cache


def test_a_variable_that_names_a_folder_sets_it_silently(monkeypatch, tmp_path):
    monkeypatch.setenv("PED_JAX_CACHE_DIR", str(tmp_path / "a" / "b"))
    _unconfigured()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _cache.configure_default()
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "a" / "b")
    assert jax.config.jax_enable_compilation_cache and (tmp_path / "a" / "b").is_dir()


@pytest.mark.parametrize("under", [False, True], ids=["a file", "under a file"])
def test_set_cache_dir_on_a_file_is_an_error_naming_it_and_changes_nothing(under, tmp_path):
    blocker = tmp_path / "cache.txt"
    blocker.write_text("not a folder")
    path = blocker / "ped_jax" if under else blocker
    pj.set_cache_dir(tmp_path / "before")
    with pytest.raises(ValueError, match=re.escape(f"cache dir: cannot use {str(path)!r} as a folder: "
                                                   f"{str(blocker)!r} is a file; the cache setting is unchanged")):
        pj.set_cache_dir(path)
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "before")
    assert jax.config.jax_enable_compilation_cache
