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

from .._integrate import TABLEAUS, rk_step_looped
from ._airframe import FlightPoint
from ._eom import N_RIGID
from ._fcs import N_SURF, Aircraft, closed_loop_rhs
from ._trim import TrimPoint, default_aircraft, trim

CHANNELS = (
    "stick", "eta_can", "eta1", "eta2", "eta3", "eta4", "eps", "zeta",
    "alpha", "beta", "V", "mach", "qbar", "p", "q", "r", "phi", "theta", "psi",
    "u", "v", "w", "h", "ax", "ay", "az", "nx", "ny", "nz", "pdot", "qdot", "rdot",
    "alphadot", "gamma",
)
"""Channel names of :class:`Channels`."""

CHANNEL_UNITS = dict(
    stick="-", eta_can="rad", eta1="rad", eta2="rad", eta3="rad", eta4="rad", eps="rad",
    zeta="rad", alpha="rad", beta="rad", V="m/s", mach="-", qbar="Pa", p="rad/s", q="rad/s",
    r="rad/s", phi="rad", theta="rad", psi="rad", u="m/s", v="m/s", w="m/s", h="m",
    ax="m/s^2", ay="m/s^2", az="m/s^2", nx="g", ny="g", nz="g", pdot="rad/s^2",
    qdot="rad/s^2", rdot="rad/s^2", alphadot="rad/s", gamma="rad",
)
"""Units of each channel. ax, ay, az are body-axis specific forces (accelerometers at the
CG: aerodynamic + thrust force / mass); nx = ax/g, ny = ay/g, nz = -az/g (= cos(alpha) ~ 1 in
level flight). gamma = asin(hdot / V) is the flight-path angle."""


class Channels(eqx.Module):
    """Time histories (n_samples,) of every recorded channel; see :data:`CHANNEL_UNITS`."""

    stick: jnp.ndarray
    eta_can: jnp.ndarray
    eta1: jnp.ndarray
    eta2: jnp.ndarray
    eta3: jnp.ndarray
    eta4: jnp.ndarray
    eps: jnp.ndarray
    zeta: jnp.ndarray
    alpha: jnp.ndarray
    beta: jnp.ndarray
    V: jnp.ndarray
    mach: jnp.ndarray
    qbar: jnp.ndarray
    p: jnp.ndarray
    q: jnp.ndarray
    r: jnp.ndarray
    phi: jnp.ndarray
    theta: jnp.ndarray
    psi: jnp.ndarray
    u: jnp.ndarray
    v: jnp.ndarray
    w: jnp.ndarray
    h: jnp.ndarray
    ax: jnp.ndarray
    ay: jnp.ndarray
    az: jnp.ndarray
    nx: jnp.ndarray
    ny: jnp.ndarray
    nz: jnp.ndarray
    pdot: jnp.ndarray
    qdot: jnp.ndarray
    rdot: jnp.ndarray
    alphadot: jnp.ndarray
    gamma: jnp.ndarray

    def stack(self, names=CHANNELS) -> jnp.ndarray:
        """Channels ``names`` as columns of an (n_samples, len(names)) array."""
        return jnp.stack([getattr(self, n) for n in names], axis=-1)

    def as_dict(self) -> dict:
        """Channel name -> (n_samples,) array."""
        return {n: getattr(self, n) for n in CHANNELS}


_D = np.pi / 180.0


class NoiseLevels(eqx.Module):
    """White measurement noise, 1 sigma per channel, in the channel's SI unit.

    Defaults: typical flight-test instrumentation (vanes/INS 0.05 deg, rate gyros 0.1 deg/s,
    accelerometers 0.005 g, air data 0.3 m/s, 25 Pa). The surfaces and the stick, the
    inputs of estimation, are left clean, as in the paper (noise on the motion only); set
    their sigmas to add it. Every channel gets independent noise.
    """

    stick: float = 0.0
    eta_can: float = 0.0
    eta1: float = 0.0
    eta2: float = 0.0
    eta3: float = 0.0
    eta4: float = 0.0
    eps: float = 0.0
    zeta: float = 0.0
    alpha: float = 0.05 * _D
    beta: float = 0.05 * _D
    V: float = 0.3
    mach: float = 0.001
    qbar: float = 25.0
    p: float = 0.1 * _D
    q: float = 0.1 * _D
    r: float = 0.1 * _D
    phi: float = 0.05 * _D
    theta: float = 0.05 * _D
    psi: float = 0.05 * _D
    u: float = 0.3
    v: float = 0.3
    w: float = 0.3
    h: float = 1.0
    ax: float = 0.05
    ay: float = 0.05
    az: float = 0.05
    nx: float = 0.005
    ny: float = 0.005
    nz: float = 0.005
    pdot: float = 0.5 * _D
    qdot: float = 0.5 * _D
    rdot: float = 0.5 * _D
    alphadot: float = 0.5 * _D
    gamma: float = 0.05 * _D


class Maneuver3211(eqx.Module):
    """3211 on the pitch stick and the sampling of the record (times in s)."""

    amplitude: float = 0.4  # normalised stick
    unit: float = 0.3
    t_start: float = 0.3
    dt: float = 0.0125
    n_samples: int = 236
    substeps: int = 4
    units: tuple = (3, 2, 1, 1)
    signs: tuple = (1.0, -1.0, 1.0, -1.0)

    def _samples(self, t):
        k = round(t / self.dt)
        if abs(k * self.dt - t) > 1e-9:
            raise ValueError(f"{t} s is not a multiple of dt = {self.dt} s")
        return k

    def stick_samples(self) -> np.ndarray:
        """Stick value held over each sample interval, (n_samples,)."""
        k0, ku = self._samples(self.t_start), self._samples(self.unit)
        s = np.zeros(self.n_samples)
        k = k0
        for n_units, sign in zip(self.units, self.signs):
            s[k:k + n_units * ku] = sign * self.amplitude
            k += n_units * ku
        if k > self.n_samples - 1:
            raise ValueError("the 3211 does not fit in the record")
        return s

    @property
    def t_end(self) -> float:
        """End of the 3211 [s] (stick centred afterwards)."""
        return self.t_start + sum(self.units) * self.unit


def stick_3211(t, maneuver: Maneuver3211 = Maneuver3211()):
    """Pitch stick of the 3211 at times ``t`` [s] (piecewise constant, left-closed intervals)."""
    t = jnp.asarray(t, float)
    k = jnp.floor((t - maneuver.t_start) / maneuver.unit + 1e-9).astype(int)
    levels = jnp.asarray(np.repeat(np.asarray(maneuver.signs), np.asarray(maneuver.units)))
    inside = (k >= 0) & (k < levels.shape[0])
    return jnp.where(inside, maneuver.amplitude * levels[jnp.clip(k, 0, levels.shape[0] - 1)], 0.0)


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
        return ch.stack(("eta_can", "eta1", "eta2", "eta3", "eta4", "eps"))


@eqx.filter_jit
def _simulate(aircraft: Aircraft, tp: TrimPoint, maneuver: Maneuver3211):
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
    rig = {n: xs[:, i] for i, n in enumerate(("u", "v", "w", "p", "q", "r", "phi", "theta", "psi"))}
    ch = Channels(
        stick=stick, eta_can=pos[:, 0], eta1=pos[:, 1], eta2=pos[:, 2], eta3=pos[:, 3],
        eta4=pos[:, 4], eps=pos[:, 5], zeta=pos[:, 6], alpha=aux["alpha"], beta=aux["beta"],
        V=aux["V"], mach=aux["mach"], qbar=aux["qbar"], h=xs[:, 11],
        ax=aux["ax"], ay=aux["ay"], az=aux["az"], nx=aux["ax"] / g, ny=aux["ay"] / g,
        nz=-aux["az"] / g, pdot=xdot[:, 3], qdot=xdot[:, 4], rdot=xdot[:, 5],
        alphadot=aux["alphadot"], gamma=jnp.arcsin(xdot[:, 11] / aux["V"]), **rig,
    )
    coeffs = {k: aux[k] for k in ("CT", "CY", "CN", "Cl", "Cm", "Cn")}
    t = jnp.arange(maneuver.n_samples) * maneuver.dt
    return t, ch, xs, aux["commands"], coeffs


def _add_noise(clean: Channels, levels: NoiseLevels, key):
    # one draw for all channels (eager: cheaper than compiling a jit of it)
    z = jax.random.normal(key, (clean.stick.shape[0], len(CHANNELS)))
    return Channels(**{n: getattr(clean, n) + getattr(levels, n) * z[:, i] for i, n in enumerate(CHANNELS)})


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
    t, clean, xs, cmds, coeffs = _simulate(aircraft, tp, maneuver)
    noisy = _add_noise(clean, noise_levels, jax.random.PRNGKey(seed)) if noise else clean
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
    "CHANNELS", "CHANNEL_UNITS", "Channels", "NoiseLevels", "Maneuver3211", "stick_3211",
    "FlightConstants", "FlightRecord", "simulate_3211",
]
