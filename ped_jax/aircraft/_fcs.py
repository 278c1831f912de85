"""Flight control system: stick shaping, alpha/q feedback, surface allocation, actuators.

Pitch law (stick ``s`` normalised to [-1, 1], positive = pull):

* stick shaping ``s_sh = k_lin s + k_cub s^3`` followed by a first-order prefilter ``x_f``;
* ``d_a = -K_alpha (alpha - alpha_0) + K_stick x_f`` (alpha feedback + command),
  ``d_q = -K_q q`` (pitch damping), both in rad of a generalised nose-up pitch control;
* allocation: canard ``eta_can = w_c (d_0 + d_a) + w_cq d_q`` and the four flaperons
  ``eta_i = -w_e,i (d_0 + d_a) - w_eq,i d_q`` (symmetric for the longitudinal case), so the
  canard and the trailing edges move together and are highly (negatively) correlated; the
  different split of the q path and the different actuators keep them from being exactly
  proportional. ``d_0`` is the trim pitch control;
* leading edge scheduled on alpha: ``eps = k_eps (alpha - alpha_eps)``.

Lateral (keeps the symmetric manoeuvre exactly wings level, and stabilises the lateral
modes): differential flaperons ``d_roll = -K_p p - K_phi phi`` and rudder
``zeta = K_r r - K_beta beta``.

Actuators are first order with position and rate limits.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._aero import SURFACES, AeroData
from ._airframe import Airframe
from ._eom import N_RIGID, RIGID_STATES, air_data, rigid_body_rhs

N_SURF = len(SURFACES)
N_STATES = N_RIGID + N_SURF + 1  # rigid body, actuators, stick prefilter
STATE_NAMES = RIGID_STATES + tuple(f"act_{s}" for s in SURFACES) + ("stick_filter",)

_D2R = np.pi / 180.0


class Actuators(eqx.Module):
    """First-order actuators, one per surface (order :data:`SURFACES`), SI units (rad, s)."""

    tau: tuple = (0.030, 0.035, 0.035, 0.035, 0.035, 0.10, 0.040)  # s
    rate_limit: tuple = tuple(r * _D2R for r in (80, 90, 90, 90, 90, 25, 80))  # rad/s
    pos_min: tuple = tuple(p * _D2R for p in (-25, -25, -25, -25, -25, -5, -30))  # rad
    pos_max: tuple = tuple(p * _D2R for p in (25, 25, 25, 25, 25, 25, 30))  # rad


class FCS(eqx.Module):
    """Gains of the control laws (rad per rad, rad per rad/s)."""

    k_alpha: float = 3.0
    k_q: float = 0.6  # s
    k_stick: float = 0.25  # rad of pitch control per unit shaped stick
    stick_lin: float = 0.6
    stick_cubic: float = 0.4
    tau_stick: float = 0.12  # s, prefilter
    w_can: float = 1.0
    w_can_q: float = 1.3
    w_te: tuple = (0.55, 0.6, 0.6, 0.55)
    w_te_q: tuple = (0.35, 0.4, 0.4, 0.35)
    k_eps: float = 0.7
    alpha_eps: float = 0.0
    k_p: float = 0.4  # s
    k_phi: float = 0.8
    k_r: float = 1.5  # s
    k_beta: float = 1.0
    roll_alloc: tuple = (1.0, 0.5, -0.5, -1.0)
    actuators: Actuators = Actuators()


def shaped_stick(fcs: FCS, stick):
    """Nonlinear stick gradient (linear + cubic)."""
    return fcs.stick_lin * stick + fcs.stick_cubic * stick**3


def trim_surfaces(fcs: FCS, delta0, alpha0):
    """Surface positions (7,) at trim for trim pitch control ``delta0`` and alpha ``alpha0``."""
    w_te = jnp.asarray(fcs.w_te)
    eps = fcs.k_eps * (alpha0 - fcs.alpha_eps)
    return jnp.concatenate([
        jnp.stack([fcs.w_can * delta0]), -w_te * delta0, jnp.stack([eps, jnp.zeros_like(eps)])
    ])


def surface_commands(fcs: FCS, alpha, q, stick_filter, alpha0, delta0, beta=0.0, p=0.0, r=0.0, phi=0.0):
    """Surface commands (7,) [rad] of the control laws, from the sensed motion and the trim
    reference; the lateral quantities default to zero (symmetric flight)."""
    d_a = -fcs.k_alpha * (alpha - alpha0) + fcs.k_stick * stick_filter
    d_q = -fcs.k_q * q
    d_roll = -fcs.k_p * p - fcs.k_phi * phi
    w_te, w_te_q, ra = jnp.asarray(fcs.w_te), jnp.asarray(fcs.w_te_q), jnp.asarray(fcs.roll_alloc)
    can = fcs.w_can * (delta0 + d_a) + fcs.w_can_q * d_q
    te = -w_te * (delta0 + d_a) - w_te_q * d_q + ra * d_roll
    eps = fcs.k_eps * (alpha - fcs.alpha_eps)
    zeta = fcs.k_r * r - fcs.k_beta * beta
    return jnp.concatenate([jnp.stack([can]), te, jnp.stack([eps, jnp.asarray(zeta, can.dtype)])])


def controller_rates(fcs: FCS, positions, stick_filter, commands, stick):
    """Rates of the actuator positions (7,) and of the stick prefilter."""
    return (actuator_rates(fcs.actuators, positions, commands),
            (shaped_stick(fcs, stick) - stick_filter) / fcs.tau_stick)


def actuator_rates(act: Actuators, pos, cmd):
    """First-order lag towards the position-limited command, rate limited."""
    lo, hi = jnp.asarray(act.pos_min), jnp.asarray(act.pos_max)
    rl = jnp.asarray(act.rate_limit)
    rate = (jnp.clip(cmd, lo, hi) - pos) / jnp.asarray(act.tau)
    return jnp.clip(rate, -rl, rl)


class Aircraft(eqx.Module):
    """Closed-loop aircraft model: airframe, aero data set, FCS (with actuators)."""

    airframe: Airframe
    aero: AeroData
    fcs: FCS


def closed_loop_rhs(aircraft: Aircraft, x, stick, alpha0, delta0, thrust):
    """Closed-loop state derivative (:data:`N_STATES`,) and the rigid-body aux outputs.

    ``x`` is ordered as :data:`STATE_NAMES`; ``stick`` the pitch stick in [-1, 1].
    """
    af, fcs = aircraft.airframe, aircraft.fcs
    xr = x[:N_RIGID]
    pos = x[N_RIGID:N_RIGID + N_SURF]
    xf = x[N_STATES - 1]
    ad = air_data(xr, af)
    cmd = surface_commands(fcs, ad["alpha"], x[4], xf, alpha0, delta0, beta=ad["beta"], p=x[3],
                           r=x[5], phi=x[6])
    xr_dot, aux = rigid_body_rhs(af, aircraft.aero, xr, pos, thrust)
    pos_dot, xf_dot = controller_rates(fcs, pos, xf, cmd, stick)
    aux = dict(aux, commands=cmd)
    return jnp.concatenate([xr_dot, pos_dot, jnp.stack([xf_dot])]), aux


__all__ = [
    "N_SURF", "N_STATES", "STATE_NAMES", "Actuators", "FCS", "Aircraft", "shaped_stick",
    "trim_surfaces", "surface_commands", "actuator_rates", "controller_rates", "closed_loop_rhs",
]
