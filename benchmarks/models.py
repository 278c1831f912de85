"""Benchmark models and data: a paper-like nonlinear longitudinal model, the unstable fighter.

``longitudinal_model``: the 4-state (V, alpha, q, theta) point-mass longitudinal
motion in wind axes with nondimensional aerodynamic derivatives, as in the
paper's nonlinear kinematic model.  20 derivatives / constants are parameters; 6
of them are free by default, two or three per state equation:

* V equation (drag): ``CDa``
* alpha equation (lift): ``CLa``, ``CLeta``
* q equation (pitching moment): ``Cma``, ``Cmq``, ``Cmeta``

The outputs are the four states and the load factor ``nz``, so the lift and drag
derivatives also enter the output equation.  The state functions are written for
an array module ``xp`` so the same equations run in JAX (the estimator) and in
NumPy (the scipy peer).
"""

from __future__ import annotations

import math

import numpy as np

import ped_jax as pj
from ped_jax import examples

DT = 0.0125
N_PAPER = 236
G0 = 9.80665

STATES = ("V", "alpha", "q", "theta")
INPUTS = ("eta",)
OUTPUTS = ("V", "alpha", "q", "theta", "nz")

# Airframe constants (a generic combat aircraft at about 5.5 km, Mach 0.6).
CONST = {"m": 15000.0, "S": 50.0, "cbar": 5.0, "Iyy": 1.5e5, "rho": 0.70}
V0, ALPHA0 = 200.0, 0.04

# Nondimensional derivatives: the truth.  CL0 and the thrust T are set for trim.
DERIVATIVES = {
    "CL0": 0.0, "CLa": 4.0, "CLa2": 1.0, "CLq": 4.0, "CLeta": 0.4,
    "CD0": 0.02, "CDa": 0.10, "CDa2": 0.8, "CDq": 0.0, "CDeta": 0.02,
    "Cm0": 0.02, "Cma": -0.50, "Cma2": -0.3, "Cmq": -8.0, "Cmeta": -1.0,
    "T": 0.0, "TV": 0.0,
}
FREE = ("CDa", "CLa", "CLeta", "Cma", "Cmq", "Cmeta")
START_OFFSETS_PCT = {"CDa": 60.0, "CLa": -30.0, "CLeta": 50.0, "Cma": 50.0, "Cmq": -40.0, "Cmeta": 30.0}
NOISE = {"V": 0.05, "alpha": 2e-4, "q": 5e-4, "theta": 2e-4, "nz": 5e-3}


def _aero(x, u, p, xp):
    V, a, q = x[0], x[1], x[2]
    eta = u[0]
    qhat = q * CONST["cbar"] / (2.0 * V)
    CL = p["CL0"] + p["CLa"] * a + p["CLa2"] * a * a + p["CLq"] * qhat + p["CLeta"] * eta
    CD = p["CD0"] + p["CDa"] * a + p["CDa2"] * a * a + p["CDq"] * qhat + p["CDeta"] * eta
    Cm = p["Cm0"] + p["Cma"] * a + p["Cma2"] * a * a + p["Cmq"] * qhat + p["Cmeta"] * eta
    qbar = 0.5 * CONST["rho"] * V * V
    return qbar, CL, CD, Cm


def state_fn(x, u, p, xp=None):
    """x' for x = (V, alpha, q, theta), u = (eta,)."""
    import jax.numpy as jnp

    xp = jnp if xp is None else xp
    V, a, q, th = x[0], x[1], x[2], x[3]
    qbar, CL, CD, Cm = _aero(x, u, p, xp)
    m, S = CONST["m"], CONST["S"]
    T = p["T"] + p["TV"] * (V - V0)
    L, D = qbar * S * CL, qbar * S * CD
    gam = th - a
    Vdot = (T * xp.cos(a) - D) / m - G0 * xp.sin(gam)
    adot = q - (T * xp.sin(a) + L) / (m * V) + G0 * xp.cos(gam) / V
    qdot = qbar * S * CONST["cbar"] * Cm / CONST["Iyy"]
    return xp.stack([Vdot, adot, qdot, q])


def output_fn(x, u, p, xp=None):
    """(V, alpha, q, theta, nz) with nz the load factor along the body z axis."""
    import jax.numpy as jnp

    xp = jnp if xp is None else xp
    a = x[1]
    qbar, CL, CD, _ = _aero(x, u, p, xp)
    CN = CL * xp.cos(a) + CD * xp.sin(a)
    nz = qbar * CONST["S"] * CN / (CONST["m"] * G0)
    return xp.stack([x[0], x[1], x[2], x[3], nz])


def trim(params: dict) -> dict:
    """CL0 and T for level trim at V0, ALPHA0 with eta = 0 (Cm0 + Cma a + Cma2 a^2 = 0 by choice)."""
    p = dict(params)
    qbar = 0.5 * CONST["rho"] * V0 * V0
    S, m = CONST["S"], CONST["m"]
    a = ALPHA0
    # V' = 0: T cos a = D;  alpha' = 0: T sin a + L = m g (gamma = 0).
    CD = p["CD0"] + p["CDa"] * a + p["CDa2"] * a * a
    T = qbar * S * CD / math.cos(a)
    L = m * G0 - T * math.sin(a)
    p["CL0"] = L / (qbar * S) - p["CLa"] * a - p["CLa2"] * a * a
    p["T"] = T
    p["Cm0"] = -(p["Cma"] * a + p["Cma2"] * a * a)
    return p


TRUTH = trim(DERIVATIVES)
PARAMETER_NAMES = tuple(TRUTH)


def longitudinal_model(free=FREE, name="paper-like longitudinal (nonlinear)") -> pj.Model:
    """The nonlinear V, alpha, q, theta model; ``free`` derivatives free, the rest fixed."""
    params = {k: (pj.Parameter(v) if k in free else pj.Parameter(v, free=False)) for k, v in TRUTH.items()}
    return pj.Model(STATES, INPUTS, OUTPUTS, state_fn, output_fn, params, name=name)


def longitudinal_maneuver(n=N_PAPER, dt=DT, amplitude=0.03, noise=NOISE, seed=0, name="3211",
                          unit=None) -> pj.Maneuver:
    """A 3211 elevator maneuver from the coupled simulation of the truth, with white noise."""
    t = np.arange(n) * dt
    T = t[-1]
    unit = unit if unit is not None else min(0.3, T / 8.5)
    eta = examples.multistep_3211(t, t_start=unit * 0.7, unit=unit, amplitude=amplitude)
    model = longitudinal_model()
    x0 = {"V": V0, "alpha": ALPHA0, "q": 0.0, "theta": ALPHA0}
    blank = pj.Maneuver(t, {"eta": eta}, {}, initial_state=x0)
    sim = pj.simulate(model, blank)
    if sim.diverged:
        raise RuntimeError(f"truth simulation diverged: {sim.message}")
    rng = np.random.default_rng(seed)
    outputs = {o: sim.output(o) + (noise or {}).get(o, 0.0) * rng.standard_normal(n) for o in OUTPUTS}
    return pj.Maneuver(t, {"eta": eta}, outputs, name=name)


def longitudinal_start() -> dict:
    return {k: TRUTH[k] * (1.0 + v / 100.0) for k, v in START_OFFSETS_PCT.items()}


# -- the unstable fighter: the package's linear example at the paper's scale ---------
UNSTABLE_TRUTH = examples.UNSTABLE_TRUTH
UNSTABLE_OFFSETS_PCT = {"Za": 60.0, "Zeta": 50.0, "Ma": 70.0, "Mq": 100.0, "Meta": 125.0}


def unstable_model() -> pj.LinearModel:
    return examples.unstable_linear_model()


UNSTABLE_NOISE = {"alpha": 2e-4, "q": 5e-4, "theta": 2e-4}


def unstable_maneuver(n=N_PAPER, seed=0, noise=True) -> pj.Maneuver:
    """Closed-loop 3211 data of the unstable fighter, with white noise unless ``noise`` is False."""
    return examples.unstable_linear_maneuver(n=n, noise=UNSTABLE_NOISE if noise else None, seed=seed)


def unstable_start() -> dict:
    return {k: UNSTABLE_TRUTH[k] * (1.0 + v / 100.0) for k, v in UNSTABLE_OFFSETS_PCT.items()}


def unstable_state_fn(x, u, p, xp=np):
    """The unstable fighter's x' = F x + G u, for the NumPy peer."""
    a, q = x[0], x[1]
    return xp.stack([p["Za"] * a + q + p["Zeta"] * u[0], p["Ma"] * a + p["Mq"] * q + p["Meta"] * u[0], q])


def unstable_output_fn(x, u, p, xp=np):
    return x


# -- a linear model with a variable number of parameters (for scaling) ---------------
def chain_model(n_params: int, nx: int = 6):
    """A stable nx-state linear model whose first ``n_params`` F/G entries are free.

    Returns (model, truth dict).  F is a damped chain with couplings; G has one
    column.  The free parameters are taken row by row, so they spread over the
    state equations.
    """
    rng = np.random.default_rng(1)
    F = -np.eye(nx) * 2.0
    for i in range(nx - 1):
        F[i, i + 1] = 1.0
        F[i + 1, i] = -1.0
    F += 0.1 * rng.standard_normal((nx, nx))
    Gm = rng.uniform(0.5, 1.5, (nx, 1))
    # Columns per row in order of importance: diagonal, input, neighbours, the rest.
    cols = [[i, nx] + [j for j in (i + 1, i - 1) if 0 <= j < nx]
            + [j for j in range(nx) if j not in (i, i + 1, i - 1)] for i in range(nx)]
    if n_params > nx * (nx + 1):
        raise ValueError(f"chain_model: at most {nx * (nx + 1)} parameters for {nx} states")
    chosen = [(k % nx, cols[k % nx][k // nx]) for k in range(n_params)]  # round-robin over rows
    Fs = [[float(F[i, j]) for j in range(nx)] for i in range(nx)]
    Gs = [[float(Gm[i, 0])] for i in range(nx)]
    truth = {}
    for k, (i, j) in enumerate(chosen):
        nm = f"p{i}_{j}"
        if j < nx:
            truth[nm] = float(F[i, j])
            Fs[i][j] = nm
        else:
            truth[nm] = float(Gm[i, 0])
            Gs[i][0] = nm
    states = tuple(f"x{i}" for i in range(nx))
    model = pj.LinearModel(states, ("u",), states, dict(truth), F=Fs, G=Gs, name=f"chain {nx}x{nx}, {n_params} parameters")
    return model, truth


def chain_maneuver(model, n: int, dt: float = 0.02, noise: float = 1e-3, seed: int = 0, name="chain",
                   numpy: bool = False):
    """A 3211 then a multisine (the same frequencies for any length), outputs = states + noise.

    ``numpy``: simulated in NumPy (RK4 at the sample rate, the input linear between samples, as
    ``ped_jax.simulate`` integrates; the model at its parameters' values), so building it
    compiles nothing (the --quick runs); else by ``ped_jax.simulate`` (a program per length)."""
    t = np.arange(n) * dt
    u = examples.multistep_3211(t, t_start=0.5, unit=0.5, amplitude=1.0)
    for k, (f, ph) in enumerate(((0.07, 0.0), (0.19, 1.0), (0.41, 2.0), (0.83, 0.5))):
        u = u + 0.25 * np.sin(2 * np.pi * f * t + ph)
    states = model.states
    if numpy:
        F, G = (np.asarray(a, dtype=np.float64) for a in model.matrices(model.default_params())[:2])
        X = np.zeros((n, len(states)))
        x = X[0]
        for k in range(n - 1):
            um = 0.5 * (u[k] + u[k + 1])
            k1 = F @ x + G[:, 0] * u[k]
            k2 = F @ (x + 0.5 * dt * k1) + G[:, 0] * um
            k3 = F @ (x + 0.5 * dt * k2) + G[:, 0] * um
            k4 = F @ (x + dt * k3) + G[:, 0] * u[k + 1]
            x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            X[k + 1] = x
        sim_states = {s: X[:, i] for i, s in enumerate(states)}
    else:
        blank = pj.Maneuver(t, {"u": u}, {}, initial_state={s: 0.0 for s in states})
        sim = pj.simulate(model, blank)
        sim_states = {s: sim.state(s) for s in states}
    rng = np.random.default_rng(seed)
    out = {s: sim_states[s] + noise * rng.standard_normal(n) for s in states}
    return pj.Maneuver(t, {"u": u}, out, name=name)


# -- a larger case: a linearised 6-DoF model, 12 states, 33 free derivatives ---------------
SIXDOF_STATES = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "xe", "ye", "h")
SIXDOF_INPUTS = ("de", "da", "dr", "dt")
# Body-axis dimensional derivatives of a generic combat aircraft at Mach 0.6 (stable airframe).
SIXDOF_TRUTH = {
    "Xu": -0.03, "Xw": 0.05, "Xq": -1.0, "Zu": -0.12, "Zw": -1.2, "Zq": 190.0,
    "Mu": 0.002, "Mw": -0.06, "Mq": -1.6,
    "Yv": -0.25, "Yp": 2.0, "Yr": -195.0, "Lv": -0.06, "Lp": -3.5, "Lr": 0.9,
    "Nv": 0.03, "Np": -0.05, "Nr": -0.45, "Lw": 0.002, "Nw": -0.001, "Mv": 0.001,
    "Xde": 0.5, "Zde": -20.0, "Mde": -12.0, "Xdt": 4.0,
    "Yda": 0.5, "Ydr": 8.0, "Lda": -18.0, "Ldr": 3.0, "Nda": -0.6, "Ndr": -4.0,
    "Mdt": 0.05, "Ldt": 0.0,
}
SIXDOF_V0, SIXDOF_G = 200.0, G0


def _sixdof_F(p):
    """The 12x12 state matrix: rigid-body derivatives, gravity and kinematics about level flight."""
    import jax.numpy as jnp
    z = jnp.zeros(())
    V0, g = SIXDOF_V0, SIXDOF_G
    rows = [
        [p["Xu"], z, p["Xw"], z, p["Xq"], z, z, -g + z, z, z, z, z],
        [z, p["Yv"], z, p["Yp"], z, p["Yr"], g + z, z, z, z, z, z],
        [p["Zu"], z, p["Zw"], z, p["Zq"], z, z, z, z, z, z, z],
        [z, p["Lv"], p["Lw"], p["Lp"], z, p["Lr"], z, z, z, z, z, z],
        [p["Mu"], p["Mv"], p["Mw"], z, p["Mq"], z, z, z, z, z, z, z],
        [z, p["Nv"], p["Nw"], p["Np"], z, p["Nr"], z, z, z, z, z, z],
        [z, z, z, 1.0 + z, z, z, z, z, z, z, z, z],
        [z, z, z, z, 1.0 + z, z, z, z, z, z, z, z],
        [z, z, z, z, z, 1.0 + z, z, z, z, z, z, z],
        [1.0 + z, z, z, z, z, z, z, z, z, z, z, z],
        [z, 1.0 + z, z, z, z, z, z, z, V0 + z, z, z, z],
        [z, z, -1.0 + z, z, z, z, z, V0 + z, z, z, z, z],
    ]
    return jnp.stack([jnp.stack(r) for r in rows])


def _sixdof_G(p):
    import jax.numpy as jnp
    z = jnp.zeros(())
    rows = [[p["Xde"], z, z, p["Xdt"]], [z, p["Yda"], p["Ydr"], z], [p["Zde"], z, z, z],
            [z, p["Lda"], p["Ldr"], p["Ldt"]], [p["Mde"], z, z, p["Mdt"]], [z, p["Nda"], p["Ndr"], z]]
    rows += [[z, z, z, z]] * 6
    return jnp.stack([jnp.stack(r) for r in rows])


def sixdof_model() -> pj.LinearModel:
    """12 states, 4 inputs, every state measured; 33 derivatives, all free."""
    return pj.LinearModel(SIXDOF_STATES, SIXDOF_INPUTS, SIXDOF_STATES, dict(SIXDOF_TRUTH),
                          F=_sixdof_F, G=_sixdof_G, name="linearised 6-DoF (12 states)")


def sixdof_maneuvers(n_maneuvers: int = 4, n: int = 1250, dt: float = 0.02, seed: int = 0):
    """Noisy data of several maneuvers (elevator, aileron, rudder, throttle multisteps in turn)."""
    rng = np.random.default_rng(seed)
    model = sixdof_model()
    t = np.arange(n) * dt
    out = []
    for k in range(n_maneuvers):
        U = {c: np.zeros(n) for c in SIXDOF_INPUTS}
        U[SIXDOF_INPUTS[k % 4]] = examples.multistep_3211(t, t_start=1.0, unit=1.0, amplitude=0.02)
        U[SIXDOF_INPUTS[(k + 1) % 4]] += examples.multistep_3211(t, t_start=8.0, unit=0.7, amplitude=-0.01)
        blank = pj.Maneuver(t, U, {s: np.zeros(n) for s in SIXDOF_STATES}, name=f"m{k}")
        sim = pj.simulate(model, blank)
        scale = np.maximum(np.abs(sim.states).max(axis=0), 1e-3)
        Y = {s: sim.state(s) + 0.01 * scale[i] * rng.standard_normal(n) for i, s in enumerate(SIXDOF_STATES)}
        out.append(pj.Maneuver(t, U, Y, name=f"m{k}"))
    return out


def sixdof_start(offset: float = 0.2) -> dict:
    """Start values off the truth by +-offset (relative), alternately."""
    return {k: v * (1.0 + offset if i % 2 else 1.0 - offset) for i, (k, v) in enumerate(SIXDOF_TRUTH.items())}


# -- a stable fighter: the fighter's equations with a stable pitch moment (the quick runs' case) --
STABLE_FIGHTER_TRUTH = {**UNSTABLE_TRUTH, "Ma": -24.0}  # short period about 5 rad/s, damping 0.27


def stable_fighter_model(key=None) -> pj.LinearModel:
    """The unstable fighter's linear equations (alpha, q, theta; canard eta) with Ma < 0.

    Parameter values are data, so without ``key`` this model has the programs of
    :func:`unstable_model` (the --quick runs share them); a ``key`` gives it programs of its
    own (a benchmark that counts the programs it traces).
    """
    return pj.LinearModel(examples.STATES, ("eta",), examples.STATES, dict(STABLE_FIGHTER_TRUTH),
                          F=[["Za", 1.0, 0.0], ["Ma", "Mq", 0.0], [0.0, 1.0, 0.0]],
                          G=[["Zeta"], ["Meta"], [0.0]], name="stable fighter (linear)", key=key)


def stable_fighter_maneuver(n=N_PAPER, dt=DT, amplitude=0.02, seed=0) -> pj.Maneuver:
    """Open-loop 3211 canard data of the stable fighter with the unstable fighter's noise.

    Simulated in NumPy (RK4 at the sample rate, the input linear between samples, as the
    estimator integrates), so building it compiles nothing.
    """
    t = np.arange(n) * dt
    eta = examples.multistep_3211(t, t_start=0.2, unit=0.3, amplitude=amplitude)
    p = STABLE_FIGHTER_TRUTH
    F = np.array([[p["Za"], 1.0, 0.0], [p["Ma"], p["Mq"], 0.0], [0.0, 1.0, 0.0]])
    G = np.array([p["Zeta"], p["Meta"], 0.0])
    X = np.zeros((n, 3))
    x = X[0]
    for k in range(n - 1):
        um = 0.5 * (eta[k] + eta[k + 1])
        k1 = F @ x + G * eta[k]
        k2 = F @ (x + 0.5 * dt * k1) + G * um
        k3 = F @ (x + 0.5 * dt * k2) + G * um
        k4 = F @ (x + dt * k3) + G * eta[k + 1]
        x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        X[k + 1] = x
    rng = np.random.default_rng(seed)
    outputs = {s: X[:, i] + UNSTABLE_NOISE[s] * rng.standard_normal(n) for i, s in enumerate(examples.STATES)}
    return pj.Maneuver(t, {"eta": eta}, outputs, name="3211 (stable)")


def stable_fighter_start() -> dict:
    """The unstable fighter's start offsets (60-125 %) on the stable truth."""
    return {k: STABLE_FIGHTER_TRUTH[k] * (1.0 + v / 100.0) for k, v in UNSTABLE_OFFSETS_PCT.items()}


# -- a short period with a sine: the cheapest nonlinear case (the --quick runs that compile from cold) --
SHORT_PERIOD_STATES = ("alpha", "q")
SHORT_PERIOD_TRUTH = {"Za": -1.2, "Zeta": -0.15, "Ma": -24.0, "Mq": -1.5, "Meta": 12.0}  # the stable fighter's


def short_period_state_fn(x, u, p, xp=None):
    """alpha' = Za alpha + q + Zeta eta,  q' = Ma sin(alpha) + Mq q + Meta eta.

    The sine in one equation only: a program holds one sine per evaluation of the equations
    (a sine in both rows is evaluated twice where the rows are decoupled)."""
    import jax.numpy as jnp

    xp = jnp if xp is None else xp
    return xp.stack([p["Za"] * x[0] + x[1] + p["Zeta"] * u[0],
                     p["Ma"] * xp.sin(x[0]) + p["Mq"] * x[1] + p["Meta"] * u[0]])


def short_period_output_fn(x, u, p, xp=None):
    import jax.numpy as jnp

    xp = jnp if xp is None else xp
    return xp.stack([x[0], x[1]])


def short_period_model(key=None, linear=False, name=None):
    """Two states (alpha, q), one input (eta), both measured; 5 derivatives, all free.

    ``linear`` False: the equations above (one ``sin(alpha)``: a program with sines);
    True: their linearisation as a :class:`ped_jax.LinearModel`.  ``key`` as for
    :func:`stable_fighter_model`.
    """
    if linear:
        return pj.LinearModel(SHORT_PERIOD_STATES, ("eta",), SHORT_PERIOD_STATES, dict(SHORT_PERIOD_TRUTH),
                              F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zeta"], ["Meta"]],
                              name=name or "short period (linear)", key=key)
    params = {k: pj.Parameter(v) for k, v in SHORT_PERIOD_TRUTH.items()}
    return pj.Model(SHORT_PERIOD_STATES, ("eta",), SHORT_PERIOD_STATES, short_period_state_fn,
                    short_period_output_fn, params, name=name or "short period, sin(alpha)", key=key)


def short_period_maneuver(n=120, dt=0.025, amplitude=0.05, seed=0, linear=False, name="3211") -> pj.Maneuver:
    """A 3211 canard maneuver of the short period (nonlinear unless ``linear``) with the fighter's
    noise, simulated in NumPy (RK4 at the sample rate, the input linear between samples, as the
    estimator integrates): building it compiles nothing."""
    t = np.arange(n) * dt
    unit = min(0.3, t[-1] / 8.5)
    eta = examples.multistep_3211(t, t_start=0.7 * unit, unit=unit, amplitude=amplitude)
    p = SHORT_PERIOD_TRUTH
    sin = (lambda a: a) if linear else math.sin

    def f(x, u):
        return np.array([p["Za"] * x[0] + x[1] + p["Zeta"] * u, p["Ma"] * sin(x[0]) + p["Mq"] * x[1] + p["Meta"] * u])

    X = np.zeros((n, 2))
    x = X[0]
    for k in range(n - 1):
        um = 0.5 * (eta[k] + eta[k + 1])
        k1 = f(x, eta[k])
        k2 = f(x + 0.5 * dt * k1, um)
        k3 = f(x + 0.5 * dt * k2, um)
        k4 = f(x + dt * k3, eta[k + 1])
        x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        X[k + 1] = x
    rng = np.random.default_rng(seed)
    outputs = {s: X[:, i] + UNSTABLE_NOISE[s] * rng.standard_normal(n) for i, s in enumerate(SHORT_PERIOD_STATES)}
    return pj.Maneuver(t, {"eta": eta}, outputs, name=name)


def short_period_start() -> dict:
    """The unstable fighter's start offsets (60-125 %) on the short period's truth."""
    return {k: SHORT_PERIOD_TRUTH[k] * (1.0 + v / 100.0) for k, v in UNSTABLE_OFFSETS_PCT.items()}
