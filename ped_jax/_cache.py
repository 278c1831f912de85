"""The persistent compilation cache: a second process loads programs instead of compiling.

On by default, in ``$XDG_CACHE_HOME/ped_jax`` (``~/.cache/ped_jax``).  The one
switch is the environment variable ``PED_JAX_CACHE_DIR``: a folder to move it,
or ``off`` (also ``0``, ``false``, ``no``, ``none`` or empty, in any case) to
turn it off; :func:`set_cache_dir` does the same from code and takes the same
words.  A ``PED_JAX_CACHE_DIR`` that cannot be a folder (a file, or a path under
one) leaves the cache off, with one warning that names it.  A cache folder the
user set for JAX itself (``jax_compilation_cache_dir``) is left as it is.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import jax

_OFF = ("off", "0", "false", "no", "none", "")
_warned: set[str] = set()  # PED_JAX_CACHE_DIR values already warned about, so that it is said once


def _is_off(value) -> bool:
    """A string that means off: ``off``, ``0``, ``false``, ``no``, ``none`` or empty (a Path never is)."""
    return isinstance(value, str) and value.strip().lower() in _OFF


def default_cache_dir() -> Path | None:
    """The folder ped_jax uses, from ``PED_JAX_CACHE_DIR`` or the XDG cache folder; None: off."""
    env = os.environ.get("PED_JAX_CACHE_DIR")
    if env is not None:
        return None if _is_off(env) else Path(env).expanduser()
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "ped_jax"


def _blocking_file(path: Path) -> Path | None:
    """The file that stands where ``path`` or one of the folders above it should be, if any."""
    for p in (path, *path.parents):
        try:
            if p.exists():
                return None if p.is_dir() else p
        except OSError:
            return None
    return None


def _make_folder(path: Path) -> str | None:
    """Create ``path`` (and its parents); None, or why it cannot be a folder."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        return None
    except OSError as err:
        blocker = _blocking_file(path)
        return f"{str(blocker)!r} is a file" if blocker is not None else (err.strerror or str(err))


def set_cache_dir(path: str | os.PathLike | None) -> None:
    """Keep compiled programs in ``path`` across processes.

    None, or a string that ``PED_JAX_CACHE_DIR`` reads as off (``""``, ``"off"``,
    ``"0"``, ``"false"``, ``"no"``, ``"none"``, in any case and spacing), turns the
    cache off; a ``pathlib.Path`` is always a folder.  The folder is created
    if need be; a path that cannot be a folder (a file, or a path under one) is a
    ValueError naming it, and the cache setting stays as it was.
    """
    if path is None or _is_off(path):
        jax.config.update("jax_compilation_cache_dir", None)
        jax.config.update("jax_enable_compilation_cache", False)
        return
    path = Path(path).expanduser()
    why = _make_folder(path)
    if why is not None:
        raise ValueError(f"cache dir: cannot use {str(path)!r} as a folder: {why}; the cache setting is unchanged")
    _use(path)


def _use(path: Path) -> None:
    """JAX's persistent cache in the folder ``path``, which exists."""
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # ped_jax's programs compile in 0.1-5 s each: keep them all.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def configure_default() -> None:
    """At import: the default cache, unless JAX already has one or it cannot be created.

    An unwritable default folder is passed over in silence (compile as usual); a
    ``PED_JAX_CACHE_DIR`` the user set that cannot be a folder warns, once.
    """
    if jax.config.jax_compilation_cache_dir:
        return
    path = default_cache_dir()
    if path is None:
        return
    why = _make_folder(path)
    if why is None:
        _use(path)
        return
    env = os.environ.get("PED_JAX_CACHE_DIR")
    if env is not None and env not in _warned:
        _warned.add(env)
        warnings.warn(f"PED_JAX_CACHE_DIR={env!r}: cannot use {str(path)!r} as the compile-cache folder: {why}; "
                      "the compile cache is off (set PED_JAX_CACHE_DIR to a folder, or to 'off')", stacklevel=2)
