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
from collections.abc import Callable

import equinox as eqx
import jax
import numpy as np

OPTIONS = {"xla_cpu_use_fusion_emitters": False}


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
        return self._program()(*args, **kwargs)

    def lower(self, *args, **kwargs):
        return self._program().lower(*args, **kwargs)


def program(fun: Callable | None = None, *, jit: Callable = eqx.filter_jit, **kwargs):
    """Decorator: ``@program`` (``eqx.filter_jit``) or ``@program(jit=jax.jit, static_argnames=...)``."""
    if fun is None:
        return functools.partial(program, jit=jit, **kwargs)
    return Program(fun, jit, **kwargs)
