"""Sines and cosines computed once per lane in a batch's Jacobian, not once per column.

XLA's CPU fusion counts real ``sin``, ``cos`` and ``tan`` as cheap
(``CpuInstructionFusion::IsExpensive``), so it fuses them into every consumer,
also into one that broadcasts them: under ``jacfwd`` the derivative factor
cos(x) of sin(x) meets each Jacobian column in such a consumer, and libm's
scalar sine ran there once per column (57 calls per lane and RK4 step on the
paper-like model, against 18 trigonometric values in its equations). Division
counts as expensive and is never recomputed in a broadcasting consumer, so each
value and derivative factor here passes through a division by a runtime 1.0
(exact: x / 1 = x, and NaN stays NaN), which XLA computes once per lane.

:func:`hold_trigonometry` re-evaluates a function from its jaxpr with these
primitives swapped in, inlining nested ``jit`` calls (``jnp.sin`` is one);
every other primitive is bound as it was traced (so a sine inside a model's own
``lax.cond``, loop or ``custom_jvp`` stays as it was). Batches on CPU use it
(:func:`ped_jax._oem._problem.simulate_data`'s ``hold``); one estimate alone does
not, since there the extra fusions cost more than the repeated calls save.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax
from jax.extend.core import primitives as prim

from ._jaxpr import evaluate


def _held(v, x):
    """v, computed once: divided by 1.0 (2.0 where x is NaN, where v is NaN too)."""
    return v / jnp.where(jnp.isnan(x), 2.0, 1.0)


def _held_function(value, slope):
    """``value`` held, with the derivative ``slope(x, y)`` (y the held value) held by the caller.

    The value is held in the plain function too: one whose argument has no tangent may
    still scale one."""

    @jax.custom_jvp
    def fn(x):
        return _held(value(x), x)

    @fn.defjvp
    def _jvp(primals, tangents):
        (x,), (t,) = primals, tangents
        y = _held(value(x), x)
        return y, slope(x, y) * t

    return fn


_sin = _held_function(lax.sin, lambda x, y: _held(lax.cos(x), x))
_cos = _held_function(lax.cos, lambda x, y: -_held(lax.sin(x), x))
_tan = _held_function(lax.tan, lambda x, y: 1.0 + y * y)


_SWAPS = {prim.sin_p: _sin, prim.cos_p: _cos, prim.tan_p: _tan}


def _swap(eqn):
    """The held version of ``eqn``'s primitive, or None (complex or with an accuracy asked for)."""
    fn = _SWAPS.get(eqn.primitive)
    if fn is None or eqn.params.get("accuracy") is not None:
        return None
    if not jnp.issubdtype(eqn.outvars[0].aval.dtype, jnp.floating):
        return None
    return fn


def hold_trigonometry(fn):
    """``fn`` with its real sines, cosines and tangents computed once per value (same results)."""

    @functools.wraps(fn)
    def held(*args):
        flat, tree = jax.tree_util.tree_flatten(args)
        closed, shape = jax.make_jaxpr(lambda *a: fn(*jax.tree_util.tree_unflatten(tree, a)),
                                       return_shape=True)(*flat)
        outs = evaluate(closed.jaxpr, closed.consts, flat, swap=_swap)
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(shape), outs)

    return held
