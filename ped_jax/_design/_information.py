"""The information of an input: response, limits by scaling, Fisher matrix, criteria.

M = Σ_k S_kᵀ R⁻¹ S_k, with S_k = ∂ŷ_k/∂θ the output sensitivities of the estimation model at
the prior parameters, from :func:`ped_jax._oem._jacobian.errors_and_jacobian`: the same
forward-mode derivative through the integration that the estimator's Gauss-Newton steps and
its Cramér-Rao bounds use, with the model's inputs U and its measured states (the states of
the decoupled equations) taken from the predicted response.  R = diag(σ²) is the expected
noise.  Its gradient with respect to the input parameters is one more (reverse-mode)
differentiation, through the same program.

The limits hold by construction: each input is scaled to its peak (and rms) limit, then all of
them together so that no limited state moves further from its zero-input response than its
limit.  The maxima are smooth (log-sum-exp, never below the maximum), so the criterion is a
smooth function of the input parameters; the exact limits are then checked on the samples.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Hashable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from .._model._integrate import OVERFLOW
from .._oem._jacobian import errors_and_jacobian
from .._oem._problem import ManeuverData, Problem, param_dict, simulate_data
from .._types import Array, Float
from ._family import Multisines, Steps

CRITERIA = ("worst", "D", "A")
WORST_SHARPNESS = 20.0  # of the smooth max over the log relative variances


@dataclasses.dataclass(frozen=True)
class Spec:
    """The static structure of a design: what one compiled program serves."""

    problem: Problem
    family: Multisines | Steps
    designed: tuple[int, ...]
    """The model's input columns the design drives (open loop); () with a closed loop."""
    excursions: tuple[int, ...]
    """The limited states (indices into the model's states)."""
    rms: bool
    closed_loop_key: Hashable = None
    closed_loop: Callable | None = dataclasses.field(default=None, compare=False, hash=False)


class Arrays(eqx.Module):
    """The data of a design: prior parameters, base inputs, noise, limits."""

    theta: Float[Array, " n"]
    fixed: Float[Array, " nf"]
    KO: Float[Array, "nx nx"]
    x0: Float[Array, " nx"]
    U0: Float[Array, "N nu"]
    h: Float[Array, ""]
    inv_var: Float[Array, " ny"]
    peak: Float[Array, " m"]
    rms: Float[Array, " m"]
    window: Float[Array, " N"]
    excursion: Float[Array, " ne"]
    X_base: Float[Array, "N nx"]
    U_base: Float[Array, "N nu"]
    scale: Float[Array, " n"]
    weights: Float[Array, " n"]
    """The A criterion's weight of each estimated parameter; 0 for one that is no target."""
    targets: Float[Array, " n"]
    """1 for a target of the worst-bound criterion, else 0."""
    criterion: Float[Array, ""]
    """The index of the criterion in :data:`CRITERIA` (data: one program serves them all)."""
    sharpness: Float[Array, ""]


def smooth_max(a, sharpness, axis=0):
    """A smooth maximum of ``a >= 0`` along ``axis``, never below the maximum (log-sum-exp at
    ``sharpness`` in units of the maximum)."""
    top = jax.lax.stop_gradient(jnp.maximum(jnp.max(a, axis=axis, keepdims=True), 1e-300))
    return jnp.squeeze(top, axis) * logsumexp(sharpness * a / top, axis=axis) / sharpness


def _data(spec: Spec, arrays: Arrays, U, X) -> ManeuverData:
    """The predicted maneuver as the estimator's arrays: inputs U, measured states X."""
    nx, ny = arrays.x0.shape[0], arrays.inv_var.shape[0]
    inf = jnp.full(nx, jnp.inf)
    return ManeuverData(U, jnp.zeros((U.shape[0], ny)), X, arrays.x0, arrays.h, jnp.zeros(()), inf, inf,
                        jnp.full(nx, OVERFLOW), x0_idx=np.full(nx, -1), out_bias=jnp.zeros(ny),
                        out_bias_idx=np.full(ny, -1), state_bias=jnp.zeros(nx), state_bias_idx=np.full(nx, -1))


def respond(spec: Spec, arrays: Arrays, v):
    """The model's inputs U, states X and outputs Ŷ for the designed input samples ``v`` (N, m)."""
    problem = spec.problem
    model = problem.model
    p = param_dict(problem, arrays.theta, arrays.fixed)
    if spec.closed_loop is not None:
        U, X = spec.closed_loop(v, p)
        U, X = jnp.asarray(U, jnp.float64), jnp.asarray(X, jnp.float64)
        Y = jax.vmap(lambda x, u: jnp.asarray(model.output_fn(x, u, p)))(X, U)
        return U, X, Y
    U = jnp.asarray(arrays.U0).at[:, np.asarray(spec.designed)].add(v)
    X, Y, _ = simulate_data(model, None, problem.method, _data(spec, arrays, U, arrays.X_base), p,
                            freeze=False, diagnose=False)
    return U, X, Y


def information(spec: Spec, arrays: Arrays, U, X):
    """M = Σ Sᵀ R⁻¹ S of the estimated parameters on the response (U, X), coupling KO."""
    _, _, Js = errors_and_jacobian(spec.problem, arrays.KO, arrays.theta, arrays.fixed,
                                   [_data(spec, arrays, U, X)])
    J = Js[0]
    return jnp.einsum("nyi,y,nyj->ij", J, arrays.inv_var, J)


def excursion_ratios(spec: Spec, arrays: Arrays, X, sharpness=None):
    """Each limited state's largest |x - x(zero input)| over its limit (smooth with ``sharpness``)."""
    if not spec.excursions:
        return jnp.zeros(0)
    d = jnp.abs(X - arrays.X_base)[:, np.asarray(spec.excursions)]
    top = jnp.max(d, axis=0) if sharpness is None else smooth_max(d, sharpness)
    return top / arrays.excursion


def scaled_response(spec: Spec, arrays: Arrays, s):
    """The raw signal ``s`` scaled onto the limits, and the response: each input to its peak
    (and rms), then all of them down, where a limited state would move too far, as far as it
    would.  The response to the scaled-down input is the response's departure from the
    zero-input one scaled alike (exact for a linear model; the limits are checked exactly
    afterwards, :func:`ped_jax._design._optimise.feasible`).  Returns (v, U, X)."""
    beta = arrays.sharpness
    factor = arrays.peak / smooth_max(jnp.abs(s), beta)
    if spec.rms:
        rms = jnp.sqrt(jnp.sum(arrays.window[:, None] * s * s, axis=0) / jnp.sum(arrays.window))
        factor = jnp.minimum(factor, arrays.rms / rms)
    v = s * factor[None, :]
    U, X, _ = respond(spec, arrays, v)
    if spec.excursions:
        c = jnp.minimum(1.0, 1.0 / smooth_max(excursion_ratios(spec, arrays, X, beta), beta))
        v, U, X = v * c, arrays.U_base + c * (U - arrays.U_base), arrays.X_base + c * (X - arrays.X_base)
    return v, U, X


def relative_variances(arrays: Arrays, M):
    """diag(M⁻¹)/θ² (θ = 1 for a parameter at 0), by a Cholesky factor of the scaled M."""
    Ms = arrays.scale[:, None] * M * arrays.scale[None, :]
    L = jnp.linalg.cholesky(Ms)
    Linv = jax.scipy.linalg.solve_triangular(L, jnp.eye(M.shape[0]), lower=True)
    return jnp.sum(Linv * Linv, axis=0), L


def criterion(spec: Spec, arrays: Arrays, M):
    """The value minimised, chosen by ``arrays.criterion``: the log of the worst relative CR
    bound of the targets (smooth), -log det / n of the scaled M (D), or the log of the weighted
    sum of the relative variances (A).  All three are computed (one Cholesky factor serves them)."""
    rel, L = relative_variances(arrays, M)
    d_opt = -2.0 * jnp.sum(jnp.log(jnp.diagonal(L))) / M.shape[0]
    a_opt = jnp.log(jnp.sum(arrays.weights * rel))
    log_rel = jnp.where(arrays.targets > 0, jnp.log(rel), -jnp.inf)
    worst = 0.5 * logsumexp(WORST_SHARPNESS * log_rel) / WORST_SHARPNESS
    return jnp.select([arrays.criterion == 1, arrays.criterion == 2], [d_opt, a_opt], worst)
