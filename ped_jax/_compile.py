"""How ped_jax's programs are compiled: one wrapper around ``jit``, with ped_jax's XLA options.

On CPU, XLA's classic fusion emitters (LLVM IR) compile ped_jax's programs in about
60 % of the time that its newer MLIR fusion emitters take, and the programs run as
fast: the HFB-320 estimate with the default schedule compiled in 3.8-4.2 s of CPU
time against 6.3-6.8 s, and ran in 61-66 ms against 62-64 ms, side by side on one
machine, with results equal to 1e-12 (2026-12-18, jaxlib 0.10.2).  ped_jax asks for
them per program (``compiler_options``), never globally, so that the user's own
programs compile as they would.  Other backends ignore the option.  An XLA that no
longer knows it is detected once, by a trivial program, and then ped_jax compiles
with the defaults.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable

import equinox as eqx
import jax
import numpy as np

OPTIONS = {"xla_cpu_use_fusion_emitters": False}
logger = logging.getLogger("ped_jax")


@functools.cache
def compiler_options() -> dict | None:
    """:data:`OPTIONS`, if this XLA knows them (checked once per process), else None."""
    try:
        jax.jit(lambda x: x, compiler_options=OPTIONS).lower(np.float64(0.0)).compile()
    except Exception:  # noqa: BLE001  (XlaRuntimeError "No such compile option", or any refusal)
        return None
    return dict(OPTIONS)


class Program:
    """``jit(fun, **kwargs)`` with :func:`compiler_options`, made on first use (not at import:
    that would start JAX's backend before the user can configure it)."""

    def __init__(self, fun: Callable, jit: Callable = eqx.filter_jit, **kwargs):
        self._fun, self._jit, self._kwargs, self._compiled = fun, jit, kwargs, None
        functools.update_wrapper(self, fun)

    def _program(self):
        if self._compiled is None:
            self._compiled = self._jit(self._fun, compiler_options=compiler_options(), **self._kwargs)
        return self._compiled

    def __call__(self, *args, **kwargs):
        release_near_map_limit()
        return self._program()(*args, **kwargs)

    def lower(self, *args, **kwargs):
        return self._program().lower(*args, **kwargs)


def program(fun: Callable | None = None, *, jit: Callable = eqx.filter_jit, **kwargs):
    """Decorator: ``@program`` (``eqx.filter_jit``) or ``@program(jit=jax.jit, static_argnames=...)``."""
    if fun is None:
        return functools.partial(program, jit=jit, **kwargs)
    return Program(fun, jit, **kwargs)


# -- the process's memory-map limit ------------------------------------------------------
def _count(path: str, what: bytes | None = None) -> int:
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError:  # not Linux: no such limit to watch
        return 0
    return data.count(what) if what else int(data)


MAX_MAPS = _count("/proc/sys/vm/max_map_count")
_last_check = [0.0]


def release_near_map_limit(every_s: float = 1.0, limit: int | None = None) -> bool:
    """Drop JAX's compiled programs when the process holds more than half the memory
    mappings Linux allows it (``limit``, default ``vm.max_map_count``: 65530); True if it did.

    Every CPU executable maps its code in regions of its own (an estimation's program 230-390,
    a small one 30), so a process that compiles a few hundred programs reaches the limit, and
    LLVM's next allocation fails: the process dies ("LLVM compilation error: Cannot allocate
    memory", then a segfault; reproduced at 63549 mappings).  Dropped programs are compiled
    again, or loaded from the persistent cache, when next called.  Checked at most once per
    ``every_s`` seconds (reading the map costs about 1 ms per 5000 regions).
    """
    limit = MAX_MAPS if limit is None else limit
    now = time.monotonic()
    if not limit or now - _last_check[0] < every_s:
        return False
    _last_check[0] = now
    regions = _count("/proc/self/maps", b"\n")
    if regions <= limit // 2:
        return False
    logger.warning("%d memory mappings of the %d this process may hold (vm.max_map_count), most of them "
                   "compiled programs: dropping JAX's compiled programs before the limit crashes the process",
                   regions, limit)
    jax.clear_caches()
    return True
