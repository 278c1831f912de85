"""The HFB-320 Hansa Jet: nonlinear longitudinal model in stability axes.

The classic output-error test case (a real flight test record, an elevator
3-2-1-1 multistep followed by a pulse, 60 s at 0.1 s).  The equations and
constants are exactly those of the record's data sheet:

States x = (V, alpha, theta, q); inputs u = (delta_e, F_e) (elevator [rad],
thrust [N]); outputs y = (V, alpha, theta, q, qdot, a_x, a_z); the aerodynamics
are linear in 11 nondimensional derivatives::

    C_D = CD0 + CDV V/V0 + CDal alpha
    C_L = CL0 + CLV V/V0 + CLal alpha
    C_m = Cm0 + CmV V/V0 + Cmal alpha + Cmq q cbar/V0 + Cmde delta_e

    V'     = -(S/m) qbar C_D + F_e cos(alpha + sigma_T)/m + g sin(alpha - theta)
    alpha' = -(S/m) qbar C_L / V - F_e sin(alpha + sigma_T)/(m V) + q + g cos(alpha - theta)/V
    theta' = q
    q'     = (S cbar/I_y) qbar C_m + (l_T/I_y) F_e

    qdot = q',  a_x = (S/m) qbar C_X + F_e cos(sigma_T)/m,  a_z = (S/m) qbar C_Z - F_e sin(sigma_T)/m
    C_X = C_L sin(alpha) - C_D cos(alpha),  C_Z = -C_L cos(alpha) - C_D sin(alpha),  qbar = rho V^2/2

Use :func:`model` for the :class:`ped_jax.Model` and :func:`load_record` to read
the whitespace-separated record (20 columns, no header) into a
:class:`ped_jax.Maneuver` with the known initial state.  The record itself is
not part of ped_jax; pass its path (``PED_JAX_HFB320`` by convention).
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import jax.numpy as jnp

from .._data._io import load_ascii
from .._data._maneuver import Maneuver
from .._model._model import Model, Parameter

# -- constants of the data sheet (SI) ------------------------------------------------
G = 9.80665          # m/s^2
S_M = 4.0280e-3      # S/m, m^2/kg
SC_IY = 8.0027e-4    # S cbar / I_y, 1/(kg m)
LT_IY = -7.0153e-6   # l_T / I_y, 1/(kg m)
V0 = 104.67          # m/s, reference speed
MASS = 7472.0        # kg
SIGMA_T = 0.0524     # rad, thrust inclination
RHO = 0.792          # kg/m^3
CBAR = 1.215         # m

STATES = ("V", "alpha", "theta", "q")
INPUTS = ("delta_e", "F_e")
OUTPUTS = ("V", "alpha", "theta", "q", "qdot", "a_x", "a_z")
PARAMETERS = ("CD0", "CDV", "CDal", "CL0", "CLV", "CLal", "Cm0", "CmV", "Cmal", "Cmq", "Cmde")

#: The customary starting guess.
START = dict(zip(PARAMETERS, (
    0.00567516, 0.00772612, 0.674256, -0.318267, 0.260317, 5.37576,
    0.0498218, 0.0189182, -0.498586, -25.8439, -0.990687,
)))

#: The initial state (V, alpha, theta, q), taken as known.
INITIAL_STATE = {"V": 106.023, "alpha": 0.111685, "theta": 0.104887, "q": -0.00332659}

#: Channel -> 1-based column of ``hfb320_1_10.asc``.
COLUMNS = {"t": 1, "delta_e": 2, "F_e": 4, "V": 5, "alpha": 6, "theta": 7, "q": 8,
           "qdot": 9, "a_x": 10, "a_z": 11}

UNITS = {"t": "s", "delta_e": "rad", "F_e": "N", "V": "m/s", "alpha": "rad", "theta": "rad",
         "q": "rad/s", "qdot": "rad/s²", "a_x": "m/s²", "a_z": "m/s²"}

ENV = "PED_JAX_HFB320"


def _coefficients(x, u, p):
    V, alpha, theta, q = x[0], x[1], x[2], x[3]
    de = u[0]
    CD = p["CD0"] + p["CDV"] * V / V0 + p["CDal"] * alpha
    CL = p["CL0"] + p["CLV"] * V / V0 + p["CLal"] * alpha
    Cm = p["Cm0"] + p["CmV"] * V / V0 + p["Cmal"] * alpha + p["Cmq"] * q * CBAR / V0 + p["Cmde"] * de
    return CD, CL, Cm


def _qdot(x, u, p):
    V = x[0]
    _, _, Cm = _coefficients(x, u, p)
    qbar = 0.5 * RHO * V * V
    return SC_IY * qbar * Cm + LT_IY * u[1]


def state_fn(x, u, p):
    """(V', alpha', theta', q')."""
    V, alpha, theta, q = x[0], x[1], x[2], x[3]
    Fe = u[1]
    CD, CL, _ = _coefficients(x, u, p)
    qbar = 0.5 * RHO * V * V
    Vdot = -S_M * qbar * CD + Fe * jnp.cos(alpha + SIGMA_T) / MASS + G * jnp.sin(alpha - theta)
    alphadot = (-S_M * qbar * CL / V - Fe * jnp.sin(alpha + SIGMA_T) / (MASS * V) + q
                + G * jnp.cos(alpha - theta) / V)
    return jnp.stack([Vdot, alphadot, q, _qdot(x, u, p)])


def output_fn(x, u, p):
    """(V, alpha, theta, q, qdot, a_x, a_z)."""
    V, alpha = x[0], x[1]
    Fe = u[1]
    CD, CL, _ = _coefficients(x, u, p)
    qbar = 0.5 * RHO * V * V
    CX = CL * jnp.sin(alpha) - CD * jnp.cos(alpha)
    CZ = -CL * jnp.cos(alpha) - CD * jnp.sin(alpha)
    ax = S_M * qbar * CX + Fe * jnp.cos(SIGMA_T) / MASS
    az = S_M * qbar * CZ - Fe * jnp.sin(SIGMA_T) / MASS
    return jnp.stack([x[0], x[1], x[2], x[3], _qdot(x, u, p), ax, az])


def model(params: Mapping[str, float | Parameter] | None = None, name: str = "HFB-320 longitudinal") -> Model:
    """The HFB-320 model as a :class:`ped_jax.Model`, starting from :data:`START`.

    ``params`` overrides start values (or gives :class:`ped_jax.Parameter` specs)
    by name.
    """
    params = dict(params or {})
    unknown = sorted(set(params) - set(PARAMETERS))
    if unknown:
        raise ValueError(f"params: {unknown} are not HFB-320 parameters; they are {list(PARAMETERS)}")
    return Model(STATES, INPUTS, OUTPUTS, state_fn, output_fn, {**START, **params}, name=name)


def record_path(path: str | os.PathLike | None = None) -> str:
    """``path``, else ``$PED_JAX_HFB320``; ValueError if neither is given."""
    if path is None:
        path = os.environ.get(ENV)
    if not path:
        raise ValueError(f"HFB-320 record: give its path or set {ENV}")
    return os.fspath(path)


def load_record(path: str | os.PathLike | None = None, t_start: float | None = None,
                t_end: float | None = None, name: str = "hfb320_1_10") -> Maneuver:
    """The record as a :class:`ped_jax.Maneuver` with :data:`INITIAL_STATE` (known)."""
    return load_ascii(
        record_path(path), columns=COLUMNS, inputs=INPUTS, outputs=OUTPUTS, time="t",
        units=UNITS, t_start=t_start, t_end=t_end, name=name,
        initial_state=INITIAL_STATE if t_start is None else None,
    )
