"""ISA standard atmosphere (ICAO 1993), troposphere and lower stratosphere (0-20 km)."""

import jax.numpy as jnp

G0 = 9.80665  # m/s^2, standard gravity
R_AIR = 287.05287  # J/(kg K)
GAMMA = 1.4
T0 = 288.15  # K, sea level
P0 = 101325.0  # Pa
LAPSE = -0.0065  # K/m, troposphere
H_TROPO = 11000.0  # m


def isa(h):
    """ISA at geopotential altitude ``h`` [m]: returns ``(T [K], p [Pa], rho [kg/m^3], a [m/s])``.

    Valid 0-20 km (isothermal above 11 km). Differentiable; works on arrays.
    """
    h = jnp.asarray(h, dtype=float)
    h_lo = jnp.minimum(h, H_TROPO)
    t_lo = T0 + LAPSE * h_lo
    p_lo = P0 * (t_lo / T0) ** (-G0 / (LAPSE * R_AIR))
    # isothermal layer above the tropopause
    dh = jnp.maximum(h - H_TROPO, 0.0)
    p = p_lo * jnp.exp(-G0 * dh / (R_AIR * t_lo))
    temp = t_lo
    rho = p / (R_AIR * temp)
    a = jnp.sqrt(GAMMA * R_AIR * temp)
    return temp, p, rho, a
