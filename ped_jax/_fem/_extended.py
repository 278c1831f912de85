"""The time-varying (extended) Kalman filter of the filter error method.

The model is linearised at every sample, about the filter's own estimate: C_k at
the prediction x̃_k (correction), A_k at the correction x̂_k (prediction of P over
the interval, Φ_k and Q_d,k by Van Loan).  The state is predicted by the model's
own RK step as in the steady-state form.  P starts at the steady-state solution
at trim, so for a linear model the two forms are the same filter.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._model._integrate import integrator_step
from .._model._model import Model
from ._filter import discretise


def value_and_jacfwd(fn, x):
    """fn(x) and its Jacobian from one forward pass, as :func:`jax.jacfwd` forms it (a jvp per
    basis vector, vmapped), its value kept: the equations are traced once, not twice."""
    pushfwd = lambda v: jax.jvp(fn, (x,), (v,))  # noqa: E731
    return jax.vmap(pushfwd, out_axes=(None, -1))(jnp.eye(x.shape[0], dtype=x.dtype))


def extended_innovations(model: Model, method: str, p, F, R, P0, x0, U, Z, h, out_bias=0.0, state_bias=0.0):
    """ν_k (N, ny), G_k = C_k P_k C_kᵀ + R (N, ny, ny), the largest diag(K_k C_k), and finiteness.

    ``out_bias``, ``state_bias``: the maneuver's output and state-equation biases (constants: they
    leave the linearisation as it is).

    Correction in Joseph form, P⁺ = (I - KC) P (I - KC)ᵀ + K R Kᵀ, which keeps P⁺
    symmetric and positive semi-definite in floating point.
    """
    nx = x0.shape[0]
    eye = jnp.eye(nx)
    Q = F @ F.T

    def f(x, y, u):
        return jnp.asarray(model.state_fn(x, u, p)) + state_bias

    def body(carry, xs):
        x_pred, P = carry
        u0, u1, z = xs
        y, C = value_and_jacfwd(lambda x: jnp.asarray(model.output_fn(x, u0, p)), x_pred)
        nu = z - y - out_bias
        G = C @ P @ C.T + R
        G = 0.5 * (G + G.T)
        K = jnp.linalg.solve(G, C @ P).T
        x_corr = x_pred + K @ nu
        IKC = eye - K @ C
        P_corr = IKC @ P @ IKC.T + K @ R @ K.T
        A = jax.jacfwd(lambda x: jnp.asarray(model.state_fn(x, u0, p)))(x_corr)
        Phi, Qd = discretise(A, Q, h)
        P_next = Phi @ P_corr @ Phi.T + Qd
        x_next = integrator_step(method, f, x_corr, h, u0, u1, x_corr, x_corr)
        kc = jnp.max(jnp.diagonal(jax.lax.stop_gradient(K @ C)), initial=0.0)
        return (x_next, 0.5 * (P_next + P_next.T)), (nu, G, kc)

    U1 = jnp.concatenate([U[1:], U[-1:]])
    _, (nus, Gs, kcs) = jax.lax.scan(body, (x0, P0), (U, U1, Z))
    finite = jnp.all(jnp.isfinite(nus)) & jnp.all(jnp.isfinite(Gs))
    safe_G = jnp.where(jnp.isfinite(Gs), Gs, jnp.broadcast_to(jnp.eye(Gs.shape[-1]), Gs.shape))
    return jnp.where(jnp.isfinite(nus), nus, 0.0), safe_G, jnp.max(kcs), finite
