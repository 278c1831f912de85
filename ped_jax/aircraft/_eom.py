"""Rigid-body 6-DoF equations of motion in body axes with Euler angles (flat, non-rotating earth).

State vector (12): ``u, v, w`` [m/s] body velocities, ``p, q, r`` [rad/s] body rates,
``phi, theta, psi`` [rad] Euler angles, ``x_n, y_e`` [m] north/east position, ``h`` [m]
altitude. Thrust acts along body x through the CG.

The alpha-dot and q-dot aerodynamic terms make the force/moment equations implicit; the
data set is affine in them, so the 2x2 linear system for (alphadot, qdot) is solved exactly.
"""

import jax.numpy as jnp

from ._aero import aero_coefficients, rate_terms
from ._atmosphere import isa

RIGID_STATES = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "x_n", "y_e", "h")
N_RIGID = len(RIGID_STATES)


def air_data(x, airframe):
    """Air data of a rigid state: dict with V, alpha, beta, mach, qbar, rho, a."""
    u, v, w, h = x[0], x[1], x[2], x[11]
    _, _, rho, a = isa(h)
    vt = jnp.sqrt(u * u + v * v + w * w)
    return dict(
        V=vt, alpha=jnp.arctan2(w, u), beta=jnp.arcsin(v / vt), mach=vt / a,
        qbar=0.5 * rho * vt * vt, rho=rho, a=a,
    )


def rigid_body_rhs(airframe, aero, x, surfaces, thrust):
    """Time derivative of the 12 rigid-body states and auxiliary outputs.

    Args:
        airframe: :class:`Airframe`; aero: :class:`AeroData`.
        x: (12,) state, order :data:`RIGID_STATES`.
        surfaces: (7,) deflections [rad], order :data:`SURFACES`.
        thrust: engine thrust [N] along body x.

    Returns:
        ``(xdot, aux)``; ``aux`` holds air data, the full coefficients CT..Cn, specific
        forces ax, ay, az [m/s^2] (what body-axis accelerometers at the CG read),
        alphadot [rad/s] and qdot [rad/s^2].
    """
    af = airframe
    u, v, w, p, q, r, phi, theta, psi = (x[i] for i in range(9))
    ad = air_data(x, af)
    vt, alpha, beta, mach, qbar = ad["V"], ad["alpha"], ad["beta"], ad["mach"], ad["qbar"]
    kc, kb = af.cbar / (2 * vt), af.b / (2 * vt)
    zero = jnp.zeros_like(vt)
    c = aero_coefficients(aero, alpha, beta, mach, p * kb, q * kc, r * kb, zero, zero, surfaces)
    ct, cy, cn, cl, cm, cnn = (c[i] for i in range(6))
    rt = rate_terms(aero, alpha, mach)
    qs = qbar * af.S
    m, g = af.mass, af.g
    sphi, cphi, sth, cth = jnp.sin(phi), jnp.cos(phi), jnp.sin(theta), jnp.cos(theta)

    fx = (qs * ct + thrust) / m
    fy = qs * cy / m
    udot = r * v - q * w - g * sth + fx
    vdot = p * w - r * u + g * sphi * cth + fy
    wdot_s = q * u - p * v + g * cphi * cth - qs * cn / m

    ix, iy, iz, ixz = af.Ix, af.Iy, af.Iz, af.Ixz
    roll, pitch, yaw = qs * af.b * cl, qs * af.cbar * cm, qs * af.b * cnn
    gam = ix * iz - ixz**2
    pdot = (iz * roll + ixz * yaw + ixz * (ix - iy + iz) * p * q - (iz * (iz - iy) + ixz**2) * q * r) / gam
    rdot = (ixz * roll + ix * yaw + ((ix - iy) * ix + ixz**2) * p * q - ixz * (ix - iy + iz) * q * r) / gam
    qdot_s = ((iz - ix) * p * r - ixz * (p * p - r * r) + pitch) / iy

    # implicit alphadot / qdot terms: exact 2x2 solve
    uw2 = u * u + w * w
    adot_s = (u * wdot_s - w * udot) / uw2
    ka = u / uw2 * qs / m
    km = qs * af.cbar / iy
    cna, cnqd = rt["CN_alphadot"] * kc, rt["CN_qdot"] * kc * kc
    cma, cmqd = rt["Cm_alphadot"] * kc, rt["Cm_qdot"] * kc * kc
    a11, a12 = 1 + ka * cna, ka * cnqd
    a21, a22 = -km * cma, 1 - km * cmqd
    det = a11 * a22 - a12 * a21
    alphadot = (a22 * adot_s - a12 * qdot_s) / det
    qdot = (a11 * qdot_s - a21 * adot_s) / det
    dcn = cna * alphadot + cnqd * qdot
    cn_full = cn + dcn
    cm_full = cm + cma * alphadot + cmqd * qdot
    wdot = wdot_s - qs * dcn / m

    tth = jnp.tan(theta)
    phidot = p + tth * (q * sphi + r * cphi)
    thetadot = q * cphi - r * sphi
    psidot = (q * sphi + r * cphi) / cth
    spsi, cpsi = jnp.sin(psi), jnp.cos(psi)
    xdot_n = u * cth * cpsi + v * (sphi * sth * cpsi - cphi * spsi) + w * (cphi * sth * cpsi + sphi * spsi)
    ydot_e = u * cth * spsi + v * (sphi * sth * spsi + cphi * cpsi) + w * (cphi * sth * spsi - sphi * cpsi)
    hdot = u * sth - v * sphi * cth - w * cphi * cth

    xdot = jnp.stack([udot, vdot, wdot, pdot, qdot, rdot, phidot, thetadot, psidot, xdot_n, ydot_e, hdot])
    aux = dict(ad)
    aux.update(
        CT=ct, CY=cy, CN=cn_full, Cl=cl, Cm=cm_full, Cn=cnn,
        ax=fx, ay=fy, az=-qs * cn_full / m, alphadot=alphadot, qdot=qdot,
    )
    return xdot, aux


__all__ = ["RIGID_STATES", "N_RIGID", "air_data", "rigid_body_rhs"]
