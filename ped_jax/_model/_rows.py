"""A general model's decoupled state equations: each row at its own mixed state, traced once.

Equation decoupling evaluates row i of x' = f(x̃ᵢ, u, θ) at x̃ᵢ = KO[i]∘x + KOI[i]∘y:
every row sees its own mix of integrated and measured states, so a general ``state_fn``
is called once per row and only row i of each call is kept.  Written out like that, the
program holds n_states copies of the model, and XLA only drops the unused rows after
compiling all of them.

Here ``state_fn`` is traced once to a jaxpr.  Where it ends by stacking its rows
(``jnp.stack``, ``jnp.array([...])``, a ``concatenate`` of pieces), row i needs only the
equations behind its own piece: those are the ones evaluated at x̃ᵢ (:func:`needed`).
The program then holds about one model, and computes exactly what the per-row calls
compute after XLA's dead-code elimination.  A ``state_fn`` wrapped whole in ``jax.jit`` or
``jax.checkpoint`` is read inside the wrapper.  One of any other form (``F @ x``) is
evaluated whole per row, as before.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from ._jaxpr import evaluate, needed


def _row_pieces(jaxpr, nx: int):
    """For each row of the output, (the variable that holds it, its index there or None for a
    scalar); None when the output is not formed by stacking or concatenating pieces."""
    (out,) = jaxpr.outvars
    last = next((e for e in reversed(jaxpr.eqns) if out in e.outvars), None)
    if last is None:
        return None
    # By name: jax.extend does not export every primitive (``stack`` is jnp.stack's own).
    name = last.primitive.name
    if name == "stack" and last.params.get("axis") == 0 and len(last.invars) == nx \
            and all(getattr(v.aval, "shape", None) == () for v in last.invars):
        return [(v, None) for v in last.invars]
    if name == "concatenate" and last.params.get("dimension") == 0:
        rows = []
        for v in last.invars:
            shape = getattr(v.aval, "shape", None)
            if shape is None or len(shape) != 1:
                return None
            rows += [(v, j) for j in range(shape[0])]
        return rows if len(rows) == nx else None
    return None


# Calls that only wrap a function (a ``jax.jit`` or ``jax.checkpoint`` around state_fn): their
# body is the function, for forward-mode derivatives exactly (not custom_jvp: its rule counts).
_TRANSPARENT = {"jit", "pjit", "checkpoint", "remat", "remat2", "closed_call", "core_call"}


def _unwrapped(jaxpr, consts):
    """The jaxpr inside a state_fn that is one transparent call of its whole arguments."""
    while len(jaxpr.eqns) == 1:
        (eqn,) = jaxpr.eqns
        inner = eqn.params.get("jaxpr", eqn.params.get("call_jaxpr"))
        if eqn.primitive.name not in _TRANSPARENT or inner is None or list(eqn.invars) != list(jaxpr.invars) \
                or list(eqn.outvars) != list(jaxpr.outvars):
            break
        jaxpr, consts = (inner.jaxpr, inner.consts) if hasattr(inner, "consts") else (inner, [])
    return jaxpr, consts


def decoupled_rows(state_fn: Callable, x, y, u, p, KO):
    """``jnp.stack([state_fn(where(KO[i] > 0, x, y), u, p)[i] for i in rows])``, each row
    evaluating only the equations its own value needs."""
    nx = x.shape[0]
    flat_p, tree = jax.tree_util.tree_flatten(p)

    def flat(x_, u_, *values):
        return jnp.asarray(state_fn(x_, u_, jax.tree_util.tree_unflatten(tree, values)))

    closed = jax.make_jaxpr(flat)(x, u, *flat_p)
    jaxpr, consts = _unwrapped(closed.jaxpr, closed.consts)
    pieces = _row_pieces(jaxpr, nx)
    out = []
    for i in range(nx):
        mixed = jnp.where(KO[i] > 0, x, y)
        if pieces is None:
            out.append(flat(mixed, u, *flat_p)[i])
            continue
        var, j = pieces[i]
        (v,) = evaluate(jaxpr, consts, [mixed, u, *flat_p], outvars=[var], eqns=needed(jaxpr, [var]))
        out.append(jnp.asarray(v, x.dtype) if j is None else v[j])
    return jnp.stack(out)
