"""Estimation models of the paper: linear and nonlinear kinematics in the Table 1 derivatives.

Both models describe the longitudinal motion of the aircraft with the *linear* aerodynamic
model of Table 1 (the data set linearised at trim, :mod:`._reference`)::

    CT = CT0 + CT_alpha da + CT_M dM + sum_s CT_s ds
    CN = CN0 + CN_alpha da + CN_q q_hat + CN_nz dnz + CN_qdot qdot_hat + CN_M dM
             + CN_alphadot alphadot_hat + sum_s CN_s ds
    Cm = Cm0 + (the same terms with Cm_...)

with ``da = alpha - alpha0``, ``dM = M - M0``, ``ds = s - s0`` for the surfaces
``s = eta_can, eta1..eta4, eps``, ``q_hat = q cbar/(2V)``, ``alphadot_hat = alphadot cbar/(2V)``,
``qdot_hat = qdot (cbar/(2V))**2`` and ``dnz = nz - nz0``. ``CT0, CN0, Cm0`` and every
``*0`` are the trim values of the record (:func:`trim_constants`). The data set is rigid, so
Table 1's load-factor derivatives ``CN_nz`` and ``Cm_nz`` are 0 (they are parameters, fixed at
0, so that every Table 1 derivative is in the model). The alphadot, qdot and nz terms make
the force and moment equations implicit; they are affine in (alphadot, qdot), so the 2x2
system is solved exactly, as in the truth simulator.

Channels (both models): inputs are the recorded, absolute surface deflections ``eta_can,
eta1..eta4, eps`` [rad] (and, for the linear model, the constant input ``one``); states and
outputs are the recorded absolute ``alpha`` [rad], ``q`` [rad/s], ``theta`` [rad], ``V`` [m/s]
(and ``h`` [m] in the nonlinear model with ``altitude``), outputs also
``nz`` [g] (body-axis load factor, ``qbar S CN / (m g)``) and optionally ``qdot`` [rad/s^2].
The models subtract the trim values themselves, so a :class:`ped_jax.Maneuver` built from the
record as recorded (:func:`maneuver_from_record`) fits both.

* :func:`linear_kinematics_model`: the paper's linear kinematic model, the nonlinear model
  below with every kinematic relation (sin, cos of alpha and theta, the 1/V of alphadot) to
  first order about trim; the forces stay ``qbar(V) S C`` of the nondimensional derivatives.
  Its Jacobian at trim is :func:`linear_model`'s.
* :func:`linear_model`: the small-perturbation equations about the trim point (straight and
  level, ``theta0 = alpha0``, ``q0 = 0``), with constant ``qbar0``, ``V0`` and ``a0``, but with
  the speed derivative of the dynamic pressure (``d qbar / dV = 2 qbar0 / V0``), as in the usual
  X_u, Z_u, M_u terms. Affine in the states and inputs: ``x' = F (x - x0) + G (u - u0)``, a
  :class:`ped_jax.LinearModel` whose constant input carries the trim offsets.
* :func:`nonlinear_model`: the full nonlinear longitudinal point-mass-plus-pitch kinematics in
  wind/body axes: ``qbar = rho(h) V^2/2``, ``M = V/a(h)``, ``q_hat = q cbar/(2V)``, the trigonometry
  of alpha and theta, gravity, and the thrust (constant, along body x, as in the simulator):

      V'     = cos(a) (X/m - g sin(th)) + sin(a) (g cos(th) - qbar S CN/m),   X = qbar S CT + T
      alpha' = q + [cos(a) (g cos(th) - qbar S CN/m) - sin(a) (X/m - g sin(th))] / V
      q'     = qbar S cbar Cm / Iy,    theta' = q,    h' = V sin(theta - alpha)

  With ``altitude=False`` the atmosphere is frozen at the trim altitude (no ``h`` state).

The six estimated derivatives (:data:`ESTIMATED`) are free; every other derivative is fixed at
its reference value (``Parameter(value, free=False)``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._compile import program
from .._data._maneuver import Maneuver
from .._model._integrate import TABLEAUS, integrator_step, rk_step
from .._model._model import LinearModel, Model, Parameter
from ._atmosphere import isa
from ._fcs import controller_rates, surface_commands
from ._reference import linearisation_point, reference_derivatives, trim_coefficients
from ._trim import default_aircraft

SURFACE_INPUTS = ("eta_can", "eta1", "eta2", "eta3", "eta4", "eps")
"""Surface inputs of both estimation models (absolute deflections, rad)."""
CONSTANT_INPUT = "one"
"""The constant input (1.0) of the linear model: its column carries the trim offsets."""

ESTIMATED = ("CN_alpha", "CN_q", "CN_eta_can", "Cm_alpha", "Cm_q", "Cm_eta_can")
"""The derivatives the paper estimates (Table 1, note a)."""

_CT = ("alpha", "M", "eta_can", "eta1", "eta2", "eta3", "eta4", "eps")
_CN = ("alpha", "q", "nz", "qdot", "M", "alphadot", "eta_can", "eta1", "eta2", "eta3", "eta4", "eps")
TABLE1_NAMES = (
    tuple(f"CT_{v}" for v in _CT) + tuple(f"CN_{v}" for v in _CN) + tuple(f"Cm_{v}" for v in _CN)
)
"""Every derivative of Table 1, in its order (32: the 30 reference ones and CN_nz, Cm_nz)."""

LINEAR_STATES = ("alpha", "q", "theta", "V")
NONLINEAR_STATES = ("alpha", "q", "theta", "V", "h")
OUTPUTS = ("alpha", "q", "theta", "V", "nz")
OPTIONAL_OUTPUTS = ("qdot",)


@dataclasses.dataclass(frozen=True)
class TrimConstants:
    """Constants of the estimation models (SI, rad), the trim values of a record."""

    mass: float
    Iy: float
    S: float
    cbar: float
    g: float
    thrust: float
    V0: float
    alpha0: float
    theta0: float
    h0: float
    rho0: float
    a0: float
    qbar0: float
    M0: float
    CT0: float
    CN0: float
    Cm0: float
    nz0: float
    surfaces0: tuple[float, ...]  # trim deflections, order SURFACE_INPUTS

    @property
    def x0(self) -> dict[str, float]:
        """Trim values of the states."""
        return {"alpha": self.alpha0, "q": 0.0, "theta": self.theta0, "V": self.V0, "h": self.h0}


def trim_constants(record) -> TrimConstants:
    """The constants of the estimation models from a :class:`FlightRecord`."""
    c = record.constants
    pt = linearisation_point(record)
    c0 = trim_coefficients(record)
    qbar0, S, mass, g = float(c.qbar0), float(c.S), float(c.mass), float(c.g)
    return TrimConstants(
        mass=mass, Iy=float(c.Iy), S=S, cbar=float(c.cbar), g=g, thrust=float(c.thrust),
        V0=float(c.V0), alpha0=float(c.alpha0), theta0=float(c.theta0), h0=float(c.altitude),
        rho0=float(c.rho0), a0=float(c.a0), qbar0=qbar0, M0=float(c.mach0),
        CT0=c0["CT0"], CN0=c0["CN0"], Cm0=c0["Cm0"], nz0=qbar0 * S * c0["CN0"] / (mass * g),
        surfaces0=tuple(pt[f"{s}_0"] for s in SURFACE_INPUTS),
    )


def table1_reference(record) -> dict[str, float]:
    """Reference values of every Table 1 derivative (``CN_nz = Cm_nz = 0``: rigid data set)."""
    ref = reference_derivatives(record)
    return {n: ref.get(n, 0.0) for n in TABLE1_NAMES}


def _parameters(reference: Mapping[str, float], estimated: Sequence[str]) -> dict[str, Parameter]:
    unknown = [n for n in estimated if n not in TABLE1_NAMES]
    if unknown:
        raise ValueError(f"estimated: {unknown} are not Table 1 derivatives {list(TABLE1_NAMES)}")
    return {n: Parameter(float(reference.get(n, 0.0)), free=n in estimated) for n in TABLE1_NAMES}


def _aero_matrix(p):
    """d[CT, CN, Cm]/d(alpha, q_hat, M, eta_can, eta1..eta4, eps) (3, 9) from the parameters."""
    def row(C):
        q = p[f"{C}_q"] if C != "CT" else jnp.zeros(())
        return jnp.stack([p[f"{C}_alpha"], q, p[f"{C}_M"]] + [p[f"{C}_{s}"] for s in SURFACE_INPUTS])

    return jnp.stack([row("CT"), row("CN"), row("Cm")])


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


def _atmosphere_taylor(h0: float):
    """rho, d rho/dh, d2 rho/dh2, 1/a, d(1/a)/dh, d2(1/a)/dh2 of the ISA at ``h0`` (floats).

    The second-order expansion is exact to about 1e-7 (relative) within 100 m of h0 and to
    1e-10 within 10 m (the 3211 climbs 7 m).
    """
    return tuple(float(v) for v in np.asarray(_isa_taylor(np.float64(h0))).T.ravel())


@program
def _isa_taylor(h):  # one small program (eagerly, the derivatives compiled 70 small ones)
    def f(h):
        _, _, rho, a = isa(h)
        return jnp.stack([rho, 1.0 / a])

    return jnp.stack([f(h), jax.jacfwd(f)(h), jax.jacfwd(jax.jacfwd(f))(h)])


def _outputs(names, x, xdot, nz):
    pick = {"alpha": x[0], "q": x[1], "theta": x[2], "V": x[3], "nz": nz, "qdot": xdot[1]}
    return jnp.stack([pick[n] for n in names])


def _check_outputs(outputs):
    outputs = tuple(outputs)
    bad = [o for o in outputs if o not in OUTPUTS + OPTIONAL_OUTPUTS]
    if bad:
        raise ValueError(f"outputs: {bad} not among {list(OUTPUTS + OPTIONAL_OUTPUTS)}")
    return outputs


def _state_limits(states):
    # |x| beyond these is a runaway regardless of the measurements (about 60 deg, 2900 deg/s).
    lim = {"alpha": 1.0, "q": 50.0, "theta": 1.5, "V": 1000.0, "h": 1e5}
    return {s: lim[s] for s in states}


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


def _kinematic_factors(c: TrimConstants, linear: bool):
    """(alpha, theta, V) -> (sin a, cos a, sin th, cos th, 1/V) of the kinematic relations.

    ``linear``: each to first order about trim (the linear kinematics); else exact.
    """
    if not linear:
        return lambda a, th, V: (jnp.sin(a), jnp.cos(a), jnp.sin(th), jnp.cos(th), 1.0 / V)
    sa0, ca0, st0, ct0 = (math.sin(c.alpha0), math.cos(c.alpha0), math.sin(c.theta0),
                          math.cos(c.theta0))

    def first_order(a, th, V):
        da, dth = a - c.alpha0, th - c.theta0
        return (sa0 + ca0 * da, ca0 - sa0 * da, st0 + ct0 * dth, ct0 - st0 * dth,
                (2.0 - V / c.V0) / c.V0)

    return first_order


def _nonlinear_rhs(c: TrimConstants, altitude: bool, linear_kinematics: bool = False):
    """(x, u, p) -> (x', nz) of the kinematic model (see the module docstring): exact
    kinematics, or with ``linear_kinematics`` the kinematic relations to first order about trim
    (:func:`linear_kinematics_model`)."""
    m, g, S, cbar, Iy, T = c.mass, c.g, c.S, c.cbar, c.Iy, c.thrust
    factors = _kinematic_factors(c, linear_kinematics)
    c0 = np.asarray([c.CT0, c.CN0, c.Cm0])
    r0 = np.asarray([c.alpha0, 0.0, c.M0] + list(c.surfaces0))
    atm = _atmosphere_taylor(c.h0) if altitude else None  # the model without h does not read it
    mu_ = S * cbar / (4.0 * m)  # k * (cos(a) qbar S / (m V)) = cos(a) rho mu_
    nu_ = S * cbar**3 / (8.0 * Iy)  # k^2 * (qbar S cbar / Iy) = rho nu_

    def implicit(p, cnb, cmb, ka0, mu, nu, kn):
        # the alphadot / qdot / nz terms, solved for (CN, Cm): with alphadot_hat = k a0_ -
        # rho mu_ cos(a) CN and qdot_hat = rho nu_ Cm the system is 2x2 linear
        m11 = 1.0 + p["CN_alphadot"] * mu - p["CN_nz"] * kn
        m12 = -p["CN_qdot"] * nu
        m21 = p["Cm_alphadot"] * mu - p["Cm_nz"] * kn
        m22 = 1.0 - p["Cm_qdot"] * nu
        r1 = cnb - p["CN_nz"] * c.nz0 + p["CN_alphadot"] * ka0
        r2 = cmb - p["Cm_nz"] * c.nz0 + p["Cm_alphadot"] * ka0
        inv_det = 1.0 / (m11 * m22 - m12 * m21)
        return (m22 * r1 - m12 * r2) * inv_det, (m11 * r2 - m21 * r1) * inv_det

    def rhs(x, u, p):
        alpha, q, theta, V = x[0], x[1], x[2], x[3]
        if altitude:
            dh = x[4] - c.h0
            rho = atm[0] + dh * (atm[1] + 0.5 * dh * atm[2])
            inv_a = atm[3] + dh * (atm[4] + 0.5 * dh * atm[5])
        else:
            rho, inv_a = c.rho0, 1.0 / c.a0
        sa, ca, sth, cth, inv_V = factors(alpha, theta, V)
        qs = 0.5 * rho * V * V * S
        k = (0.5 * cbar) / V  # the rate normalisation of the data set: exact in both
        # linear aerodynamics: [CT, CN, Cm] = C0 + A(p) (r - r0), r = (alpha, q_hat, M, surfaces)
        r = jnp.concatenate([jnp.stack([alpha, k * q, V * inv_a]), u]) - r0
        ctc, cnb, cmb = c0 + _aero_matrix(p) @ r
        fx = (qs * ctc + T) / m - g * sth  # along body x: aero + thrust + gravity
        a0_ = q + (ca * g * cth - sa * fx) * inv_V  # alphadot without the normal force
        kn = qs / (m * g)
        cn, cm = implicit(p, cnb, cmb, k * a0_, rho * mu_ * ca * (V * inv_V), rho * nu_, kn)
        ad = a0_ - (ca * qs / m) * inv_V * cn
        qd = (qs * cbar / Iy) * cm
        fz = g * cth - qs * cn / m  # along body z (down): gravity - normal force
        Vdot = ca * fx + sa * fz
        rates = [ad, qd, q, Vdot] + ([V * (sth * ca - cth * sa)] if altitude else [])
        return jnp.stack(rates), kn * cn

    return rhs


def linear_kinematics_model(
    record,
    estimated: Sequence[str] = ESTIMATED,
    reference: Mapping[str, float] | None = None,
    outputs: Sequence[str] = OUTPUTS,
    name: str = "linear kinematics",
) -> Model:
    """The paper's LINEAR kinematic model: linear kinematics, nondimensional aerodynamics.

    As :func:`nonlinear_model` without altitude (states ``alpha, q, theta, V``), but every
    kinematic relation is taken to first order about trim: the sines and cosines of alpha and
    theta (the axes of the forces and of gravity) and the 1/V of the alphadot equation. The
    aerodynamic forces and moments stay ``qbar(V) S C`` with the Table 1 coefficients, and the
    rate normalisation ``q cbar/(2V)`` that of the data set. Its Jacobian at trim is
    :func:`linear_model`'s; it differs from the nonlinear kinematics by the curvature of the
    kinematic relations only.

    Arguments:
        record: the :class:`FlightRecord` whose trim point and constants the model takes.
        estimated, reference, outputs, name: as :func:`nonlinear_model`.

    Returns:
        A :class:`ped_jax.Model` in every Table 1 derivative, ``estimated`` free.
    """
    return _kinematic_model(record, estimated, reference, outputs, False, True, name)


def nonlinear_model(
    record,
    estimated: Sequence[str] = ESTIMATED,
    reference: Mapping[str, float] | None = None,
    outputs: Sequence[str] = OUTPUTS,
    altitude: bool = True,
    name: str = "nonlinear kinematics",
) -> Model:
    """The NONLINEAR kinematic model: full longitudinal kinematics, linear aerodynamics.

    As :func:`linear_model`; states ``alpha, q, theta, V`` and, with ``altitude``, ``h`` [m]
    (ISA density and speed of sound at h, to second order about the trim altitude; the
    record's ``h`` channel measures it).
    """
    return _kinematic_model(record, estimated, reference, outputs, altitude, False, name)


def _kinematic_model(record, estimated, reference, outputs, altitude, linear_kinematics, name):
    c = trim_constants(record)
    ref = table1_reference(record) if reference is None else dict(reference)
    outputs = _check_outputs(outputs)
    states = NONLINEAR_STATES if altitude else LINEAR_STATES
    rhs = _nonlinear_rhs(c, altitude, linear_kinematics)

    # Not rematerialised (jax.checkpoint): that once cut the compile time of an estimation to
    # a third, but it hides the rows from decoupling (ped_jax._model._rows), and the default schedule's
    # program then compiled in 7.9 s instead of 5.2 s and ran in 113 ms instead of 40 ms.
    def state_fn(x, u, p):
        return rhs(x, u, p)[0]

    def output_fn(x, u, p):
        xdot, nz = rhs(x, u, p)
        return _outputs(outputs, x, xdot, nz)

    return Model(
        states, SURFACE_INPUTS, outputs, state_fn, output_fn, _parameters(ref, estimated),
        state_limits=_state_limits(states), name=name,
    )


# -- maneuvers -------------------------------------------------------------------------
MANEUVER_UNITS = {
    "one": "-", "eta_can": "rad", "eta1": "rad", "eta2": "rad", "eta3": "rad", "eta4": "rad",
    "eps": "rad",
    "alpha": "rad", "q": "rad/s", "theta": "rad", "V": "m/s", "nz": "g", "qdot": "rad/s^2", "h": "m",
}
MANEUVER_OUTPUTS = ("alpha", "q", "theta", "V", "nz", "qdot", "h")


def maneuver_from_record(
    record,
    model: Model | None = None,
    noisy: bool = True,
    name: str = "3211",
    initial: str = "trim mean",
) -> Maneuver:
    """The record as a :class:`ped_jax.Maneuver` for the estimation models.

    Inputs :data:`SURFACE_INPUTS` and the constant ``one``, outputs ``alpha, q, theta, V, nz,
    qdot, h`` as recorded
    (``noisy`` or clean channels). ``initial="trim mean"`` sets the initial state of each of the
    ``model``'s states (default: the nonlinear model's) to the mean of the record's trim segment
    (t < the 3211 start, 24 samples): the flight-test practice, which keeps the measurement noise
    of the first sample out of the integration. ``initial="first"``: the first sample.
    """
    ch = record.noisy if noisy else record.clean
    t = np.asarray(record.t)
    inputs = {s: np.asarray(getattr(ch, s)) for s in SURFACE_INPUTS}
    inputs[CONSTANT_INPUT] = np.ones(t.size)
    outputs = {o: np.asarray(getattr(ch, o)) for o in MANEUVER_OUTPUTS}
    states = NONLINEAR_STATES if model is None else model.states
    if initial == "trim mean":
        seg = t < float(record.maneuver.t_start) - 1e-9
        x0 = {s: float(np.mean(outputs[s][seg])) for s in states}
    elif initial == "first":
        x0 = {}
    else:
        raise ValueError(f"initial: {initial!r} is not 'trim mean' or 'first'")
    return Maneuver(t, inputs, outputs, name=name, initial_state=x0, units=MANEUVER_UNITS)


# -- data generated by an estimation model: the no-model-error case ----------------------
def _closed_loop(model_fns, n_inputs, params, x0, stick, u_trim, delta0, alpha0, dt, substeps, fcs):
    """The estimation model flown with the simulator's flight control system and actuators."""
    state_fn, output_fn = model_fns
    nx, n_extra = x0.shape[0], n_inputs - len(SURFACE_INPUTS)  # the constant input, if any

    def inputs(pos):
        return jnp.concatenate([pos[:6], jnp.ones(n_extra)])

    def f(z, s):
        x, pos, xf = z[:nx], z[nx:nx + 7], z[nx + 7]
        cmd = surface_commands(fcs, x[0], x[1], xf, alpha0, delta0)
        pdot, xfdot = controller_rates(fcs, pos, xf, cmd, s)
        return jnp.concatenate([state_fn(x, inputs(pos), params), pdot, jnp.stack([xfdot])])

    h = dt / substeps

    def sample(z, s):
        def sub(_, z):
            return rk_step(TABLEAUS["rk4"], lambda zi, c: f(zi, s), z, h)

        return jax.lax.fori_loop(0, substeps, sub, z), z

    z0 = jnp.concatenate([x0, u_trim, jnp.zeros(1)])
    _, zs = jax.lax.scan(sample, z0, stick)
    X, U = zs[:, :nx], jax.vmap(inputs)(zs[:, nx:nx + 7])
    Y = jax.vmap(lambda x, u: output_fn(x, u, params))(X, U)
    return X, U, Y


def _consistent_states(model, params, x0, U, dt, iterations):
    """The model's states on the samples, integrated with the estimator's own discretisation.

    Each sample interval is the completely decoupled RK4 step of :func:`ped_jax.estimate` with
    the measured states equal to the integrated ones (linear between samples, as the estimator
    interpolates them); the step is implicit in the end value and solved by fixed-point
    iteration. The result is an exact fixed point of the decoupled estimation: data without
    any model error, numerical ones included.
    """
    KO = jnp.eye(x0.shape[0])

    def f(x, y, u):
        return model.derivative(x, y, u, params, KO)

    def step(x, uu):
        u0, u1 = uu

        def phi(_, x1):  # the estimator's own step, with y = x linear over the interval
            return integrator_step("rk4", f, x, dt, u0, u1, x, x1)

        x1 = jax.lax.fori_loop(0, iterations, phi, x)
        return x1, x1

    _, X = jax.lax.scan(step, x0, (U[:-1], U[1:]))
    return jnp.concatenate([x0[None], X])


@program
def _model_data(model, params, x0, stick, u_trim, delta0, alpha0, dt, substeps, fcs, consistent):
    """:func:`_closed_loop`, then (``consistent``) :func:`_consistent_states` and the outputs
    on them: one program."""
    X, U, Y = _closed_loop((model.state_fn, model.output_fn), len(model.inputs), params, x0, stick, u_trim,
                           delta0, alpha0, dt, substeps, fcs)
    if consistent:
        X = _consistent_states(model, params, x0, U, dt, 40)
        Y = jax.vmap(lambda x, u: model.output_fn(x, u, params))(X, U)
    return X, U, Y


def model_maneuver(record, model: Model, params: Mapping[str, float] | None = None,
                   substeps: int = 8, consistent: bool = True,
                   name: str = "3211 (model data)") -> Maneuver:
    """Noise-free data generated by the estimation ``model`` itself (no model error).

    The model (default: its parameter values, i.e. the reference derivatives) is flown through
    the record's 3211 with the simulator's flight control system and actuators, so that the
    unstable model stays bounded (RK4, ``substeps`` steps per sample); the surfaces it moves
    are the inputs. With ``consistent`` (default) the states are then integrated again from
    those inputs with the estimator's own discretisation at the sample rate
    (:func:`_consistent_states`), so that the data carry no numerical model error either;
    otherwise they are the fine closed-loop solution (whose difference from the sample-rate
    integration of the estimator is a small model error of its own). The outputs are the
    model's outputs on these states; the initial state is the trim point exactly.
    """
    c = trim_constants(record)
    p = {**model.default_params(), **dict(params or {})}
    p = {k: np.float64(v) for k, v in p.items()}  # host values: jnp ones compile programs
    fcs = default_aircraft().fcs
    x0 = np.asarray([c.x0[s] for s in model.states])
    u_trim = np.concatenate([np.asarray(c.surfaces0), np.zeros(1)])
    stick = np.asarray(record.maneuver.stick_samples())
    dt = float(record.constants.dt)
    X, U, Y = (np.asarray(a) for a in _model_data(model, p, x0, stick, u_trim, np.float64(record.trim.delta_pitch),
                                                  c.alpha0, dt, substeps, fcs, bool(consistent)))
    outputs = {o: Y[:, i] for i, o in enumerate(model.outputs)}
    outputs.update({s: X[:, i] for i, s in enumerate(model.states) if s not in outputs})
    inputs = {s: U[:, i] for i, s in enumerate(SURFACE_INPUTS)}
    inputs[CONSTANT_INPUT] = np.ones(U.shape[0])
    return Maneuver(np.asarray(record.t), inputs, outputs, name=name,
                    initial_state={s: float(x0[i]) for i, s in enumerate(model.states)},
                    units=MANEUVER_UNITS)


__all__ = [
    "SURFACE_INPUTS", "CONSTANT_INPUT", "ESTIMATED", "TABLE1_NAMES",
    "LINEAR_STATES", "NONLINEAR_STATES", "OUTPUTS", "TrimConstants", "trim_constants",
    "table1_reference", "linear_model", "linear_matrices", "linear_kinematics_model", "nonlinear_model",
    "maneuver_from_record", "model_maneuver", "MANEUVER_UNITS",
]
