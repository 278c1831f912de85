"""Truth simulator: nonlinear 6-DoF closed-loop simulation of an unstable canard-delta fighter.

A representative EF2000-class canard delta (public figures, scaled; see ``_airframe``)
with a tabulated nonlinear aero data set (``_aero``), an alpha/q-feedback flight control
system with first-order rate- and position-limited actuators (``_fcs``), trim at
5000 m / Mach 0.55 (``_trim``), a 3211 on the pitch stick recorded as 236 samples at
0.0125 s with seeded white noise (``_maneuver``), and the reference derivatives of the
data set linearised at trim (``_reference``).

Entry points::

    rec = simulate_3211(seed=0, noise=True)      # FlightRecord
    ref = reference_derivatives(rec)             # {"CN_alpha": ..., "Cm_eta_can": ...}
    c0 = trim_coefficients(rec)                  # {"CT0", "CN0", "Cm0"}
    time_to_double(rec.trim)                     # open loop, ~0.20 s
    lin = linear_model(rec); nl = nonlinear_model(rec)   # the estimation models (Table 1)
    linear_fit(rec, ESTIMATED)                   # the data set's linear fit along the record

All quantities are SI with angles in rad; float64 (enabled by importing ``ped_jax``).
"""

from ._aero import (
    COEFFS,
    DERIV_TABLES,
    SURFACES,
    AeroData,
    AeroDesign,
    aero_coefficients,
    build_aero_data,
    default_aero_data,
    rate_terms,
)
from ._airframe import Airframe, FlightPoint
from ._atmosphere import isa
from ._eom import RIGID_STATES, rigid_body_rhs
from ._estimation_models import (
    CONSTANT_INPUT,
    ESTIMATED,
    SURFACE_INPUTS,
    TABLE1_NAMES,
    TrimConstants,
    linear_kinematics_model,
    nonlinear_model,
    table1_reference,
    trim_constants,
)
from ._fcs import (
    FCS,
    N_STATES,
    STATE_NAMES,
    Actuators,
    Aircraft,
    closed_loop_rhs,
    controller_rates,
    surface_commands,
)
from ._linear_model import linear_matrices, linear_model
from ._maneuver import (
    CHANNEL_UNITS,
    CHANNELS,
    Channels,
    FlightConstants,
    FlightRecord,
    Maneuver3211,
    NoiseLevels,
    simulate_3211,
)
from ._model_data import maneuver_from_record, model_maneuver
from ._reference import (
    REFERENCE_INPUTS,
    REFERENCE_NAMES,
    linear_fit,
    linearisation_point,
    linearised_coefficients,
    longitudinal_aero,
    reference_derivatives,
    reference_jacobian,
    reference_point,
    trim_coefficients,
)
from ._trim import (
    LONG_STATES,
    TrimPoint,
    closed_loop_eigenvalues,
    closed_loop_jacobian,
    default_aircraft,
    open_loop_eigenvalues,
    open_loop_jacobian,
    time_to_double,
    trim,
)

__all__ = [
    "COEFFS", "DERIV_TABLES", "SURFACES", "AeroData", "AeroDesign", "aero_coefficients",
    "build_aero_data", "default_aero_data", "rate_terms", "Airframe", "FlightPoint", "isa",
    "RIGID_STATES", "rigid_body_rhs", "FCS", "N_STATES", "STATE_NAMES", "Actuators", "Aircraft",
    "closed_loop_rhs", "controller_rates", "surface_commands", "CHANNEL_UNITS", "CHANNELS",
    "Channels", "FlightConstants", "FlightRecord", "Maneuver3211", "NoiseLevels", "simulate_3211",
    "REFERENCE_INPUTS", "REFERENCE_NAMES", "linear_fit", "linearisation_point",
    "linearised_coefficients", "longitudinal_aero",
    "reference_derivatives", "reference_jacobian", "reference_point", "trim_coefficients",
    "LONG_STATES", "TrimPoint", "closed_loop_eigenvalues", "closed_loop_jacobian",
    "default_aircraft", "open_loop_eigenvalues", "open_loop_jacobian", "time_to_double", "trim",
    "CONSTANT_INPUT", "ESTIMATED", "SURFACE_INPUTS", "TABLE1_NAMES", "TrimConstants",
    "linear_kinematics_model", "linear_matrices", "linear_model", "maneuver_from_record", "model_maneuver", "nonlinear_model",
    "table1_reference", "trim_constants",
]
