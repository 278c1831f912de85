"""Re-evaluating a traced function from its jaxpr: the one interpreter ped_jax's rewrites share.

:func:`evaluate` binds a jaxpr's equations on new arguments, under whatever trace is
current (jvp, vmap, scan), optionally swapping some primitives (:mod:`ped_jax._model._hold`)
or evaluating only the equations that given outputs need (:func:`needed`, for
:mod:`ped_jax._model._rows`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence

from jax.extend import core
from jax.extend.core import primitives as prim

JIT = getattr(prim, "jit_p", None) or getattr(prim, "pjit_p", None)  # older jax: pjit_p


def bind(eqn, ins):
    """``eqn``'s primitive on ``ins``, as ``jax.core.eval_jaxpr`` binds it (a list of outputs)."""
    params = eqn.primitive.get_bind_params(eqn.params)
    subfuns, params = params if isinstance(params, tuple) else ((), params)  # older jax: (subfuns, params)
    ctx = getattr(getattr(eqn, "ctx", None), "manager", None) or contextlib.nullcontext()
    with ctx:
        outs = eqn.primitive.bind(*subfuns, *ins, **params)
    return outs if eqn.primitive.multiple_results else [outs]


def needed(jaxpr, outvars: Sequence) -> list:
    """The equations of ``jaxpr`` that ``outvars`` depend on (and any with effects), in order."""
    want = {v for v in outvars if isinstance(v, core.Var)}
    kept = []
    for eqn in reversed(jaxpr.eqns):
        if eqn.effects or any(v in want for v in eqn.outvars):
            kept.append(eqn)
            want.update(v for v in eqn.invars if isinstance(v, core.Var))
    return kept[::-1]


def evaluate(jaxpr, consts, args, outvars: Sequence | None = None, eqns: Sequence | None = None,
             swap: Callable | None = None) -> list:
    """``jaxpr``'s ``outvars`` (default: its outputs) on ``args``, by its equations ``eqns``
    (default: all).  ``swap(eqn)`` may return a function to call instead of the primitive
    (None: bind it); with a ``swap``, nested ``jit`` calls are inlined so that it sees them."""
    env = {}

    def read(v):
        return v.val if isinstance(v, core.Literal) else env[v]

    env.update(zip(jaxpr.constvars, consts))
    env.update(zip(jaxpr.invars, args))
    for eqn in jaxpr.eqns if eqns is None else eqns:
        ins = [read(v) for v in eqn.invars]
        fn = swap(eqn) if swap is not None else None
        if fn is not None:
            outs = [fn(*ins)]
        elif swap is not None and eqn.primitive is JIT:
            inner = eqn.params["jaxpr"]
            outs = evaluate(inner.jaxpr, inner.consts, ins, swap=swap)
        else:
            outs = bind(eqn, ins)
        env.update(zip(eqn.outvars, outs))
    return [read(v) for v in (jaxpr.outvars if outvars is None else outvars)]
