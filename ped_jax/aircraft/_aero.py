"""Tabulated nonlinear aerodynamic data set of a representative, highly unstable canard delta.

The data set is a set of tables on breakpoints, as a wind-tunnel data set is: the basic
coefficients and the rate / lateral derivatives over (alpha, Mach), the control increments
over (alpha, deflection) per surface times a Mach-factor table, on alpha -10..40 deg (1 deg),
Mach 0.2..1.8 and deflection -30..30 deg (2 deg). Between breakpoints it is interpolated by
C2 cubic splines (natural end conditions; tensor products of them in two dimensions), so
that the coefficients and their derivatives are smooth: the derivatives at a flight point are
those of the tabulated curves, not the slopes of the table segment the point happens to lie
in. Angles in rad, coefficients nondimensional, body axes:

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
geometry of ``_airframe``; no manufacturer data). The shape follows what such data sets
show: straight lift and moment curves at small incidence and small deflections, and the
nonlinearities where the flow changes, at high alpha and large deflections.

* Attached-flow normal force: the Helmbold/DATCOM low-aspect-ratio lift slope (A = 2.4,
  half-chord sweep 35 deg) x 1.15 for canard and body, ``Kp sin(a) cos(a)``, with a
  potential-lift loss above 14 deg. The leading-edge flap, scheduled on alpha, keeps the
  flow attached at small alpha; the leading-edge vortex (Polhamus' ``Kv sin^2(a)``, Kv ~ 1.8
  reduced for the rounded, flapped leading edge) builds up from 9 deg and breaks down
  from 24 deg.
* Axial force: CD0(M) with transonic drag rise, plus partial leading-edge suction
  (efficiency 0.65 falling with alpha): the drag polar, quadratic in alpha.
* Pitching moment: Cm0 + sigma(alpha, M) CN, with an unstable static margin sigma of about
  18 % cbar subsonic (Cm_alpha/CN_alpha; unstable canard deltas are quoted at 15-25 %),
  growing as the vortex lift develops, falling transonic and stable supersonic; nose-down
  break above 16 deg. ``sigma_sub`` sets an open-loop time to double of 0.20 s at the
  default flight point.
* Canard: foreplane 2.4 m^2 (S_c/S = 0.048), lift slope 3.4 /rad with wing upwash 1.15 and
  interference 0.85, linear up to 15 deg local incidence, stalling beyond, arm 1.2 cbar
  ahead of the CG.
* Flaperons: 0.20-0.24 /rad normal force each, arms 0.40/0.52 cbar aft of the CG,
  effectiveness falling with alpha above 12 deg and saturating above 12 deg deflection;
  drag quadratic in the deflection; spanwise arms 1.9 m / 3.8 m for the roll terms.
* Damping and lateral derivatives: typical fighter values (e.g. Stevens & Lewis F-16 data,
  Nelson, "Flight Stability and Automatic Control") with delta-wing alpha trends above
  15 deg.
"""

from __future__ import annotations

import equinox as eqx
import jax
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
_R = np.pi / 180.0


class AeroDesign(eqx.Module):
    """The few numbers that shape the synthetic data set (see module docstring)."""

    sigma_sub: float = 0.2603  # subsonic unstable static margin at small alpha, fraction of cbar
    sigma_vortex: float = 0.06  # growth of the margin with the vortex lift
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
    """The tables of the data set and the spline slopes that interpolate them.

    Build with :func:`build_aero_data`. A two-dimensional table is stored as ``(4, ..., n1, n2)``:
    its values, their spline slopes along the first and the second grid axis, and the cross
    slopes (the tensor-product cubic spline in Hermite form).
    """

    alpha_bp: jnp.ndarray  # (na,) rad
    mach_bp: jnp.ndarray  # (nm,)
    defl_bp: jnp.ndarray  # (nd,) rad
    basic: jnp.ndarray  # (4, 3, na, nm): CT, CN, Cm at zero rates and deflections
    derivs: jnp.ndarray  # (4, len(DERIV_TABLES), na, nm)
    controls: jnp.ndarray  # (4, n_surf, 6, na, nd): coefficient increments, order COEFFS
    control_mach: jnp.ndarray  # (2, n_surf, nm): Mach factor of each surface and its slopes


# ---------------------------------------------------------------- table generation (numpy)

def _ss(x, x0, x1):
    """Smootherstep 0 -> 1 between x0 and x1 (C2: no curvature at either end)."""
    t = np.clip((x - x0) / (x1 - x0), 0.0, 1.0)
    return t * t * t * (10.0 + t * (6.0 * t - 15.0))


def _sat(x, x0, width):
    """x up to |x| = x0, then a smooth (C2) roll-off towards x0 + width."""
    ax = np.abs(x)
    over = np.maximum(ax - x0, 0.0)
    return np.sign(x) * np.where(ax <= x0, ax, x0 + width * np.tanh(over / width))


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
    aa = np.abs(a)
    g_pot = 1.0 - 0.35 * _ss(aa, 14 * _R, 34 * _R)  # potential lift loss
    vortex = _ss(aa, 9 * _R, 22 * _R) * (1.0 - 0.8 * _ss(aa, 24 * _R, 38 * _R))  # build-up, breakdown
    kv = d.kv * (1.0 - 0.25 * m**2)
    # attached flow: straight at small alpha, Polhamus' potential term sin(a) cos(a) at large alpha
    pot = a + (np.sin(a) * np.cos(a) - a) * _ss(aa, 8 * _R, 20 * _R)
    cn_lift = kp * pot * g_pot + kv * np.sin(a) * np.abs(np.sin(a)) * vortex
    cn = d.cn0 + cn_lift
    suction = 0.65 * np.exp(-((a / np.deg2rad(14.0)) ** 2))
    ct = -_cd0(m) + suction * kp * np.sin(a) ** 2
    sigma = _sigma0(m, d.sigma_sub) + d.sigma_vortex * _ss(aa, 9 * _R, 26 * _R)
    cm = d.cm0 + sigma * cn_lift - 0.18 * _ss(a, 16 * _R, 34 * _R)
    return np.stack([ct, cn, cm])


def _deriv_tables(a, m, d: AeroDesign):
    mf = _kp(m) / _kp(0.2)
    hi = _ss(a, 15 * _R, 35 * _R)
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
        "Cn_beta": (0.11 - 0.30 * _ss(a, 10 * _R, 32 * _R)) * one,
        "CY_p": 0.0 * one,
        "CY_r": 0.25 * one,
        "Cl_p": -0.28 * (1 - 0.5 * hi) * one,
        "Cl_r": (0.06 + 0.8 * np.sin(a)) * one,
        "Cn_p": (-0.01 - 0.25 * np.sin(a)) * one,
        "Cn_r": -0.32 * (1 - 0.4 * hi) * one,
    }
    return np.stack([t[n] for n in DERIV_TABLES])


def _canard_lift(x):
    """Normal force of the foreplane at local incidence x [rad]: linear to 15 deg, then stall."""
    return 3.4 * _sat(x, 15 * _R, 6 * _R) * (1.0 - 0.5 * _ss(np.abs(x), 22 * _R, 40 * _R))


def _control_tables(a, dl):
    """Increments (n_surf, 6, na, nd) on the (alpha, deflection) grid, order COEFFS."""
    z = np.zeros_like(a * dl)
    out = []
    # canard: local incidence 1.15 alpha + delta
    k_c = 0.048 * 0.85
    dcn = k_c * (_canard_lift(1.15 * a + dl) - _canard_lift(1.15 * a))
    dct = -k_c * _canard_lift(1.15 * a + dl) * np.sin(dl)
    out.append(np.stack([dct, z, dcn, z, 1.2 * dcn, z]))
    # flaperons 1..4: (normal-force slope, chordwise arm aft of CG / cbar, spanwise y / b)
    eff_a = 1 - 0.45 * _ss(np.abs(a), 12 * _R, 32 * _R)
    eta_eff = _sat(dl, 12 * _R, 10 * _R)
    for k_n, arm, y in ((0.20, 0.52, -3.8), (0.24, 0.40, -1.9), (0.24, 0.40, 1.9), (0.20, 0.52, 3.8)):
        dcn = k_n * eff_a * eta_eff
        dct = -dcn * np.sin(eta_eff) - 0.02 * eta_eff**2
        dcl = -(y / 10.95) * dcn
        dcn_yaw = -(y / 10.95) * dct - 0.1 * dcl  # drag asymmetry + adverse yaw
        out.append(np.stack([dct, z, dcn, dcl, -arm * dcn, dcn_yaw]))
    # leading-edge flap: costs lift at low alpha, helps at high alpha, recovers suction
    e = _sat(dl, 15 * _R, 10 * _R)
    dcn = (-0.12 + 0.35 * _ss(a, 8 * _R, 24 * _R)) * e
    dct = 1.2 * e * np.sin(a) ** 2 * (1 - _ss(a, 20 * _R, 35 * _R)) - 0.03 * e**2
    out.append(np.stack([dct, z, dcn, z, 0.3 * dcn, z]))
    # rudder, shielded at high alpha (its drag is neglected: keeps the lateral and
    # longitudinal linearisations decoupled at zero deflection)
    eff_r = 1 - 0.6 * _ss(a, 15 * _R, 35 * _R)
    s = np.sin(dl) * eff_r
    out.append(np.stack([z, 0.10 * s, z, 0.012 * s, z, -0.065 * s]))
    return np.stack(out)


# ---------------------------------------------------------------- cubic splines (numpy)

def _spline_slope_matrix(x: np.ndarray) -> np.ndarray:
    """M with slopes = M @ values: the natural cubic spline through (x, values)."""
    n, h = x.size, np.diff(x)
    A, B = np.zeros((n, n)), np.zeros((n, n))
    A[0, :2], B[0, :2] = (2.0, 1.0), (-3.0 / h[0], 3.0 / h[0])
    A[-1, -2:], B[-1, -2:] = (1.0, 2.0), (-3.0 / h[-1], 3.0 / h[-1])
    for i in range(1, n - 1):
        hl, hr = h[i - 1], h[i]
        A[i, i - 1:i + 2] = (hr, 2.0 * (hl + hr), hl)
        B[i, i - 1:i + 2] = (-3.0 * hr / hl, 3.0 * (hr / hl - hl / hr), 3.0 * hl / hr)
    return np.linalg.solve(A, B)


def _slopes(values: np.ndarray, x: np.ndarray, axis: int) -> np.ndarray:
    return np.moveaxis(np.tensordot(_spline_slope_matrix(x), values, axes=([1], [axis])), 0, axis)


def _hermite2(values: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(4, ...) values, d/dx, d/dy, d2/dxdy of the tensor spline; grid on the last two axes."""
    fx = _slopes(values, x, values.ndim - 2)
    fy = _slopes(values, y, values.ndim - 1)
    return np.stack([values, fx, fy, _slopes(fx, y, values.ndim - 1)])


def _device(a: np.ndarray) -> jax.Array:
    return jax.device_put(a)  # a transfer; jnp.asarray of a host array compiles a program per shape


def build_aero_data(design: AeroDesign = AeroDesign()) -> AeroData:
    """Tabulate the data set on its breakpoints (alpha -10..40 deg by 1 deg, Mach 0.2..1.8,
    deflection -30..30 deg by 2 deg) and fit the interpolating splines."""
    a_bp, d_bp = np.deg2rad(ALPHA_BP_DEG), np.deg2rad(DEFL_BP_DEG)
    a2, m2 = a_bp[:, None], MACH_BP[None, :]
    mf = _kp(MACH_BP) / _kp(0.2)
    control_mach = np.stack([mf, mf, mf, mf, mf, np.ones_like(mf), mf])
    return AeroData(
        alpha_bp=_device(a_bp),
        mach_bp=_device(MACH_BP),
        defl_bp=_device(d_bp),
        basic=_device(_hermite2(_basic_tables(a2, m2, design), a_bp, MACH_BP)),
        derivs=_device(_hermite2(_deriv_tables(a2, m2, design), a_bp, MACH_BP)),
        controls=_device(_hermite2(_control_tables(a2, d_bp[None, :]), a_bp, d_bp)),
        control_mach=_device(np.stack([control_mach, _slopes(control_mach, MACH_BP, 1)])),
    )


_DEFAULT: list = []


def default_aero_data() -> AeroData:
    """The package's data set (built once, cached)."""
    if not _DEFAULT:
        _DEFAULT.append(build_aero_data())
    return _DEFAULT[0]


# ---------------------------------------------------------------- interpolation (jnp)

def _hermite_weights(bp, x):
    """Segment index and the cubic Hermite weights of x on breakpoints bp (flat outside).

    Returns ``i, W`` with W (2, 2): value = sum_ab W[a, b] g_a[i + b] over the values
    (g_0 = f) and the slopes (g_1 = f') at the segment's two ends.
    """
    x = jnp.asarray(x)
    inner = bp[1:-1].reshape((1,) * x.ndim + (-1,))
    i = jnp.sum(x[..., None] >= inner, axis=-1)  # compare-count: no loop, any grid
    h = bp[i + 1] - bp[i]
    t = (x - bp[i]) / h
    # flat outside the grid; not jnp.clip, whose gradient at a breakpoint itself is halved
    t = jnp.where(t < 0.0, 0.0, jnp.where(t > 1.0, 1.0, t))
    t2, t3 = t * t, t * t * t
    W = jnp.stack([jnp.stack([2 * t3 - 3 * t2 + 1, 3 * t2 - 2 * t3], axis=-1),
                   jnp.stack([h * (t3 - 2 * t2 + t), h * (t3 - t2)], axis=-1)], axis=-2)
    return i, W


def _spline2(table, i, Wi, j, Wj):
    """Interpolate a (4, K, n1, n2) Hermite table at one point: (K,)."""
    k = table.shape[1]
    cell = jax.lax.dynamic_slice(table, (0, 0, i, j), (4, k, 2, 2))
    # components f, f_x, f_y, f_xy: index = (order in x) + 2 (order in y)
    cell = cell.reshape(2, 2, k, 2, 2)  # (order y, order x, K, corner x, corner y)
    return jnp.einsum("ab,cd,cakbd->k", Wi, Wj, cell)


def rate_terms(data: AeroData, alpha, mach):
    """Tabulated damping / lateral derivatives at (alpha, Mach), dict name -> value."""
    ia, wa = _hermite_weights(data.alpha_bp, alpha)
    im, wm = _hermite_weights(data.mach_bp, mach)
    v = _spline2(data.derivs, ia, wa, im, wm)
    return {n: v[k] for n, k in _D.items()}


def _control_increments(data: AeroData, ia, wa, im, wm, surfaces):
    """Sum over the surfaces of their increments (6,) times their Mach factors."""
    idx, wd = _hermite_weights(data.defl_bp, surfaces)  # (ns,), (ns, 2, 2)
    c = jnp.moveaxis(data.controls, 1, 0)  # (ns, 4, 6, na, nd)
    inc = jax.vmap(lambda tab, j, w: _spline2(tab, ia, wa, j, w))(c, idx, wd)  # (ns, 6)
    cm = jax.lax.dynamic_slice_in_dim(data.control_mach, im, 2, axis=2)  # (2, ns, 2)
    mfac = jnp.einsum("ab,asb->s", wm, cm)
    return jnp.sum(mfac[:, None] * inc, axis=0)


def aero_coefficients(data: AeroData, alpha, beta, mach, p_hat, q_hat, r_hat,
                      alphadot_hat, qdot_hat, surfaces):
    """Aerodynamic coefficients ``[CT, CY, CN, Cl, Cm, Cn]`` (order :data:`COEFFS`).

    Args: angles in rad, normalised rates (see module docstring), ``surfaces`` (7,) rad in
    the order :data:`SURFACES`. Affine in ``alphadot_hat`` and ``qdot_hat``.
    """
    ia, wa = _hermite_weights(data.alpha_bp, alpha)
    im, wm = _hermite_weights(data.mach_bp, mach)
    ct, cn, cm = _spline2(data.basic, ia, wa, im, wm)
    d = _spline2(data.derivs, ia, wa, im, wm)
    sb = jnp.sin(beta)
    cn = cn + d[_D["CN_q"]] * q_hat + d[_D["CN_alphadot"]] * alphadot_hat + d[_D["CN_qdot"]] * qdot_hat
    cm = cm + d[_D["Cm_q"]] * q_hat + d[_D["Cm_alphadot"]] * alphadot_hat + d[_D["Cm_qdot"]] * qdot_hat
    cy = d[_D["CY_beta"]] * sb + d[_D["CY_p"]] * p_hat + d[_D["CY_r"]] * r_hat
    cl = d[_D["Cl_beta"]] * sb + d[_D["Cl_p"]] * p_hat + d[_D["Cl_r"]] * r_hat
    cnn = d[_D["Cn_beta"]] * sb + d[_D["Cn_p"]] * p_hat + d[_D["Cn_r"]] * r_hat
    dc = _control_increments(data, ia, wa, im, wm, surfaces)
    return jnp.stack([ct, cy, cn, cl, cm, cnn]) + dc


__all__ = [
    "SURFACES", "COEFFS", "DERIV_TABLES", "AeroDesign", "AeroData", "build_aero_data",
    "default_aero_data", "aero_coefficients", "rate_terms",
]
