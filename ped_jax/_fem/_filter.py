"""The steady-state Kalman filter of the filter error method.

For x' = f(x, u, θ) + F w, y = g(x, u, θ) + v (w unit white, v ~ N(0, R)):
the model is linearised at a maneuver's first sample (its trim), discretised
over the sample interval (Φ = exp(AΔt), Q_d by Van Loan), the discrete Riccati
equation solved for the prediction covariance P by a doubling algorithm, and the
model's own equations predict between samples (the estimator's RK step) while
the gain K = P Cᵀ G⁻¹ corrects at each sample with the innovation ν = z - ŷ.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .._model._integrate import integrator_step
from .._model._model import Model
from .._types import Array, Bool, Float

DOUBLINGS = 40
"""Doubling steps: each squares the horizon, so 40 cover 2^40 samples (it converges quadratically)."""
RICCATI_TOL = 1e-8
"""The Riccati solution is accepted when its equation holds to this, relative to |P| + |Q_d|."""


class Filter(eqx.Module):
    """One maneuver's steady-state filter at the current parameters."""

    Phi: Float[Array, "nx nx"]
    C: Float[Array, "ny nx"]
    P: Float[Array, "nx nx"]  # prediction (a priori) covariance
    G: Float[Array, "ny ny"]  # innovation covariance C P Cᵀ + R
    K: Float[Array, "nx ny"]
    riccati_error: Float[Array, ""]
    spectral_radius: Float[Array, ""]  # of the filter's error dynamics Φ (I - K C)
    ok: Bool[Array, ""]


def _solve(A, B):
    """A⁻¹ B (LU); a singular A gives non-finite values, which the checks below catch."""
    return jnp.linalg.solve(A, B)


def discretise(A, Q, h):
    """(Φ, Q_d) for x' = A x + w, E[w wᵀ] = Q δ, over a step h (Van Loan, 1978).

    exp([[-A, Q], [0, Aᵀ]] h) = [[., Φ⁻¹ Q_d], [0, Φᵀ]], so Φ and Q_d = Φ (Φ⁻¹ Q_d).
    """
    n = A.shape[0]
    M = jnp.block([[-A, Q], [jnp.zeros((n, n)), A.T]]) * h
    E = jax.scipy.linalg.expm(M)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


@jax.custom_jvp
def dare(Phi, C, Qd, R):
    """P = Φ P Φᵀ - Φ P Cᵀ (C P Cᵀ + R)⁻¹ C P Φᵀ + Q_d by the structure-preserving doubling algorithm.

    The filter equation is the control one for (Φᵀ, Cᵀ); with A₀ = Φᵀ, G₀ = Cᵀ R⁻¹ C,
    H₀ = Q_d and W = I + G H: A ← A W⁻¹ A, G ← G + A W⁻¹ G Aᵀ, H ← H + Aᵀ H W⁻¹ A;
    H → P quadratically (Chu, Fan & Lin 2005).  Differentiated implicitly (:func:`_dare_jvp`).
    R is diagonal (the measurement noise is white per channel), so R⁻¹ C is a division.
    """
    n = Phi.shape[0]
    eye = jnp.eye(n)
    G0 = C.T @ (C / jnp.diagonal(R)[:, None])  # R is diagonal

    def body(_, s):
        A, Gm, H = s
        W = eye + Gm @ H
        WiAG = _solve(W, jnp.concatenate([A, Gm], axis=1))  # one factorisation of W for both
        WiA, WiG = WiAG[:, :n], WiAG[:, n:]
        G1 = Gm + A @ WiG @ A.T
        H1 = H + A.T @ H @ WiA
        return A @ WiA, 0.5 * (G1 + G1.T), 0.5 * (H1 + H1.T)

    return jax.lax.fori_loop(0, DOUBLINGS, body, (Phi.T, 0.5 * (G0 + G0.T), Qd))[2]


@dare.defjvp
def _dare_jvp(primals, tangents):
    """The tangent of the Riccati solution from the equation itself, not from the iteration.

    With S = C P Cᵀ + R, K̃ = P Cᵀ S⁻¹, A = I - K̃ C, P⁺ = A P and Φ_c = Φ A, the
    derivative of P = Φ P⁺ Φᵀ + Q_d is the Stein equation dP = Φ_c dP Φ_cᵀ + E,
    E = dΦ P⁺ Φᵀ + Φ P⁺ dΦᵀ + Φ (K̃ dR K̃ᵀ - A P dCᵀ K̃ᵀ - K̃ dC P Aᵀ) Φᵀ + dQ_d,
    solved as (I - Φ_c ⊗ Φ_c) vec dP = vec E (Φ_c is stable where the filter is).
    """
    Phi, C, Qd, R = primals
    dPhi, dC, dQd, dR = tangents
    P = dare(Phi, C, Qd, R)
    n = P.shape[0]
    S = C @ P @ C.T + R
    Kt = _solve(S, C @ P).T
    A = jnp.eye(n) - Kt @ C
    Pp = A @ P
    inner = Kt @ dR @ Kt.T - A @ P @ dC.T @ Kt.T - Kt @ dC @ P @ A.T
    E = dPhi @ Pp @ Phi.T + Phi @ Pp @ dPhi.T + Phi @ inner @ Phi.T + dQd
    Phic = Phi @ A
    dP = _solve(jnp.eye(n * n) - jnp.kron(Phic, Phic), E.reshape(-1)).reshape(n, n)
    return P, 0.5 * (dP + dP.T)


def riccati(Phi, C, Qd, R):
    """The Riccati solution P (:func:`dare`) and the relative residual of its equation."""
    P = dare(Phi, C, Qd, R)
    P0, Phi0, C0, Qd0, R0 = (jax.lax.stop_gradient(a) for a in (P, Phi, C, Qd, R))  # a check only
    S = C0 @ P0 @ C0.T + R0
    rhs = Phi0 @ P0 @ Phi0.T - Phi0 @ P0 @ C0.T @ _solve(S, C0 @ P0 @ Phi0.T) + Qd0
    err = jnp.max(jnp.abs(rhs - P0)) / (jnp.max(jnp.abs(P0)) + jnp.max(jnp.abs(Qd0)) + 1e-300)
    return P, jnp.where(jnp.isfinite(err), err, jnp.inf)


SQUARINGS = 40
"""ρ(M) = lim ‖M^k‖^(1/k), taken at k = 2^40 by repeated, normalised squaring."""


def spectral_radius(M):
    """ρ(M) from the norms of its powers (Gelfand), not from an eigenvalue decomposition.

    No LAPACK call: under vmap jaxlib runs batched eigenvalue kernels on XLA's thread pool, where
    they have corrupted the heap (jax-ml/jax#39292).  The error of the limit is about
    ln(cond) / 2^40, far below the checks' needs.
    """
    def body(_, c):
        A, log_scale = c
        A = A @ A
        n = jnp.max(jnp.abs(A))
        n = jnp.where(n > 0, n, 1.0)
        return A / n, 2.0 * log_scale + jnp.log(n)

    n0 = jnp.max(jnp.abs(M))
    n0 = jnp.where(n0 > 0, n0, 1.0)
    A, log_scale = jax.lax.fori_loop(0, SQUARINGS, body, (M / n0, jnp.log(n0)))
    rho = jnp.exp((log_scale + jnp.log(jnp.max(jnp.abs(A)))) / 2.0 ** SQUARINGS)
    return jnp.where(jnp.isfinite(rho), rho, jnp.inf)


def _positive_definite(G):
    """G = L Lᵀ exists (a Cholesky factor with a positive, finite diagonal)."""
    d = jnp.diagonal(jnp.linalg.cholesky(G))
    return jnp.all(jnp.isfinite(d) & (d > 0))


def steady_filter(model: Model, p, F, R, x0, u0, h) -> Filter:
    """The steady-state gain from the model linearised at (x0, u0) by forward mode."""
    A = jax.jacfwd(lambda x: jnp.asarray(model.state_fn(x, u0, p)))(x0)
    C = jax.jacfwd(lambda x: jnp.asarray(model.output_fn(x, u0, p)))(x0)
    Phi, Qd = discretise(A, F @ F.T, h)
    P, err = riccati(Phi, C, Qd, R)
    G = C @ P @ C.T + R
    G = 0.5 * (G + G.T)
    K = _solve(G, C @ P).T  # P Cᵀ G⁻¹ (G symmetric)
    closed = jax.lax.stop_gradient(Phi @ (jnp.eye(A.shape[0]) - K @ C))  # a check, not differentiated
    rho = spectral_radius(closed)
    finite = jnp.all(jnp.isfinite(K)) & jnp.all(jnp.isfinite(G))
    # diag(KC) <= 1: a correction may not overshoot its measurement (the classical constraint).
    kc = jnp.max(jnp.diagonal(jax.lax.stop_gradient(K @ C)), initial=0.0)
    ok = finite & (err <= RICCATI_TOL) & (rho < 1.0) & _positive_definite(G) & (kc <= 1.0)
    return Filter(Phi, C, P, G, K, err, jnp.where(jnp.isfinite(rho), rho, jnp.inf), ok)


def innovations(model: Model, method: str, p, K, x0, U, Z, h, out_bias=0.0, state_bias=0.0):
    """ν_k = z_k - g(x̃_k, u_k) - b_y, x̂_k = x̃_k + K ν_k, x̃_{k+1} = RK step of f + b_x from x̂_k.

    The prediction is the estimator's own integrator step (u linear over the interval);
    with K = 0 it is the output error method's simulation.  ``out_bias`` b_y and
    ``state_bias`` b_x: the maneuver's output and state-equation biases (zero: none).
    Returns ν (N, ny), the predicted states x̃ (N, nx), and whether every value stayed finite.
    """
    def f(x, y, u):
        return jnp.asarray(model.state_fn(x, u, p)) + state_bias

    def body(x_pred, xs):
        u0, u1, z = xs
        nu = z - jnp.asarray(model.output_fn(x_pred, u0, p)) - out_bias
        x_corr = x_pred + K @ nu
        x_next = integrator_step(method, f, x_corr, h, u0, u1, x_corr, x_corr)
        return x_next, (nu, x_pred)

    U1 = jnp.concatenate([U[1:], U[-1:]])
    _, (nus, X) = jax.lax.scan(body, x0, (U, U1, Z))
    finite = jnp.all(jnp.isfinite(nus)) & jnp.all(jnp.isfinite(X))
    return jnp.where(jnp.isfinite(nus), nus, 0.0), X, finite
