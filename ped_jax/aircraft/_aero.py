"""Tabulated nonlinear aerodynamic data set of a representative, highly unstable canard delta.

Everything is tabulated on breakpoints and linearly / bilinearly interpolated with ``jnp``:
basic coefficients and rate/lateral derivatives over (alpha, Mach), control increments over
(alpha, deflection) per surface times a Mach-factor table, on alpha -10..40 deg (1 deg),
Mach 0.2..1.8 and deflection -30..30 deg (2 deg). The data set is differentiable almost
everywhere (piecewise linear, like a real wind-tunnel data set). Angles in rad, coefficients nondimensional, body axes:

* ``CT`` tangential (axial) force along body x, positive forward (= CX);
* ``CN`` normal force, positive up (= -CZ); ``CY`` side force, positive right;
* ``Cl``, ``Cm``, ``Cn`` rolling / pitching / yawing moment about the CG, reference
  lengths ``b`` (Cl, Cn) and ``cbar`` (Cm).

Rate terms: ``q_hat = q cbar/(2V)``, ``alphadot_hat = alphadot cbar/(2V)``,
``qdot_hat = qdot (cbar/(2V))**2``, ``p_hat = p b/(2V)``, ``r_hat = r b/(2V)``.

Surfaces (rad, positive trailing edge down; rudder positive trailing edge left; the leading
edge ``eps`` positive nose down): ``eta_can`` canard (all moving foreplane), ``eta1``..``eta4``
trailing-edge flaperons (1 left outboard, 2 left inboard, 3 right inboard, 4 right
outboard), ``eps`` leading-edge flap (symmetric), ``zeta`` rudder.

Where the numbers come from (public textbook methods, scaled to the EF2000-class
geometry of ``_airframe``; no manufacturer data):

* Basic normal force: Polhamus leading-edge suction analogy, CN = Kp sin(a)cos(a) + Kv sin^2(a),
  with Kp from the Helmbold/DATCOM low-aspect-ratio lift slope (A = 2.4, half-chord sweep
  35 deg) x 1.15 for canard and body, Kv ~ 1.8 reduced for rounded/flapped leading edges;
  lift-curve break by vortex breakdown (smooth fade 20-38 deg) and potential-lift loss above
  18 deg.
* Axial force: CD0(M) with transonic drag rise, plus partial leading-edge suction
  (efficiency 0.65 falling with alpha).
* Pitching moment: Cm0 + sigma(alpha, M) CN, with an unstable static margin sigma of 20 %
  cbar subsonic at zero alpha, growing with alpha (Cm_alpha/CN_alpha = 23 % at the trim
  point; unstable canard deltas are quoted at 15-25 %), falling transonic and stable
  supersonic; nose-down break above 16 deg. sigma_sub was tuned for an open-loop time to
  double of 0.20 s at the default flight point.
* Canard: foreplane 2.4 m^2 (S_c/S = 0.048), lift slope 3.4 /rad with wing upwash 1.15 and
  interference 0.85, stalling above 18 deg local incidence, arm 1.2 cbar ahead of the CG.
* Flaperons: 0.20-0.24 /rad normal force each, arms 0.40/0.52 cbar aft of the CG,
  effectiveness falling with alpha and with deflection (tanh saturation), spanwise arms
  1.9 m / 3.8 m for the roll terms.
* Damping and lateral derivatives: typical fighter values (e.g. Stevens & Lewis F-16 data,
  Nelson, "Flight Stability and Automatic Control") with delta-wing alpha trends.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

SURFACES = ("eta_can", "eta1", "eta2", "eta3", "eta4", "eps", "zeta")
"""Order of the surface deflection vector."""
COEFFS = ("CT", "CY", "CN", "Cl", "Cm", "Cn")
"""Order of the coefficient vector returned by :func:`aero_coefficients`."""
DERIV_TABLES = (
    "CN_q", "Cm_q", "CN_alphadot", "Cm_alphadot", "CN_qdot", "Cm_qdot",
    "CY_beta", "Cl_beta", "Cn_beta", "CY_p", "CY_r", "Cl_p", "Cl_r", "Cn_p", "Cn_r",
)
_D = {n: i for i, n in enumerate(DERIV_TABLES)}

ALPHA_BP_DEG = np.arange(-10.0, 41.0, 1.0)
MACH_BP = np.array([0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0, 1.1, 1.2, 1.4, 1.6, 1.8])
DEFL_BP_DEG = np.arange(-30.0, 31.0, 2.0)


class AeroDesign(eqx.Module):
    """The few numbers that shape the synthetic data set (see module docstring)."""

    sigma_sub: float = 0.205  # subsonic unstable static margin, fraction of cbar
    sigma_alpha: float = 0.25  # growth of the margin with sin(alpha)
    cm0: float = -0.03  # zero-lift pitching moment
    cn0: float = 0.01  # zero-alpha normal force (camber)
    kv: float = 1.8  # vortex-lift constant (Polhamus)
    cnq: float = 1.6
    cmq: float = -1.3
    cn_alphadot: float = 0.7
    cm_alphadot: float = -0.6
    cn_qdot: float = 0.1
    cm_qdot: float = -0.2


class AeroData(eqx.Module):
    """The tables (jnp arrays) of the data set. Build with :func:`build_aero_data`."""

    alpha_bp: jnp.ndarray  # (na,) rad
    mach_bp: jnp.ndarray  # (nm,)
    defl_bp: jnp.ndarray  # (nd,) rad
    basic: jnp.ndarray  # (3, na, nm): CT, CN, Cm at zero rates and deflections
    derivs: jnp.ndarray  # (len(DERIV_TABLES), na, nm)
    controls: jnp.ndarray  # (n_surf, na, nd, 6): coefficient increments, order COEFFS
    control_mach: jnp.ndarray  # (n_surf, nm): Mach factor of each surface


# ---------------------------------------------------------------- table generation (numpy)

def _ss(x, x0, x1):
    """Smoothstep 0 -> 1 between x0 and x1."""
    t = np.clip((x - x0) / (x1 - x0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _kp(mach):
    """Potential normal-force slope [1/rad]: Helmbold/DATCOM, A = 2.4, sweep 35 deg, x1.15."""
    aspect, tan2 = 2.4, np.tan(np.deg2rad(35.0)) ** 2
    beta2 = np.maximum(np.abs(1.0 - mach**2), 0.09)
    cla = 2 * np.pi * aspect / (2 + np.sqrt(4 + aspect**2 * beta2 * (1 + tan2 / beta2)))
    return 1.15 * cla


def _sigma0(mach, sigma_sub):
    """Static instability margin vs Mach: falls transonic, stable supersonic."""
    sub = sigma_sub * (1.0 - 0.6 * mach**4)
    sup = sigma_sub * np.maximum(0.4 - 2.4 * (mach - 1.0), -0.5)
    return np.where(mach <= 1.0, sub, sup)


def _cd0(mach):
    return 0.018 + 0.025 * _ss(mach, 0.8, 1.05) - 0.006 * _ss(mach, 1.2, 1.8)


def _basic_tables(a, m, d: AeroDesign):
    """CT, CN, Cm on the (alpha, Mach) grid; a, m broadcast arrays."""
    kp = _kp(m)
    kv = d.kv * (1.0 - 0.25 * m**2)
    aa = np.abs(a)
    g_pot = 1.0 - 0.35 * _ss(aa, np.deg2rad(18), np.deg2rad(36))  # potential lift loss
    f_vb = 1.0 - 0.8 * _ss(aa, np.deg2rad(20), np.deg2rad(38))  # vortex breakdown
    cn_lift = kp * np.sin(a) * np.cos(a) * g_pot + kv * np.sin(a) * np.abs(np.sin(a)) * f_vb
    cn = d.cn0 + cn_lift
    suction = 0.65 * np.exp(-((a / np.deg2rad(14.0)) ** 2))
    ct = -_cd0(m) + suction * kp * np.sin(a) ** 2
    sigma = _sigma0(m, d.sigma_sub) + d.sigma_alpha * np.sin(a)
    cm = d.cm0 + sigma * cn_lift - 0.18 * _ss(a, np.deg2rad(16), np.deg2rad(34))
    return np.stack([ct, cn, cm])


def _deriv_tables(a, m, d: AeroDesign):
    mf = _kp(m) / _kp(0.2)
    hi = _ss(a, np.deg2rad(15), np.deg2rad(35))
    one = np.ones_like(a * m)
    t = {
        "CN_q": d.cnq * (1 - 0.5 * hi) * mf,
        "Cm_q": d.cmq * (1 - 0.5 * hi) * mf,
        "CN_alphadot": d.cn_alphadot * (1 - 0.5 * hi) * mf,
        "Cm_alphadot": d.cm_alphadot * (1 - 0.5 * hi) * mf,
        "CN_qdot": d.cn_qdot * one,
        "Cm_qdot": d.cm_qdot * one,
        "CY_beta": -0.85 * (1 - 0.3 * hi) * one,
        "Cl_beta": (-0.04 - 0.45 * np.sin(a)) * one,
        "Cn_beta": (0.11 - 0.30 * _ss(a, np.deg2rad(10), np.deg2rad(32))) * one,
        "CY_p": 0.0 * one,
        "CY_r": 0.25 * one,
        "Cl_p": -0.28 * (1 - 0.5 * hi) * one,
        "Cl_r": (0.06 + 0.8 * np.sin(a)) * one,
        "Cn_p": (-0.01 - 0.25 * np.sin(a)) * one,
        "Cn_r": -0.32 * (1 - 0.4 * hi) * one,
    }
    return np.stack([t[n] for n in DERIV_TABLES])


def _control_tables(a, dl):
    """Increments (n_surf, na, nd, 6) on the (alpha, deflection) grid, order COEFFS."""
    z = np.zeros_like(a * dl)
    out = []
    # canard: local incidence 1.15 alpha + delta, stalls above 18 deg
    def cn_can(x):
        return 3.4 * np.sin(x) * np.cos(x) * (1 - 0.6 * _ss(np.abs(x), np.deg2rad(18), np.deg2rad(35)))
    k_c = 0.048 * 0.85
    dcn = k_c * (cn_can(1.15 * a + dl) - cn_can(1.15 * a))
    dct = -k_c * cn_can(1.15 * a + dl) * np.sin(dl)
    out.append(np.stack([dct, z, dcn, z, 1.2 * dcn, z], axis=-1))
    # flaperons 1..4: (normal-force slope, chordwise arm aft of CG / cbar, spanwise y / b)
    eff_a = 1 - 0.45 * _ss(np.abs(a), np.deg2rad(12), np.deg2rad(32))
    eta_eff = 0.4 * np.tanh(dl / 0.4)
    for k_n, arm, y in ((0.20, 0.52, -3.8), (0.24, 0.40, -1.9), (0.24, 0.40, 1.9), (0.20, 0.52, 3.8)):
        dcn = k_n * eff_a * eta_eff
        dct = -dcn * np.sin(eta_eff) - 0.02 * eta_eff**2
        dcl = -(y / 10.95) * dcn
        dcn_yaw = -(y / 10.95) * dct - 0.1 * dcl  # drag asymmetry + adverse yaw
        out.append(np.stack([dct, z, dcn, dcl, -arm * dcn, dcn_yaw], axis=-1))
    # leading-edge flap: costs lift at low alpha, helps at high alpha, recovers suction
    dcn = (-0.12 + 0.35 * _ss(a, np.deg2rad(8), np.deg2rad(24))) * np.sin(dl)
    dct = 1.2 * np.sin(dl) * np.sin(a) ** 2 * (1 - _ss(a, np.deg2rad(20), np.deg2rad(35))) - 0.03 * np.sin(dl) ** 2
    out.append(np.stack([dct, z, dcn, z, 0.3 * dcn, z], axis=-1))
    # rudder, shielded at high alpha (its drag is neglected: keeps the lateral and
    # longitudinal linearisations decoupled at zero deflection, a table breakpoint)
    eff_r = 1 - 0.6 * _ss(a, np.deg2rad(15), np.deg2rad(35))
    s = np.sin(dl) * eff_r
    out.append(np.stack([z, 0.10 * s, z, 0.012 * s, z, -0.065 * s], axis=-1))
    return np.stack(out)


def build_aero_data(design: AeroDesign = AeroDesign()) -> AeroData:
    """Tabulate the data set on its breakpoints (alpha -10..40 deg by 1 deg, Mach 0.2..1.8,
    deflection -30..30 deg by 2 deg)."""
    a_bp = np.deg2rad(ALPHA_BP_DEG)
    d_bp = np.deg2rad(DEFL_BP_DEG)
    a2, m2 = a_bp[:, None], MACH_BP[None, :]
    ad, dd = a_bp[:, None], d_bp[None, :]
    mf = _kp(MACH_BP) / _kp(0.2)
    control_mach = np.stack([mf, mf, mf, mf, mf, np.ones_like(mf), mf])
    return AeroData(
        alpha_bp=jnp.asarray(a_bp),
        mach_bp=jnp.asarray(MACH_BP),
        defl_bp=jnp.asarray(d_bp),
        basic=jnp.asarray(_basic_tables(a2, m2, design)),
        derivs=jnp.asarray(_deriv_tables(a2, m2, design)),
        controls=jnp.asarray(_control_tables(ad, dd)),
        control_mach=jnp.asarray(control_mach),
    )


_DEFAULT: list = []


def default_aero_data() -> AeroData:
    """The package's data set (built once, cached)."""
    if not _DEFAULT:
        _DEFAULT.append(build_aero_data())
    return _DEFAULT[0]


# ---------------------------------------------------------------- interpolation (jnp)

def _locate(bp, x):
    """Segment index and fraction of x on breakpoints bp (flat outside the range)."""
    x = jnp.asarray(x)
    inner = bp[1:-1].reshape((1,) * x.ndim + (-1,))
    i = jnp.sum(x[..., None] >= inner, axis=-1)  # compare-count: no loop, any grid
    t = jnp.clip((x - bp[i]) / (bp[i + 1] - bp[i]), 0.0, 1.0)
    return i, t


def _bilinear(table, i, ti, j, tj):
    """Interpolate table[..., i:i+2, j:j+2] (last two axes are the grid)."""
    v00, v10 = table[..., i, j], table[..., i + 1, j]
    v01, v11 = table[..., i, j + 1], table[..., i + 1, j + 1]
    return (1 - ti) * (1 - tj) * v00 + ti * (1 - tj) * v10 + (1 - ti) * tj * v01 + ti * tj * v11


def rate_terms(data: AeroData, alpha, mach):
    """Tabulated damping / lateral derivatives at (alpha, Mach), dict name -> value."""
    ia, ta = _locate(data.alpha_bp, alpha)
    im, tm = _locate(data.mach_bp, mach)
    v = _bilinear(data.derivs, ia, ta, im, tm)
    return {n: v[k] for n, k in _D.items()}


def aero_coefficients(data: AeroData, alpha, beta, mach, p_hat, q_hat, r_hat,
                      alphadot_hat, qdot_hat, surfaces):
    """Aerodynamic coefficients ``[CT, CY, CN, Cl, Cm, Cn]`` (order :data:`COEFFS`).

    Args: angles in rad, normalised rates (see module docstring), ``surfaces`` (7,) rad in
    the order :data:`SURFACES`. Affine in ``alphadot_hat`` and ``qdot_hat``.
    """
    ia, ta = _locate(data.alpha_bp, alpha)
    im, tm = _locate(data.mach_bp, mach)
    ct, cn, cm = _bilinear(data.basic, ia, ta, im, tm)
    d = _bilinear(data.derivs, ia, ta, im, tm)
    sb = jnp.sin(beta)
    cn = cn + d[_D["CN_q"]] * q_hat + d[_D["CN_alphadot"]] * alphadot_hat + d[_D["CN_qdot"]] * qdot_hat
    cm = cm + d[_D["Cm_q"]] * q_hat + d[_D["Cm_alphadot"]] * alphadot_hat + d[_D["Cm_qdot"]] * qdot_hat
    cy = d[_D["CY_beta"]] * sb + d[_D["CY_p"]] * p_hat + d[_D["CY_r"]] * r_hat
    cl = d[_D["Cl_beta"]] * sb + d[_D["Cl_p"]] * p_hat + d[_D["Cl_r"]] * r_hat
    cnn = d[_D["Cn_beta"]] * sb + d[_D["Cn_p"]] * p_hat + d[_D["Cn_r"]] * r_hat
    # control increments: alpha-deflection tables times a Mach factor, summed over surfaces
    idx, td = _locate(data.defl_bp, surfaces)
    ns = surfaces.shape[0]
    s = jnp.arange(ns)
    c = data.controls
    v0 = (1 - ta) * c[s, ia, idx] + ta * c[s, ia + 1, idx]
    v1 = (1 - ta) * c[s, ia, idx + 1] + ta * c[s, ia + 1, idx + 1]
    inc = (1 - td)[:, None] * v0 + td[:, None] * v1  # (ns, 6)
    j, tj = im, tm
    mfac = (1 - tj) * data.control_mach[:, j] + tj * data.control_mach[:, j + 1]
    dc = jnp.sum(mfac[:, None] * inc, axis=0)
    return jnp.stack([ct, cy, cn, cl, cm, cnn]) + dc


__all__ = [
    "SURFACES", "COEFFS", "DERIV_TABLES", "AeroDesign", "AeroData", "build_aero_data",
    "default_aero_data", "aero_coefficients", "rate_terms",
]
