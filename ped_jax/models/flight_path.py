"""Flight path reconstruction (longitudinal): are the measured signals compatible?

Before estimating aerodynamic derivatives, check the data's kinematic
consistency: integrate the measured specific forces and pitch rate through the
rigid-body kinematics and compare the result with the measured airspeed, angle
of attack and pitch attitude, estimating the sensors' biases and scale factors.
Large biases, or residuals far from white, say the record needs correcting.

States x = (u, w, theta) (body-axis velocities [m/s], pitch attitude [rad]);
inputs (a_x, a_z, q) (measured specific forces [m/s^2], body z down, and pitch
rate [rad/s]); outputs (V, alpha, theta)::

    u'     = (a_x - b_ax) - (q - b_q) w - g sin(theta)
    w'     = (a_z - b_az) + (q - b_q) u + g cos(theta)
    theta' = q - b_q

    V = K_V sqrt(u^2 + w^2),  alpha = K_alpha atan2(w, u) + b_alpha,  theta = theta

(wings level, no wind).  :func:`model` gives the :class:`ped_jax.Model`;
:func:`maneuver` builds its maneuver from a record with channels V, alpha,
theta, q, a_x, a_z (an HFB-320 record, for one), with the initial state from the
first samples.  Estimate the initial state with it: ``initial_states=["u", "w",
"theta"]``.  K_V and the initial u are told apart only where the speed varies;
in a short maneuver at nearly constant speed hold one of them fixed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import jax.numpy as jnp

from .._data._maneuver import Maneuver
from .._model._model import Model, Parameter

G = 9.80665
STATES = ("u", "w", "theta")
INPUTS = ("a_x", "a_z", "q")
OUTPUTS = ("V", "alpha", "theta")
PARAMETERS = ("b_ax", "b_az", "b_q", "K_V", "K_alpha", "b_alpha")
#: No bias, unit scale factors.
START = {"b_ax": 0.0, "b_az": 0.0, "b_q": 0.0, "K_V": 1.0, "K_alpha": 1.0, "b_alpha": 0.0}


def state_fn(x, u, p):
    uu, w, theta = x
    ax, az, q = u[0] - p["b_ax"], u[1] - p["b_az"], u[2] - p["b_q"]
    return jnp.stack([ax - q * w - G * jnp.sin(theta), az + q * uu + G * jnp.cos(theta), q])


def output_fn(x, u, p):
    uu, w, theta = x
    return jnp.stack([p["K_V"] * jnp.sqrt(uu * uu + w * w), p["K_alpha"] * jnp.arctan2(w, uu) + p["b_alpha"],
                      theta])


def model(params: Mapping[str, float | Parameter] | None = None,
          name: str = "flight path reconstruction (longitudinal)") -> Model:
    """The kinematic model with the sensor biases and scale factors as parameters."""
    unknown = sorted(set(params or {}) - set(PARAMETERS))
    if unknown:
        raise ValueError(f"params: {unknown} are not flight-path parameters; they are {list(PARAMETERS)}")
    return Model(STATES, INPUTS, OUTPUTS, state_fn, output_fn, {**START, **dict(params or {})},
                 measured_states={"theta": "theta"}, name=name, key="ped_jax.models.flight_path/1")


def maneuver(record: Maneuver, name: str | None = None) -> Maneuver:
    """The flight-path maneuver of a record with channels V, alpha, theta, q, a_x, a_z."""
    if not isinstance(record, Maneuver):
        raise TypeError(f"record: expected a ped_jax.Maneuver, got {type(record).__name__}")
    missing = [c for c in ("V", "alpha", "theta", "q", "a_x", "a_z") if c not in record.channels]
    if missing:
        raise ValueError(f"record: maneuver {record.name!r} has no channel(s) {missing}")
    V, alpha = float(record["V"][0]), float(record["alpha"][0])
    x0 = {"u": V * math.cos(alpha), "w": V * math.sin(alpha), "theta": float(record["theta"][0])}
    return Maneuver(record.time, {c: record[c] for c in INPUTS}, {c: record[c] for c in OUTPUTS},
                    name=name or record.name, initial_state=x0,
                    units={"a_x": "m/s^2", "a_z": "m/s^2", "q": "rad/s", "V": "m/s", "alpha": "rad",
                           "theta": "rad"})
