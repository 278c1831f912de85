"""Forward-mode sensitivities against the paper's sensitivity equations (Eqs. 5, 6)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ped_jax as pj
from ped_jax._seam import integrate, prepare_problem
from helpers import PAPER_F, PAPER_STATES, multistep_3211

S4 = PAPER_STATES
# A stable 4x4 system (the paper's F would overflow nothing here, but keep it tame).
F_TRUE = PAPER_F - 3.0 * np.eye(4)
G_TRUE = np.array([[1.0, 0.0], [0.0, 0.5], [0.3, 0.0], [0.0, 0.2]])
NAMES = tuple(f"p{i}{j}" for i in range(4) for j in range(4))  # F's entries, row by row
COUPLINGS = {"coupled": pj.Coupling.coupled(S4), "decoupled": pj.Coupling.decoupled(S4),
             "x3 decoupled": pj.Coupling.decouple(S4, "x3")}


def _model():
    params = {n: float(F_TRUE[int(n[1]), int(n[2])]) for n in NAMES}
    F = [[f"p{i}{j}" for j in range(4)] for i in range(4)]
    return pj.LinearModel(S4, ("u1", "u2"), S4, params, F=F, G=G_TRUE.tolist())


def _maneuver(n=300, dt=0.01):
    t = np.arange(n) * dt
    u1 = multistep_3211(t, 0.2, 0.3, 1.0)
    u2 = np.sin(3 * t)
    # measured states: any smooth signals (they need not solve the model)
    y = {s: 0.1 * np.cos((k + 1) * t + k) for k, s in enumerate(S4)}
    return pj.Maneuver(t, {"u1": u1, "u2": u2}, y)


@functools.cache
def _prepared():
    return prepare_problem(_model(), [_maneuver()])


THETA0 = np.array([F_TRUE[int(n[1]), int(n[2])] for n in NAMES])


@functools.cache
def _simulation(coupling):
    """One compiled program per coupling: states and outputs at theta (all 16 entries of F) and
    their forward-mode derivatives in theta (jacfwd through the engine's own simulation)."""
    prep = _prepared()
    c = COUPLINGS[coupling]

    def run(theta):
        X, Y, _ = prep.simulate(c, dict(zip(NAMES, theta)))
        return X, Y

    return jax.jit(lambda theta: (run(theta), jax.jacfwd(run)(theta)))


def _fwd_sensitivity(coupling, name):
    (X, _), (dX, _) = _simulation(coupling)(THETA0)
    return np.asarray(dX)[..., NAMES.index(name)], np.asarray(X)


@jax.jit
def _integrate_sensitivity_equations(KO, i, j, d):
    """Integrate [x; dx/dpi_ij] with the same RK4: s' = (F∘KO) s + e_i (KO x + KOI y)_j."""
    KOI = 1.0 - KO
    F = jnp.asarray(F_TRUE)
    G = jnp.asarray(G_TRUE)
    e_i = (jnp.arange(4) == i).astype(jnp.float64)

    def f(z, yy, u):
        x, s = z[:4], z[4:]
        y = yy[:4]
        xdot = (F * KO) @ x + (F * KOI) @ y + G @ u
        sdot = (F * KO) @ s + e_i * (KO[i, j] * x[j] + KOI[i, j] * y[j])
        return jnp.concatenate([xdot, sdot])

    z0 = jnp.concatenate([d.x0, jnp.zeros(4)])
    Y = jnp.concatenate([d.Y, jnp.zeros_like(d.Y)], axis=1)
    inf = jnp.full(8, jnp.inf)
    Z, _ = integrate(f, z0, d.U, Y, d.h, inf, inf, "rk4")
    return Z[:, 4:], Z[:, :4]


def _analytic_sensitivity(coupling, d, i, j):
    """The paper's sensitivity equations (KO, i, j are data: one program for every case)."""
    ref, x = _integrate_sensitivity_equations(np.asarray(coupling.KO, np.float64), np.int64(i), np.int64(j), d)
    return np.asarray(ref), np.asarray(x)


@pytest.mark.parametrize("coupling", ["coupled", "decoupled", "x3 decoupled"])
@pytest.mark.parametrize("ij", [(0, 1), (2, 1), (3, 3)])
def test_forward_mode_equals_sensitivity_equations(coupling, ij):
    prep = _prepared()
    c = COUPLINGS[coupling]
    d = prep.data[0]
    name = f"p{ij[0]}{ij[1]}"
    sens, x = _fwd_sensitivity(coupling, name)
    ref, x_ref = _analytic_sensitivity(c, d, *ij)
    np.testing.assert_allclose(x, x_ref, rtol=1e-12, atol=1e-14)
    scale = np.abs(ref).max()
    assert scale > 0
    np.testing.assert_allclose(sens, ref, rtol=1e-8, atol=1e-8 * scale)
    if c.is_decoupled:
        # Eq. 6: a single equation; the other states do not move with pi_ij.
        others = [k for k in range(4) if k != ij[0]]
        assert np.all(sens[:, others] == 0.0)
    elif c.is_coupled and ij == (2, 1):
        # Eq. 5: the whole coupled system responds.
        assert np.all(np.abs(sens[-1]) > 0)


@pytest.mark.parametrize("coupling", ["coupled", "decoupled"])
def test_forward_mode_matches_central_differences(coupling):
    names = ["p01", "p10", "p22", "p32"]
    cols = [NAMES.index(n) for n in names]
    sim = _simulation(coupling)

    def outputs(theta):
        return np.asarray(sim(theta)[0][1]).ravel()

    dY = np.asarray(sim(THETA0)[1][1])
    J = dY.reshape(-1, len(NAMES))[:, cols]
    fd = np.empty_like(J)
    for k, col in enumerate(cols):
        h = 1e-5 * max(abs(float(THETA0[col])), 1.0)
        e = np.zeros(len(NAMES))
        e[col] = h
        fd[:, k] = (outputs(THETA0 + e) - outputs(THETA0 - e)) / (2 * h)
    np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-5 * np.abs(J).max())
