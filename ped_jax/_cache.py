"""The persistent compilation cache: a second process loads programs instead of compiling.

On by default, in ``$XDG_CACHE_HOME/ped_jax`` (``~/.cache/ped_jax``).  The one
switch is the environment variable ``PED_JAX_CACHE_DIR``: a folder to move it,
or ``off`` to turn it off; :func:`set_cache_dir` does the same from code.  A
cache folder the user set for JAX itself (``jax_compilation_cache_dir``) is left
as it is.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

_OFF = ("off", "0", "false", "no", "none", "")


def default_cache_dir() -> Path | None:
    """The folder ped_jax uses, from ``PED_JAX_CACHE_DIR`` or the XDG cache folder; None: off."""
    env = os.environ.get("PED_JAX_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env).expanduser()
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "ped_jax"


def set_cache_dir(path: str | os.PathLike | None) -> None:
    """Keep compiled programs in ``path`` across processes; None turns the cache off."""
    if path is None:
        jax.config.update("jax_compilation_cache_dir", None)
        jax.config.update("jax_enable_compilation_cache", False)
        return
    path = Path(path).expanduser()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"cache dir: cannot create {str(path)!r}: {err.strerror}") from None
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # ped_jax's programs compile in 0.1-5 s each: keep them all.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def configure_default() -> None:
    """At import: the default cache, unless JAX already has one or it cannot be created."""
    if jax.config.jax_compilation_cache_dir:
        return
    path = default_cache_dir()
    if path is None:
        return
    try:
        set_cache_dir(path)
    except ValueError:  # an unwritable home: compile as usual
        pass
