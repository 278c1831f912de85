"""Trim (straight, wings-level, horizontal flight) and linearisation of the open and closed loop."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._compile import program
from ._aero import SURFACES, default_aero_data
from ._airframe import Airframe, FlightPoint
from ._atmosphere import isa
from ._eom import N_RIGID, rigid_body_rhs
from ._fcs import FCS, N_STATES, Aircraft, closed_loop_rhs, trim_surfaces

_DEFAULT_AIRCRAFT: list = []


def default_aircraft() -> Aircraft:
    """The package's EF2000-class canard delta: default airframe, data set and FCS (cached)."""
    if not _DEFAULT_AIRCRAFT:
        _DEFAULT_AIRCRAFT.append(Aircraft(Airframe(), default_aero_data(), FCS()))
    return _DEFAULT_AIRCRAFT[0]


def host(tree):
    """A pytree's JAX arrays as NumPy arrays: what the readers of a trim point or a record then
    compute on the host is NumPy arithmetic (on JAX arrays each distinct operation and shape
    compiled a small program of its own)."""
    return jax.tree.map(lambda a: np.asarray(a) if isinstance(a, jax.Array) else a, tree)


class TrimPoint(eqx.Module):
    """Trimmed flight point. Angles rad, SI units; ``x0`` is the full closed-loop state."""

    flight_point: FlightPoint
    x0: jnp.ndarray  # (N_STATES,)
    alpha: jnp.ndarray
    theta: jnp.ndarray
    V: jnp.ndarray  # m/s
    mach: jnp.ndarray
    altitude: jnp.ndarray  # m
    rho: jnp.ndarray  # kg/m^3
    a: jnp.ndarray  # m/s, speed of sound
    qbar: jnp.ndarray  # Pa
    thrust: jnp.ndarray  # N
    delta_pitch: jnp.ndarray  # rad, trim generalised pitch control of the FCS
    surfaces: jnp.ndarray  # (7,) rad, order SURFACES
    coefficients: jnp.ndarray  # (6,) CT, CY, CN, Cl, Cm, Cn at trim (aero only)
    residual: jnp.ndarray  # max |state derivative| at trim (positions x_n, y_e, psi excluded)

    @property
    def CT0(self):
        """Aerodynamic tangential-force coefficient at trim (thrust excluded)."""
        return self.coefficients[0]

    @property
    def CN0(self):
        """Normal-force coefficient at trim."""
        return self.coefficients[2]

    @property
    def Cm0(self):
        """Pitching-moment coefficient at trim (~0)."""
        return self.coefficients[4]

    def surface(self, name: str):
        """Trim deflection [rad] of a surface by name (see ``SURFACES``)."""
        return self.surfaces[SURFACES.index(name)]


def _trim_state(aircraft, fp, z):
    """Closed-loop state from the trim unknowns z = (alpha, thrust/1e4 N, delta_pitch)."""
    alpha, delta0 = z[0], z[2]
    _, _, _, a = isa(fp.altitude)
    vt = fp.mach * a
    xr = jnp.zeros(N_RIGID).at[0].set(vt * jnp.cos(alpha)).at[2].set(vt * jnp.sin(alpha))
    xr = xr.at[7].set(alpha).at[11].set(fp.altitude)
    surf = trim_surfaces(aircraft.fcs, delta0, alpha)
    return jnp.concatenate([xr, surf, jnp.zeros(1)])


def _residual(z, args):
    aircraft, fp = args
    x = _trim_state(aircraft, fp, z)
    xdot, aux = closed_loop_rhs(aircraft, x, 0.0, z[0], z[2], z[1] * 1e4)
    r = jnp.stack([xdot[0], xdot[2], xdot[4]])  # udot, wdot, qdot
    return r, (x, xdot, aux)


_NEWTON_ITERS = 12
_KEEP = np.array([i for i in range(N_STATES) if i not in (8, 9, 10)])  # drop psi, x_n, y_e


@program
def _trim_jit(aircraft, fp):
    def newton(_, carry):
        z = carry[0]
        def fun(y):
            r, extra = _residual(y, (aircraft, fp))
            return r, (r, extra)

        jac, (r, extra) = jax.jacfwd(fun, has_aux=True)(z)
        return z - jnp.linalg.solve(jac, r), z, extra

    # Newton from alpha = 5 deg, 20 kN, zero pitch control; converges in ~5 iterations.
    # The trim point is the last iterate at which the residual was evaluated.
    z0 = jnp.array([5.0 * np.pi / 180, 2.0, 0.0])
    init = (z0, z0, jax.tree.map(jnp.zeros_like, _residual(z0, (aircraft, fp))[1]))
    _, z, (x, xdot, aux) = jax.lax.fori_loop(0, _NEWTON_ITERS, newton, init)
    surf = x[N_RIGID:N_RIGID + len(SURFACES)]
    coeffs = jnp.stack([aux[k] for k in ("CT", "CY", "CN", "Cl", "Cm", "Cn")])
    return TrimPoint(
        flight_point=fp, x0=x, alpha=z[0], theta=z[0], V=aux["V"], mach=aux["mach"],
        altitude=jnp.asarray(fp.altitude, float), rho=aux["rho"], a=aux["a"], qbar=aux["qbar"],
        thrust=z[1] * 1e4, delta_pitch=z[2], surfaces=surf, coefficients=coeffs,
        residual=jnp.max(jnp.abs(xdot[_KEEP])),
    )


def trim(aircraft: Aircraft | None = None, flight_point: FlightPoint = FlightPoint()) -> TrimPoint:
    """Trim for straight, wings-level, horizontal flight at ``flight_point``.

    Unknowns: alpha (= theta), thrust and the FCS trim pitch control (which sets canard and
    flaperons through the allocation); solved by Newton's method (``jax.jacfwd``
    Jacobian, 12 iterations) on udot = wdot = qdot = 0. ``residual`` reports the largest
    remaining state derivative. The arrays of the returned point are NumPy arrays.
    """
    aircraft = default_aircraft() if aircraft is None else aircraft
    return host(_trim_jit(aircraft, flight_point))


# ---------------------------------------------------------------- linearisation

LONG_STATES = ("u", "w", "q", "theta")
_LONG_IDX = np.array([0, 2, 4, 7])


@program
def open_loop_jacobian(trim_point: TrimPoint, aircraft: Aircraft | None = None):
    """Open-loop longitudinal Jacobian d(u, w, q, theta)'/d(u, w, q, theta), surfaces and thrust
    frozen at trim, altitude frozen."""
    aircraft = default_aircraft() if aircraft is None else aircraft
    xr0 = trim_point.x0[:N_RIGID]

    def f(xl):
        xr = xr0.at[_LONG_IDX].set(xl)
        xdot, _ = rigid_body_rhs(aircraft.airframe, aircraft.aero, xr, trim_point.surfaces, trim_point.thrust)
        return xdot[_LONG_IDX]

    return jax.jacfwd(f)(xr0[_LONG_IDX])


_CL_IDX = np.array([i for i in range(N_STATES) if i not in (8, 9, 10, 11)])  # drop psi, x_n, y_e, h


@program
def closed_loop_jacobian(trim_point: TrimPoint, aircraft: Aircraft | None = None):
    """Closed-loop Jacobian over all states except psi, x_n, y_e (pure integrators) and h
    (atmosphere frozen at the flight point): 16 x 16."""
    aircraft = default_aircraft() if aircraft is None else aircraft
    x0 = trim_point.x0

    def f(xs):
        x = x0.at[_CL_IDX].set(xs)
        xdot, _ = closed_loop_rhs(aircraft, x, 0.0, trim_point.alpha, trim_point.delta_pitch, trim_point.thrust)
        return xdot[_CL_IDX]

    return jax.jacfwd(f)(x0[_CL_IDX])


def open_loop_eigenvalues(trim_point: TrimPoint, aircraft: Aircraft | None = None) -> np.ndarray:
    """Eigenvalues [1/s] of the open-loop longitudinal dynamics (u, w, q, theta)."""
    return np.linalg.eigvals(np.asarray(open_loop_jacobian(trim_point, aircraft)))


def closed_loop_eigenvalues(trim_point: TrimPoint, aircraft: Aircraft | None = None) -> np.ndarray:
    """Eigenvalues [1/s] of the linearised closed loop (see :func:`closed_loop_jacobian`)."""
    return np.linalg.eigvals(np.asarray(closed_loop_jacobian(trim_point, aircraft)))


def time_to_double(trim_point: TrimPoint, aircraft: Aircraft | None = None) -> float:
    """Open-loop time to double amplitude, ln 2 / max Re(lambda) [s] (inf if stable)."""
    lam = float(np.max(open_loop_eigenvalues(trim_point, aircraft).real))
    return math.log(2.0) / lam if lam > 0 else math.inf


__all__ = [
    "TrimPoint", "default_aircraft", "trim", "LONG_STATES", "open_loop_jacobian",
    "closed_loop_jacobian", "open_loop_eigenvalues", "closed_loop_eigenvalues", "time_to_double",
]
