"""The compiled design: BFGS on the criterion, vmapped over the starts; the exact limits after.

:func:`optimise` is one program per :class:`~ped_jax._design._information.Spec` (the model's
structure, the family's shape, the criterion and which limits are given): the prior values,
noise levels, limits and starts are its data, so a new design of the same structure runs
without compiling.  optimistix's BFGS minimises the smooth criterion over the input
parameters; the limits are no constraints of the solver but hold by the scaling of
:func:`~ped_jax._design._information.scaled_response` at every iterate.  :func:`assess` (a second
program) gives the response and the information of any input, and :func:`feasible` scales an
input down until every limit holds on the samples exactly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._compile import program
from ._information import Arrays, Spec, criterion, excursion_ratios, information, respond, scaled_response

TRACES = {"design": 0, "design_assess": 0}
"""How often each program has been traced (one per structure)."""


def _objective(spec: Spec, arrays: Arrays):
    def f(w, _):
        _, U, X = scaled_response(spec, arrays, spec.family.signal(w))
        return criterion(spec, arrays, information(spec, arrays, U, X))

    return f


def _optimise(spec: Spec, max_steps: int, arrays: Arrays, W0):
    TRACES["design"] += 1
    f = _objective(spec, arrays)
    solver = optx.BFGS(rtol=1e-7, atol=1e-9)

    def one(w0):
        sol = optx.minimise(f, solver, w0, max_steps=max_steps, throw=False)
        return sol.value, sol.stats["num_steps"]

    return jax.vmap(one)(W0)


optimise = program(_optimise, jit=jax.jit, static_argnums=(0, 1))


def _assess(spec: Spec, arrays: Arrays, v):
    TRACES["design_assess"] += 1
    U, X, Y = respond(spec, arrays, v)
    return U, X, Y, information(spec, arrays, U, X), excursion_ratios(spec, arrays, X)


assess = program(_assess, jit=jax.jit, static_argnums=0)


def limit_ratios(spec: Spec, arrays: Arrays, v: np.ndarray, exc: np.ndarray) -> dict[str, np.ndarray]:
    """Each limit's use on the samples: peak, rms (per input) and excursion (per limited state)."""
    out = {"peak": np.abs(v).max(axis=0) / np.asarray(arrays.peak)}
    if spec.rms:
        w = np.asarray(arrays.window)
        out["rms"] = np.sqrt((w[:, None] * v * v).sum(axis=0) / w.sum()) / np.asarray(arrays.rms)
    out["excursion"] = np.asarray(exc)
    return out


def feasible(spec: Spec, arrays: Arrays, v: np.ndarray, fill: bool = True, rounds: int = 12):
    """``v`` scaled so that every limit holds on the samples: each input to its peak and rms
    (``fill``: up to them, else only down), then all down by the largest excursion ratio, as
    often as a nonlinear response needs.  Returns (v, its assessment, the scale applied, ratios)."""
    v = np.array(v, np.float64)
    ratios = limit_ratios(spec, arrays, v, np.zeros(len(spec.excursions)))
    per_input = np.max(np.stack([r for k, r in ratios.items() if k != "excursion"]), axis=0)
    factor = np.where(per_input > 0, 1.0 / np.where(per_input > 0, per_input, 1.0), 1.0)
    if not fill:
        factor = np.minimum(factor, 1.0)
    v = v * factor[None, :]
    scale = factor.copy()
    for _ in range(rounds):
        out = [np.asarray(a) for a in assess(spec, arrays, jnp.asarray(v))]
        worst = float(out[4].max()) if out[4].size else 0.0
        if worst <= 1.0 + 1e-9:
            break
        shrink = (1.0 - 1e-9) / worst
        v, scale = v * shrink, scale * shrink
    return v, out, scale, limit_ratios(spec, arrays, v, out[4])
