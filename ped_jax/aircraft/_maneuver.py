"""The 3211 pitch-stick manoeuvre: closed-loop RK4 simulation in ``lax.scan``, sampled record, noise.

Timing (defaults): 236 samples at 0.0125 s (t = 0 ... 2.9375 s), RK4 at 0.0125/4 s with the
stick held over each sub-step. Trim segment 0-0.3 s, then the 3211 with a unit of 0.3 s
(levels +A for 3 units, -A for 2, +A for 1, -A for 1: 0.3-2.4 s), then 0.54 s of free
response with the stick centred. Stick positive = pull (nose up), normalised to [-1, 1];
default amplitude A = 0.4.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._compile import program
from .._model._integrate import TABLEAUS, rk_step_looped
from ..examples import multistep_3211
from ._aero import SURFACES
from ._airframe import FlightPoint
from ._eom import N_RIGID, RIGID_STATES
from ._fcs import N_SURF, Aircraft, closed_loop_rhs
from ._trim import TrimPoint, default_aircraft, host, trim

_D = np.pi / 180.0

# name, unit, white measurement noise (1 sigma, in the unit): the one list of the channels.
# Noise: typical flight-test instrumentation (vanes/INS 0.05 deg, rate gyros 0.1 deg/s,
# accelerometers 0.005 g, air data 0.3 m/s, 25 Pa). The surfaces and the stick, the inputs of
# estimation, are left clean, as in the paper (noise on the motion only).
_CHANNEL_TABLE = (
    ("stick", "-", 0.0), ("eta_can", "rad", 0.0), ("eta1", "rad", 0.0), ("eta2", "rad", 0.0),
    ("eta3", "rad", 0.0), ("eta4", "rad", 0.0), ("eps", "rad", 0.0), ("zeta", "rad", 0.0),
    ("alpha", "rad", 0.05 * _D), ("beta", "rad", 0.05 * _D), ("V", "m/s", 0.3), ("mach", "-", 0.001),
    ("qbar", "Pa", 25.0), ("p", "rad/s", 0.1 * _D), ("q", "rad/s", 0.1 * _D), ("r", "rad/s", 0.1 * _D),
    ("phi", "rad", 0.05 * _D), ("theta", "rad", 0.05 * _D), ("psi", "rad", 0.05 * _D),
    ("u", "m/s", 0.3), ("v", "m/s", 0.3), ("w", "m/s", 0.3), ("h", "m", 1.0),
    ("ax", "m/s^2", 0.05), ("ay", "m/s^2", 0.05), ("az", "m/s^2", 0.05),
    ("nx", "g", 0.005), ("ny", "g", 0.005), ("nz", "g", 0.005),
    ("pdot", "rad/s^2", 0.5 * _D), ("qdot", "rad/s^2", 0.5 * _D), ("rdot", "rad/s^2", 0.5 * _D),
    ("alphadot", "rad/s", 0.5 * _D), ("gamma", "rad", 0.05 * _D),
)
CHANNELS = tuple(row[0] for row in _CHANNEL_TABLE)
"""Channel names of :class:`Channels`, in their column order."""
CHANNEL_UNITS = {name: unit for name, unit, _ in _CHANNEL_TABLE}
"""Units of each channel. ax, ay, az are body-axis specific forces (accelerometers at the
CG: aerodynamic + thrust force / mass); nx = ax/g, ny = ay/g, nz = -az/g (= cos(alpha) ~ 1 in
level flight). gamma = asin(hdot / V) is the flight-path angle."""
_COLUMN = {name: k for k, name in enumerate(CHANNELS)}


class Channels(eqx.Module):
    """Time histories of every recorded channel: ``ch.alpha`` is the (n_samples,) column of
    ``alpha`` (see :data:`CHANNEL_UNITS`); ``values`` holds them all, (n_samples, 34)."""

    values: jnp.ndarray

    def __getattr__(self, name):
        if name in _COLUMN:
            return self.values[:, _COLUMN[name]]
        raise AttributeError(f"{type(self).__name__} has no channel or attribute {name!r}")

    @classmethod
    def from_dict(cls, columns: dict) -> Channels:
        """From a mapping of every channel name to its (n_samples,) history."""
        missing = [n for n in CHANNELS if n not in columns]
        if missing:
            raise ValueError(f"channels: missing {missing}")
        return cls(jnp.stack([jnp.asarray(columns[n], float) for n in CHANNELS], axis=-1))

    def stack(self, names=CHANNELS) -> jnp.ndarray:
        """Channels ``names`` as columns of an (n_samples, len(names)) array."""
        return self.values[:, np.array([_COLUMN[n] for n in names], dtype=int)]

    def as_dict(self) -> dict:
        """Channel name -> (n_samples,) array."""
        return {n: self.values[:, k] for n, k in _COLUMN.items()}


class NoiseLevels(eqx.Module):
    """White measurement noise, 1 sigma per channel, in the channel's SI unit.

    ``NoiseLevels()`` holds the defaults (typical flight-test instrumentation, the motion only);
    ``NoiseLevels(alpha=0.1 * pi / 180, eta_can=0.01)`` changes some. Every channel gets
    independent noise. ``levels.alpha`` reads one; ``levels.sigma`` holds them all.
    """

    sigma: tuple = eqx.field(static=True)

    def __init__(self, **sigmas):
        unknown = sorted(set(sigmas) - set(CHANNELS))
        if unknown:
            raise ValueError(f"NoiseLevels: {unknown} are not channels; channels are {list(CHANNELS)}")
        self.sigma = tuple(float(sigmas.get(n, default)) for n, _, default in _CHANNEL_TABLE)

    def __getattr__(self, name):
        if name in _COLUMN:
            return self.sigma[_COLUMN[name]]
        raise AttributeError(f"{type(self).__name__} has no channel or attribute {name!r}")


class Maneuver3211(eqx.Module):
    """3211 on the pitch stick and the sampling of the record (times in s)."""

    amplitude: float = 0.4  # normalised stick
    unit: float = 0.3
    t_start: float = 0.3
    dt: float = 0.0125
    n_samples: int = 236
    substeps: int = 4

    def stick(self, t) -> np.ndarray:
        """The pitch stick at times ``t`` [s] (:func:`ped_jax.examples.multistep_3211`)."""
        return multistep_3211(t, t_start=self.t_start, unit=self.unit, amplitude=self.amplitude)

    def stick_samples(self) -> np.ndarray:
        """Stick value held over each sample interval, (n_samples,): its value at mid-interval."""
        if self.t_end > (self.n_samples - 1) * self.dt + 1e-9:
            raise ValueError("the 3211 does not fit in the record")
        return self.stick((np.arange(self.n_samples) + 0.5) * self.dt)

    @property
    def t_end(self) -> float:
        """End of the 3211 [s] (stick centred afterwards)."""
        return self.t_start + 7 * self.unit


class FlightConstants(eqx.Module):
    """Constants the estimation models need (SI; trim values of the flight point)."""

    mass: float
    Ix: float
    Iy: float
    Iz: float
    Ixz: float
    S: float
    cbar: float
    b: float
    g: float
    dt: float
    altitude: jnp.ndarray  # m
    mach0: jnp.ndarray
    V0: jnp.ndarray  # m/s
    rho0: jnp.ndarray  # kg/m^3
    a0: jnp.ndarray  # m/s
    qbar0: jnp.ndarray  # Pa
    thrust: jnp.ndarray  # N, constant during the manoeuvre, along body x
    alpha0: jnp.ndarray  # rad
    theta0: jnp.ndarray  # rad


class FlightRecord(eqx.Module):
    """A simulated manoeuvre: clean and noisy channels, full states, metadata."""

    t: jnp.ndarray  # (n,) s
    clean: Channels
    noisy: Channels  # equal to clean when simulated with noise=False
    states: jnp.ndarray  # (n, N_STATES) clean closed-loop state (see STATE_NAMES)
    commands: jnp.ndarray  # (n, 7) surface commands of the FCS [rad]
    coefficients: dict  # true aero coefficients CT, CY, CN, Cl, Cm, Cn (incl. rate terms), (n,)
    trim: TrimPoint
    constants: FlightConstants
    maneuver: Maneuver3211
    noise_levels: NoiseLevels
    seed: int = eqx.field(static=True)
    noise: bool = eqx.field(static=True)

    @property
    def n_samples(self) -> int:
        """Number of samples (236 by default)."""
        return self.t.shape[0]

    def inputs(self, noisy: bool = True) -> jnp.ndarray:
        """Longitudinal estimation inputs (n, 6): eta_can, eta1, eta2, eta3, eta4, eps [rad]."""
        ch = self.noisy if noisy else self.clean
        return ch.stack(SURFACES[:6])


@program
def _simulate(aircraft: Aircraft, tp: TrimPoint, maneuver: Maneuver3211, seed, sigma):
    """The closed-loop 3211 and its white measurement noise, one program: the noise draw
    (``jax.random.normal`` on ``PRNGKey(seed)``) costs nothing beside the simulation, and
    eagerly it compiled programs of its own."""
    ns = maneuver.substeps
    h = maneuver.dt / ns
    stick = jnp.asarray(maneuver.stick_samples())

    def sample(x, s):
        # The stages of the ns sub-steps in one loop (the model compiles once); the
        # first stage is the derivative at the sample time and gives the outputs.
        def f(xs):
            return closed_loop_rhs(aircraft, xs, s, tp.alpha, tp.delta_pitch, tp.thrust)

        x_next, (xdot, aux) = rk_step_looped(TABLEAUS["rk4"], f, x, h, ns)
        return x_next, (x, xdot, aux)

    _, (xs, xdot, aux) = jax.lax.scan(sample, tp.x0, stick)
    g = aircraft.airframe.g
    pos = xs[:, N_RIGID:N_RIGID + N_SURF]
    columns = {n: xs[:, i] for i, n in enumerate(RIGID_STATES) if n in CHANNEL_UNITS}
    columns.update({s: pos[:, k] for k, s in enumerate(SURFACES)})
    columns.update({k: aux[k] for k in ("alpha", "beta", "V", "mach", "qbar", "ax", "ay", "az",
                                        "alphadot")})
    columns.update(stick=stick, nx=aux["ax"] / g, ny=aux["ay"] / g, nz=-aux["az"] / g, pdot=xdot[:, 3],
                   qdot=xdot[:, 4], rdot=xdot[:, 5], gamma=jnp.arcsin(xdot[:, 11] / aux["V"]))
    ch = Channels.from_dict(columns)
    coeffs = {k: aux[k] for k in ("CT", "CY", "CN", "Cl", "Cm", "Cn")}
    t = jnp.arange(maneuver.n_samples) * maneuver.dt
    noisy = _add_noise(ch, sigma, jax.random.PRNGKey(seed))
    return t, ch, noisy, xs, aux["commands"], coeffs


def _add_noise(clean: Channels, sigma, key):
    # one draw for all channels
    z = jax.random.normal(key, clean.values.shape)
    return Channels(clean.values + jnp.asarray(sigma)[None, :] * z)


def simulate_3211(
    seed: int = 0,
    noise: bool = True,
    *,
    maneuver: Maneuver3211 = Maneuver3211(),
    noise_levels: NoiseLevels = NoiseLevels(),
    aircraft: Aircraft | None = None,
    flight_point: FlightPoint = FlightPoint(),
) -> FlightRecord:
    """Trim at ``flight_point`` and fly the closed-loop 3211 on the pitch stick.

    Args:
        seed: seed of the measurement noise (``jax.random.PRNGKey(seed)``).
        noise: add white noise (``noise_levels``) to ``record.noisy``; if False it equals ``clean``.
        maneuver, noise_levels, aircraft, flight_point: settings (defaults: EF2000-class
            canard delta, 5000 m, Mach 0.55, 3211 with a 0.3 s unit, 236 samples at 0.0125 s).

    Returns:
        :class:`FlightRecord` with clean and noisy :class:`Channels`.
    """
    aircraft = default_aircraft() if aircraft is None else aircraft
    tp = trim(aircraft, flight_point)
    t, clean, noisy, xs, cmds, coeffs = host(_simulate(aircraft, tp, maneuver, np.int64(seed),
                                                       np.asarray(noise_levels.sigma, np.float64)))
    noisy = noisy if noise else clean
    af = aircraft.airframe
    const = FlightConstants(
        mass=af.mass, Ix=af.Ix, Iy=af.Iy, Iz=af.Iz, Ixz=af.Ixz, S=af.S, cbar=af.cbar, b=af.b,
        g=af.g, dt=maneuver.dt, altitude=tp.altitude, mach0=tp.mach, V0=tp.V, rho0=tp.rho,
        a0=tp.a, qbar0=tp.qbar, thrust=tp.thrust, alpha0=tp.alpha, theta0=tp.theta,
    )
    return FlightRecord(
        t=t, clean=clean, noisy=noisy, states=xs, commands=cmds, coefficients=coeffs, trim=tp,
        constants=const, maneuver=maneuver, noise_levels=noise_levels, seed=int(seed), noise=bool(noise),
    )


__all__ = [
    "CHANNELS", "CHANNEL_UNITS", "Channels", "NoiseLevels", "Maneuver3211",
    "FlightConstants", "FlightRecord", "simulate_3211",
]
