"""The small-perturbation model of the estimation models (:mod:`._estimation_models`):
:func:`linear_model`, a :class:`ped_jax.LinearModel` about the record's trim point, and its
matrices (:func:`linear_matrices`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._model._model import LinearModel
from ._estimation_models import (
    CONSTANT_INPUT,
    ESTIMATED,
    LINEAR_STATES,
    OUTPUTS,
    SURFACE_INPUTS,
    TrimConstants,
    _check_outputs,
    _parameters,
    _state_limits,
    table1_reference,
    trim_constants,
)

__all__ = ["linear_matrices", "linear_model"]


def linear_model(
    record,
    estimated: Sequence[str] = ESTIMATED,
    reference: Mapping[str, float] | None = None,
    outputs: Sequence[str] = OUTPUTS,
    name: str = "linear kinematics",
) -> LinearModel:
    """The LINEAR kinematic model (small perturbations about the record's trim point).

    Parameters: every Table 1 derivative (:data:`TABLE1_NAMES`) at its ``reference`` value
    (default: :func:`table1_reference`), ``estimated`` free, the others fixed. States
    ``alpha, q, theta, V`` (absolute); inputs :data:`SURFACE_INPUTS` (absolute) and the constant
    input ``one`` (:data:`CONSTANT_INPUT`) that carries the trim offsets.

    The equations are ``x' = F(p) (x - x0) + G(p) (u - u0)``, ``y = y0 + H(p) (x - x0) +
    D(p) (u - u0)``, written as the :class:`ped_jax.LinearModel` ``x' = F x + [G, c] [u; 1]``
    (the paper's Eqs. 1-3: decoupled, F o KO acts on the integrated states and F o KOI on the
    measured ones); :func:`linear_matrices` returns F, G, H, D about the trim point.
    """
    c = trim_constants(record)
    ref = table1_reference(record) if reference is None else dict(reference)
    outputs = _check_outputs(outputs)
    # NumPy constants: jnp.asarray of host values compiles a program per shape
    z0 = np.asarray([c.alpha0, 0.0, c.theta0, c.V0, *c.surfaces0])  # [x0; u0]
    y0 = {"alpha": c.alpha0, "q": 0.0, "theta": c.theta0, "V": c.V0, "nz": c.nz0, "qdot": 0.0}
    y_trim = np.asarray([y0[o] for o in outputs])
    rows = _linear_rows(c)
    eye = np.eye(4 + len(SURFACE_INPUTS))

    # F, G, H, D take traced parameters (the estimator) or host ones: on NumPy values (as
    # linear_matrices passes them) they are evaluated in NumPy, with no program to compile.
    def output_rows(p):
        xp = _namespace(p)
        xdot, nz = rows(p)
        pick = {"alpha": eye[0], "q": eye[1], "theta": eye[2], "V": eye[3], "nz": nz, "qdot": xdot[1]}
        return xp.stack([pick[o] for o in outputs])

    def offsets(M, m0):  # the constant column: m0 - M [x0; u0]
        return m0 - M @ z0

    def F(p):
        return rows(p)[0][:, :4]

    def G(p):
        xdot = rows(p)[0]
        return _namespace(p).concatenate([xdot[:, 4:], offsets(xdot, 0.0)[:, None]], axis=1)

    def H(p):
        return output_rows(p)[:, :4]

    def D(p):
        Y = output_rows(p)
        return _namespace(p).concatenate([Y[:, 4:], offsets(Y, y_trim)[:, None]], axis=1)

    return LinearModel(
        LINEAR_STATES, SURFACE_INPUTS + (CONSTANT_INPUT,), outputs, _parameters(ref, estimated),
        F=F, G=G, H=H, D=D, state_limits=_state_limits(LINEAR_STATES), name=name,
    )


def _linear_rows(c: TrimConstants):
    """p -> (d x'/d z (4, 10), d nz/d z (10,)) with z = (x - x0, u - u0) of the linear model.

    The small-perturbation equations are written once, on the basis vectors of z: every
    quantity below is the row of its coefficients on z, so the result is exact (the equations
    are linear) and costs no differentiation.
    """
    k0 = c.cbar / (2.0 * c.V0)
    qs0 = c.qbar0 * c.S
    m, g, V0 = c.mass, c.g, c.V0
    kn0 = qs0 / (m * g)
    ka0 = math.cos(c.alpha0) * qs0 / (m * V0)
    km0 = qs0 * c.cbar / c.Iy
    ca, sa = math.cos(c.alpha0), math.sin(c.alpha0)
    ct, st = math.cos(c.theta0), math.sin(c.theta0)
    E = np.eye(10)
    da, q, dth, dV = E[0], E[1], E[2], E[3]
    dM = dV / c.a0
    dqs = (2.0 * qs0 / V0) * dV  # d(qbar S) = 2 qbar0 S / V0 dV
    dnz_qs = c.CN0 * dqs / (m * g)  # load factor change from qbar at constant CN
    # numpy rows: the parts that do not depend on the parameters
    g_dax = (c.CT0 * dqs) / m - g * ct * dth
    g_a0 = q + (ca * (-c.CN0 * dqs / m - g * st * dth) - sa * g_dax) / V0
    cm_qs = c.Cm0 * dqs / qs0

    def rows(p):
        xp = _namespace(p)
        ctrl = {C: xp.concatenate([np.zeros(4), xp.stack([p[f"{C}_{s}"] for s in SURFACE_INPUTS])])
                for C in ("CT", "CN", "Cm")}
        dct = p["CT_alpha"] * da + p["CT_M"] * dM + ctrl["CT"]
        dcnb = p["CN_alpha"] * da + p["CN_q"] * k0 * q + p["CN_M"] * dM + ctrl["CN"]
        dcmb = p["Cm_alpha"] * da + p["Cm_q"] * k0 * q + p["Cm_M"] * dM + ctrl["Cm"] + cm_qs
        dax = g_dax + (qs0 / m) * dct
        a0_ = g_a0 - (sa / V0) * (qs0 / m) * dct
        ad, qd, dcn = _solve_rates(p, k0, kn0, ka0, km0, dcnb, dcmb, a0_, dnz_qs)
        dbz = -(qs0 * dcn + c.CN0 * dqs) / m - g * st * dth
        dVdot = ca * dax + sa * dbz
        xdot = xp.stack([ad, qd, q, dVdot])
        return xdot, kn0 * dcn + dnz_qs

    return rows


def _solve_rates(p, k, kn, ka, km, cnb, cmb, a0_, dnz0):
    """alphadot, qdot and CN from the implicit (affine) alphadot / qdot / nz terms.

    ``CN = cnb + CN_alphadot k ad + CN_qdot k^2 qd + CN_nz (kn CN + dnz0)``,
    ``Cm = cmb + Cm_alphadot k ad + Cm_qdot k^2 qd + Cm_nz (kn CN + dnz0)``,
    ``ad = a0_ - ka CN``, ``qd = km Cm``.
    """
    dn = 1.0 - p["CN_nz"] * kn
    cn0 = (cnb + p["CN_nz"] * dnz0) / dn
    cn_a = p["CN_alphadot"] * k / dn
    cn_q = p["CN_qdot"] * k * k / dn
    cm0 = cmb + p["Cm_nz"] * (kn * cn0 + dnz0)
    cm_a = p["Cm_alphadot"] * k + p["Cm_nz"] * kn * cn_a
    cm_q = p["Cm_qdot"] * k * k + p["Cm_nz"] * kn * cn_q
    a11, a12, b1 = 1.0 + ka * cn_a, ka * cn_q, a0_ - ka * cn0
    a21, a22, b2 = -km * cm_a, 1.0 - km * cm_q, km * cm0
    det = a11 * a22 - a12 * a21
    ad = (a22 * b1 - a12 * b2) / det
    qd = (a11 * b2 - a21 * b1) / det
    return ad, qd, cn0 + cn_a * ad + cn_q * qd


def _namespace(p: Mapping):
    """NumPy for parameters that are all host values, else jax.numpy (traced or JAX arrays)."""
    return jnp if any(isinstance(v, jax.Array) for v in p.values()) else np


def linear_matrices(model: LinearModel, params: Mapping[str, float] | None = None):
    """(F, G, H, D) of a :func:`linear_model` at ``params`` (default: its values), numpy.

    ``x' = F (x - x0) + G (u - u0)`` and ``y - y0 = H (x - x0) + D (u - u0)`` over the
    surfaces (the constant input's column, the trim offsets, left out). For a
    :func:`nonlinear_model` use ``jax.jacfwd`` at the trim point instead.
    """
    if not isinstance(model, LinearModel):
        raise ValueError("linear_matrices: expects a linear_model (a ped_jax.LinearModel)")
    p = {k: np.float64(v) for k, v in {**model.default_params(), **dict(params or {})}.items()}
    F, G, H, D = (np.asarray(f(p), np.float64) for f in (model.F, model.G, model.H, model.D))
    return F, G[:, :-1], H, D[:, :-1]
