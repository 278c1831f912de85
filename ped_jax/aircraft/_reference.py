"""Reference derivatives: the aero data set linearised at trim with ``jax.jacfwd`` (paper Table 1).

Nondimensional, per rad for angles and surfaces, per unit Mach. Rate normalisation (the
data set's own): ``q_hat = q cbar/(2V)``, ``alphadot_hat = alphadot cbar/(2V)``,
``qdot_hat = qdot (cbar/(2V))**2``. ``CT`` is the tangential force along body x, positive
forward (aero only, thrust excluded); ``CN`` the normal force, positive up (= -CZ).

The linear reference model is ``C = C0 + sum_k C_k (x_k - x_k0)`` over
``x = (alpha, M, q_hat, qdot_hat, alphadot_hat, eta_can, eta1..eta4, eps)`` with the trim
values of :func:`linearisation_point` (the rates are zero at trim). The data set is rigid:
it has no load-factor (aeroelastic) terms, so Table 1's CN_nz and Cm_nz are zero.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._compile import program
from ._aero import AeroData, aero_coefficients
from ._trim import TrimPoint, default_aircraft

REFERENCE_INPUTS = ("alpha", "M", "q", "alphadot", "qdot", "eta_can", "eta1", "eta2", "eta3", "eta4", "eps")
"""Order of the linearisation variables (q, alphadot, qdot normalised, see module docstring)."""

_ORDER = {
    "CT": ("alpha", "M", "eta_can", "eta1", "eta2", "eta3", "eta4", "eps"),
    "CN": ("alpha", "q", "qdot", "M", "alphadot", "eta_can", "eta1", "eta2", "eta3", "eta4", "eps"),
    "Cm": ("alpha", "q", "qdot", "M", "alphadot", "eta_can", "eta1", "eta2", "eta3", "eta4", "eps"),
}
REFERENCE_NAMES = tuple(f"{c}_{v}" for c, vs in _ORDER.items() for v in vs)
"""Names of :func:`reference_derivatives`, in the order of the paper's Table 1."""


def _trim_of(record_or_trim) -> TrimPoint:
    return record_or_trim if isinstance(record_or_trim, TrimPoint) else record_or_trim.trim


def longitudinal_aero(z, aero: AeroData | None = None):
    """``[CT, CN, Cm]`` of the data set at ``z`` (order :data:`REFERENCE_INPUTS`),
    symmetric flight (beta = p = r = 0, rudder 0)."""
    aero = default_aircraft().aero if aero is None else aero
    z = jnp.asarray(z, float)
    surf = jnp.concatenate([z[5:11], jnp.zeros(1)])
    c = aero_coefficients(aero, z[0], 0.0, z[1], 0.0, z[2], 0.0, z[3], z[4], surf)
    return jnp.stack([c[0], c[2], c[4]])


def reference_point(record_or_trim) -> np.ndarray:
    """The trim values of :data:`REFERENCE_INPUTS` as a (11,) array (NumPy)."""
    tp = _trim_of(record_or_trim)
    return np.concatenate([np.stack([np.asarray(tp.alpha, np.float64), np.asarray(tp.mach, np.float64)]),
                           np.zeros(3), np.asarray(tp.surfaces, np.float64)[:6]])


def linearisation_point(record_or_trim) -> dict[str, float]:
    """Trim values of the linearisation variables: ``alpha_0`` [rad], ``M_0``, ``V_0`` [m/s],
    ``eta_can_0``, ``eta1_0`` ... ``eta4_0``, ``eps_0`` [rad] (the rates are zero at trim)."""
    tp = _trim_of(record_or_trim)
    z = reference_point(tp)
    out = {"alpha_0": float(tp.alpha), "M_0": float(tp.mach), "V_0": float(tp.V)}
    out.update({f"{n}_0": float(z[i]) for i, n in enumerate(REFERENCE_INPUTS) if i >= 5})
    return out


@program
def _jac(aero, z0):
    return jax.jacfwd(longitudinal_aero)(z0, aero)


def reference_jacobian(record_or_trim, aero: AeroData | None = None):
    """d[CT, CN, Cm]/d(:data:`REFERENCE_INPUTS`) at trim, (3, 11), by ``jax.jacfwd`` (NumPy)."""
    aero = default_aircraft().aero if aero is None else aero
    return np.asarray(_jac(aero, reference_point(record_or_trim)))


def reference_derivatives(record_or_trim, aero: AeroData | None = None) -> dict[str, float]:
    """Reference derivatives at trim, named as in Table 1 (``CT_alpha``, ``CN_q``, ``Cm_eta_can``, ...).

    Args:
        record_or_trim: a :class:`FlightRecord` or a :class:`TrimPoint`.
        aero: data set (default: the package's).
    """
    jac = reference_jacobian(record_or_trim, aero)
    rows = {"CT": 0, "CN": 1, "Cm": 2}
    return {f"{c}_{v}": float(jac[rows[c], REFERENCE_INPUTS.index(v)]) for c, vs in _ORDER.items() for v in vs}


def trim_coefficients(record_or_trim) -> dict[str, float]:
    """Aerodynamic ``CT0``, ``CN0``, ``Cm0`` at trim (thrust excluded; Cm0 ~ 0 by trim)."""
    c = np.asarray(_trim_of(record_or_trim).coefficients)
    return {"CT0": float(c[0]), "CN0": float(c[2]), "Cm0": float(c[4])}


def _deviations(record, noisy: bool = False) -> dict:
    """The linearisation variables along a record, less their trim values (rates normalised
    with V0, as a linear model normalises them), name -> (n,) numpy array."""
    pt = linearisation_point(record)
    ch = record.noisy if noisy else record.clean
    k = float(record.constants.cbar) / (2 * pt["V_0"])
    dx = {"alpha": ch.alpha - pt["alpha_0"], "M": ch.mach - pt["M_0"], "q": ch.q * k,
          "alphadot": ch.alphadot * k, "qdot": ch.qdot * k * k}
    dx.update({n: getattr(ch, n) - pt[f"{n}_0"] for n in REFERENCE_INPUTS[5:]})
    return {n: np.asarray(v) for n, v in dx.items()}


def linearised_coefficients(record, noisy: bool = False, derivatives: dict | None = None) -> dict:
    """The linear reference model evaluated along a record: ``CT``, ``CN``, ``Cm`` (n,).

    Uses V0 in the rate normalisation, as a linear model would. Compare with
    ``record.coefficients`` to see the linearisation (model) error.
    """
    d = reference_derivatives(record) if derivatives is None else derivatives
    c0 = trim_coefficients(record)
    dx = _deviations(record, noisy)
    return {c: c0[f"{c}0"] + sum(d[f"{c}_{v}"] * dx[v] for v in vs) for c, vs in _ORDER.items()}


def linear_fit(record, free, derivatives: dict | None = None) -> dict[str, float]:
    """The least-squares linear fit of the data set's true coefficients along a record.

    For each coefficient (``CN``, ``Cm``) with derivatives in ``free`` (names as in
    :data:`REFERENCE_NAMES`), its true history along the clean record, less the terms of the
    other derivatives at their reference values, is fitted by the ``free`` derivatives and a
    constant. Returns the fitted derivatives: how well derivatives at trim describe the data
    set over the flown envelope (no dynamics, no noise), the bias the aerodynamic model alone
    would leave in a linear-derivative model of this maneuver.
    """
    unknown = [n for n in free if n not in REFERENCE_NAMES or n.startswith("CT_")]
    if unknown:
        raise ValueError(f"linear_fit: {unknown} are not reference derivatives of CN or Cm "
                         f"{[n for n in REFERENCE_NAMES if not n.startswith('CT_')]}")
    ref = reference_derivatives(record) if derivatives is None else derivatives
    dx = _deviations(record)
    out = {}
    for C in ("CN", "Cm"):
        vs, mine = _ORDER[C], [n for n in free if n.split("_", 1)[0] == C]
        if not mine:
            continue
        y = np.asarray(record.coefficients[C]) - sum(
            ref[f"{C}_{v}"] * dx[v] for v in vs if f"{C}_{v}" not in mine)
        X = np.stack([dx[n.split("_", 1)[1]] for n in mine] + [np.ones_like(y)], axis=1)
        sol = np.linalg.lstsq(X, y, rcond=None)[0]
        out.update({n: float(sol[i]) for i, n in enumerate(mine)})
    return {n: out[n] for n in free}


__all__ = [
    "REFERENCE_INPUTS", "REFERENCE_NAMES", "longitudinal_aero", "reference_point",
    "linearisation_point", "reference_jacobian", "reference_derivatives", "trim_coefficients",
    "linearised_coefficients", "linear_fit",
]
