"""A lateral-directional example: a business jet at cruise in a side gust.

The airframe is Roskam's business jet (*Airplane Flight Dynamics and Automatic
Flight Controls*, Part I, Appendix B, Airplane D, a Learjet-class aircraft) at
cruise: 40,000 ft, M = 0.7, V = 677 ft/s, W = 13,000 lb, S = 230 ft², b = 34 ft,
Ixx = 28,000, Izz = 47,000, Ixz = 1,300 slug ft², q̄ = 134.6 lb/ft²; stability axes,
α₀ = 0.  The coefficients (per rad; as transcribed from the book's table in course
material: the editions differ in the third digit) are CYβ −0.73, CYδr 0.14, Clβ −0.10,
Clp −0.45, Clr 0.14, Clδa 0.178, Clδr 0.021, Cnβ 0.124, Cnp −0.022, Cnr −0.20,
Cnδa −0.020, Cnδr −0.074; the dimensional derivatives are computed below (SI).  The
Dutch roll is lightly damped (ω = 1.65 rad/s, ζ = 0.03, no yaw damper), the roll
mode has 1/T = 0.51 1/s and the spiral is nearly neutral.

The gust is a side wind v_g = V β_g, β_g first-order Gauss-Markov (time constant
τ, rms σ).  β is the inertial sideslip v/V; the aerodynamic forces and moments act
on the air-relative sideslip β_a = β − β_g, with v_g the wind along the body y
axis (blowing from left to right, β_g > 0, lowers β_a).  The vane measures that
air-relative sideslip; p, r, φ and a_y are inertial.  Rotary gusts (span-wise
gradients) are neglected.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from .. import inputs
from .._data._maneuver import Maneuver, real_number
from .._model._model import LinearModel

G0 = 9.80665
_FT, _LB, _SLUG = 0.3048, 4.4482216, 14.593903
LATERAL_SPEED = 677 * _FT
"""True airspeed of the flight condition [m/s]."""
LATERAL_STATES = ("beta", "p", "r", "phi")
LATERAL_NOISE = {"beta": math.radians(0.1), "p": math.radians(0.1), "r": math.radians(0.05),
                 "phi": math.radians(0.05), "ay": 0.02}
"""Default sensor noise std [rad, rad/s, m/s²]: a vane, rate gyros, an attitude reference, an accelerometer."""


def _roskam_business_jet() -> dict[str, float]:
    """Dimensional derivatives from Roskam's coefficients (per radian) at cruise.

    Y terms are divided by V (β-equation, 1/s); L and N are the primed derivatives
    L' = (Izz L + Ixz N)/(Ixx Izz - Ixz²), N' = (Ixx N + Ixz L)/(…), which absorb Ixz.
    """
    m, qS, b = 13000 * _LB / G0, 134.6 * _LB / _FT ** 2 * 230 * _FT ** 2, 34 * _FT
    Ixx, Izz, Ixz = (v * _SLUG * _FT ** 2 for v in (28000, 47000, 1300))
    V, den, hat = LATERAL_SPEED, Ixx * Izz - Ixz ** 2, b / (2 * LATERAL_SPEED)

    def prime(cl, cn, k=1.0):
        L, N = qS * b * k * cl, qS * b * k * cn
        return (Izz * L + Ixz * N) / den, (Ixx * N + Ixz * L) / den

    d = {"Yv": qS * -0.73 / (m * V), "Ydr": qS * 0.14 / (m * V)}  # CYβ, CYδr; CYp = 0, CYr b/2V negligible
    d["Lb"], d["Nb"] = prime(-0.10, 0.124)
    d["Lp"], d["Np"] = prime(-0.45, -0.022, hat)
    d["Lr"], d["Nr"] = prime(0.14, -0.20, hat)
    d["Lda"], d["Nda"] = prime(0.178, -0.020)
    d["Ldr"], d["Ndr"] = prime(0.021, -0.074)
    order = ("Yv", "Ydr", "Lb", "Lp", "Lr", "Lda", "Ldr", "Nb", "Np", "Nr", "Nda", "Ndr")
    return {k: float(d[k]) for k in order}


LATERAL_TRUTH = _roskam_business_jet()
"""The true derivatives: Yv, Ydr = Yδr/V [1/s]; Lb, Nb, Lda, Ldr, Nda, Ndr [1/s²]; Lp, Lr, Np, Nr [1/s]."""


def _matrices(p, tau):
    """(F, G) of the airframe, with the gust state appended when tau is given."""
    g_V = G0 / LATERAL_SPEED
    F = [[p["Yv"], 0.0, -1.0, g_V],
         [p["Lb"], p["Lp"], p["Lr"], 0.0],
         [p["Nb"], p["Np"], p["Nr"], 0.0],
         [0.0, 1.0, 0.0, 0.0]]
    G = [[0.0, p["Ydr"]], [p["Lda"], p["Ldr"]], [p["Nda"], p["Ndr"]], [0.0, 0.0]]
    if tau is not None:  # β - β_g in the aerodynamic terms; β_g' = -β_g/τ (+ F w in the filter)
        F = [row + [-row[0] if i < 3 else 0.0] for i, row in enumerate(F)] + [[0.0] * 4 + [-1.0 / tau]]
        G = G + [[0.0, 0.0]]
    return F, G


def lateral_model(params: dict | None = None, *, ay: bool = False, gust: bool = False,
                  tau: float = 1.0) -> LinearModel:
    """The business jet's lateral-directional model x' = F x + G u, stability axes.

    β' = Yv β_a + Ydr δr − r + (g/V) φ;  p' = Lb β_a + Lp p + Lr r + Lda δa + Ldr δr;
    r' = Nb β_a + Np p + Nr r + Nda δa + Ndr δr;  φ' = p, with β_a the air-relative
    sideslip (β without a gust state).  Inputs ``da``, ``dr`` [rad]; outputs
    ``beta`` (the vane: β_a), ``p``, ``r``, ``phi`` and optionally ``ay`` =
    V (Yv β_a + Ydr δr) [m/s²].

    Arguments:
        params: parameter name -> start value, over :data:`LATERAL_TRUTH`.
        ay: also output the lateral acceleration.
        gust: append the gust state ``beta_g`` (β_a = β − β_g, β_g' = −β_g/τ):
            the shaping filter of a first-order gust, for the filter error method
            with process noise in ``beta_g`` only.
        tau: the gust's time constant [s] (with ``gust``; known, not estimated).

    Returns:
        A :class:`ped_jax.LinearModel` with the twelve derivatives as parameters.
    """
    tau_ = real_number("tau", tau) if gust else None
    if tau_ is not None and not tau_ > 0:
        raise ValueError(f"tau: the gust time constant must be > 0, got {tau}")
    states = LATERAL_STATES + (("beta_g",) if gust else ())
    outputs = LATERAL_STATES + (("ay",) if ay else ())
    V, n = LATERAL_SPEED, len(states)

    def H(p):
        rows = [[1.0 if j == i else 0.0 for j in range(n)] for i in range(4)]
        if gust:
            rows[0][4] = -1.0
        if ay:
            rows.append([V * p["Yv"], 0.0, 0.0, 0.0] + ([-V * p["Yv"]] if gust else []))
        return jnp.asarray([[jnp.asarray(v, dtype=jnp.float64) for v in row] for row in rows])

    def D(p):
        rows = [[0.0, 0.0]] * 4 + ([[0.0, V * p["Ydr"]]] if ay else [])
        return jnp.asarray([[jnp.asarray(v, dtype=jnp.float64) for v in row] for row in rows])

    def as_array(m):
        return jnp.asarray([[jnp.asarray(v, dtype=jnp.float64) for v in row] for row in m])

    return LinearModel(
        states=states, inputs=("da", "dr"), outputs=outputs,
        parameters={**LATERAL_TRUTH, **dict(params or {})},
        F=lambda p: as_array(_matrices(p, tau_)[0]), G=lambda p: as_array(_matrices(p, tau_)[1]),
        H=H, D=D if ay else None,
        name="business jet lateral" + (" + gust state" if gust else ""),
    )


def _discretise(A, B, Q, dt):
    """Exact discretisation: x_{k+1} = Φ x_k + Γ₀ u_k + Γ₁ u_{k+1} for u linear between samples
    (first-order hold), and the covariance Q_d of ∫ e^{A s} w ds for white w of intensity Q (Van Loan)."""
    n, m = B.shape
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n], M[:n, n:n + m], M[n:n + m, n + m:] = A, B, np.eye(m) / dt
    E = np.asarray(jsl.expm(jnp.asarray(M * dt)))
    Phi, G1, G2 = E[:n, :n], E[:n, n:n + m], E[:n, n + m:]
    W = np.asarray(jsl.expm(jnp.asarray(np.block([[-A, Q], [np.zeros((n, n)), A.T]]) * dt)))
    Qd = W[n:, n:].T @ W[:n, n:]
    return Phi, G1 - G2, G2, 0.5 * (Qd + Qd.T)


def lateral_gust_maneuver(seed: int = 0, rms_deg: float = 0.3, tau: float = 1.0, duration: float = 30.0,
                          dt: float = 0.02, noise: dict | None = None, *, aileron_deg: float = 1.0,
                          rudder_deg: float = 2.0, gust_state: bool = False, name: str | None = None) -> Maneuver:
    """The business jet flown through a side gust: an aileron 3-2-1-1, then a rudder doublet.

    The aileron 3-2-1-1 (1 s steps) starts at 1 s, the rudder doublet (2 s steps,
    about half the Dutch roll period) at 12 s.  The gust β_g is first-order
    Gauss-Markov, β_g' = −β_g/τ + √(2σ²/τ) w with w unit white noise, so β_g has
    the rms σ once settled; it enters the aerodynamics as :func:`lateral_model`
    says (β − β_g).  The airframe and the gust are discretised exactly (matrix
    exponential; Van Loan for the noise), the inputs linear between samples.  The
    aircraft starts trimmed in still air (every state 0, β_g(0) = 0).  The outputs
    are the vane (air-relative β), p, r, φ and a_y, with white sensor noise.

    Arguments:
        seed: the seed of the gust and the sensor noise.
        rms_deg: the gust's rms σ [deg of sideslip]; 0 is still air.
        tau: the gust's time constant [s].
        duration: the record's length [s].
        dt: the sample time [s].
        noise: channel -> sensor noise std over :data:`LATERAL_NOISE` (rad, rad/s, m/s²).
        aileron_deg, rudder_deg: the input amplitudes [deg].
        gust_state: also give the gust state's initial value (``beta_g`` = 0), which
            :func:`lateral_model` with ``gust=True`` needs (a model without it
            refuses the unknown state).
        name: the maneuver's name (default ``"side gust <seed>"``).

    Returns:
        A :class:`ped_jax.Maneuver` with inputs ``da``, ``dr`` [rad] and outputs
        ``beta``, ``p``, ``r``, ``phi`` [rad, rad/s], ``ay`` [m/s²].
    """
    sigma = math.radians(real_number("rms_deg", rms_deg))
    tau, duration, dt = (real_number(f, v) for f, v in (("tau", tau), ("duration", duration), ("dt", dt)))
    for field, v in (("tau", tau), ("duration", duration), ("dt", dt)):
        if not v > 0:
            raise ValueError(f"{field}: must be > 0, got {v}")
    if sigma < 0:
        raise ValueError(f"rms_deg: must be >= 0, got {rms_deg}")
    if duration < 16.0:
        raise ValueError(f"duration: must be >= 16 s, got {duration:g} s: the record holds the aileron 3-2-1-1 "
                         "(1 to 8 s) and the rudder doublet (12 to 16 s)")
    std = {**LATERAL_NOISE, **dict(noise or {})}
    t, da = inputs.multistep_3211(math.radians(aileron_deg), 1.0, dt=dt, t_start=1.0, duration=duration)
    dr = inputs.doublet(math.radians(rudder_deg), 2.0, t=t, t_start=12.0)[1]
    U = np.stack([da, dr], axis=1)
    A, B = (np.asarray(M) for M in _matrices(LATERAL_TRUTH, tau))
    Q = np.zeros((5, 5))
    Q[4, 4] = 2.0 * sigma ** 2 / tau
    Phi, G0_, G1_, Qd = _discretise(A, B, Q, dt)
    w, V = np.linalg.eigh(Qd)  # Q_d is nearly singular (one noise source): a square root, not Cholesky
    L = V * np.sqrt(np.maximum(w, 0.0))
    rng = np.random.default_rng(seed)
    n = t.size
    X = np.zeros((n, 5))
    for k in range(n - 1):
        X[k + 1] = Phi @ X[k] + G0_ @ U[k] + G1_ @ U[k + 1] + L @ rng.standard_normal(5)
    beta_a = X[:, 0] - X[:, 4]
    p_ = LATERAL_TRUTH
    clean = {"beta": beta_a, "p": X[:, 1], "r": X[:, 2], "phi": X[:, 3],
             "ay": LATERAL_SPEED * (p_["Yv"] * beta_a + p_["Ydr"] * dr)}
    out = {k: v + std[k] * rng.standard_normal(n) for k, v in clean.items()}
    x0 = {s: 0.0 for s in LATERAL_STATES + (("beta_g",) if gust_state else ())}
    units = {"da": "rad", "dr": "rad", "beta": "rad", "p": "rad/s", "r": "rad/s", "phi": "rad", "ay": "m/s^2"}
    return Maneuver(t, {"da": da, "dr": dr}, out, name=f"side gust {seed}" if name is None else name,
                    initial_state=x0, units=units)
