"""The output error method: optimistix steps on θ, relaxed R between them.

One OEM iteration evaluates the model at the next point, sets R = (1/N) Σ e eᵀ
there, and lets the optimistix solver take its step with residuals weighted by
R^-1/2.  The solver (Gauss-Newton or Levenberg-Marquardt) is optimistix's, the
Jacobian is forward mode through the scan (``jax.linearize``), and the whole
stage runs inside one ``lax.while_loop``, so it is jittable and vmappable.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

from ._coupling import Coupling
from ._problem import (
    ManeuverData, Structure, Transform, noise_covariance, residuals, weighted, weighting,
)
from ._structured import jacobian_theta, structured_residual
from ._types import Array, Bool, Float, Int

logger = logging.getLogger("ped_jax")
SOLVERS = ("gauss-newton", "levenberg-marquardt")

# Stage status codes (mapped to ped_jax.Status by the results module).
CONVERGED, MAX_ITERATIONS, DIVERGED, SINGULAR, SKIPPED = 0, 1, 2, 3, 4
_OPTIONS = {"jac": "fwd"}
_TAGS = frozenset()


def make_solver(name: str):
    """The optimistix least-squares solver for ``name``."""
    if name == "gauss-newton":
        return optx.GaussNewton(rtol=0.0, atol=0.0, linear_solver=lx.SVD())
    if name == "levenberg-marquardt":
        return optx.LevenbergMarquardt(rtol=0.0, atol=0.0, linear_solver=lx.QR())
    raise ValueError(f"method: {name!r} is not one of {list(SOLVERS)}")


class Settings(eqx.Module):
    """Convergence settings of the OEM iterations."""

    rtol: float = eqx.field(static=True, default=1e-6)
    """Converged when every free parameter changes by less than rtol relative."""
    cost_tol: float = eqx.field(static=True, default=1e-10)
    """... or when the ML cost changes by less than cost_tol * (1 + |cost|)."""
    max_rejections: int = eqx.field(static=True, default=20)
    """Levenberg-Marquardt: rejected trial steps allowed on top of the iterations."""
    progress: bool = eqx.field(static=True, default=False)
    """Log each iteration to the 'ped_jax' logger as it happens."""


class StageOut(eqx.Module):
    """What one coupling stage returns: arrays only (vmappable)."""

    z: Float[Array, " n"]
    R: Float[Array, "M ny ny"]
    status: Int[Array, ""]
    iterations: Int[Array, ""]
    theta: Float[Array, "k n"]
    cost: Float[Array, " k"]
    det_R: Float[Array, " k"]
    step_norm: Float[Array, " k"]
    div_maneuver: Bool[Array, " M"]
    div_sample: Int[Array, " M"]
    div_state: Int[Array, " M"]


def ml_cost(es, W, R):
    """Negative log-likelihood Σ_m [1/2 Σ eᵀR⁻¹e + N_m/2 ln det R_m] (without 2π)."""
    r = weighted(es, W)
    return 0.5 * jnp.sum(r * r) + 0.5 * sum(e.shape[0] * jnp.linalg.slogdet(R[m])[1] for m, e in enumerate(es))


def mean_det(es, R):
    """det R; per maneuver, the sample-weighted geometric mean of the det R_m."""
    N = sum(e.shape[0] for e in es)
    return jnp.exp(sum(e.shape[0] * jnp.linalg.slogdet(R[m])[1] for m, e in enumerate(es)) / N)


def run_stage(
    struct: Structure,
    coupling: Coupling,
    solver_name: str,
    settings: Settings,
    n_iter: int,
    z0: Float[Array, " n"],
    fixed: Float[Array, " m"],
    tr: Transform,
    data: Sequence[ManeuverData],
    floor: Float[Array, " ny"],
    active: Bool[Array, ""],
) -> StageOut:
    """Up to ``n_iter`` OEM iterations with one coupling, from ``z0``."""
    solver = make_solver(solver_name)
    is_gn = solver_name == "gauss-newton"
    M, nf = len(data), struct.n_free

    def errors(z):
        return residuals(struct, coupling, tr.theta(struct.kinds, z), fixed, data)

    structured = structured_residual(struct, coupling) if struct.jacobian == "structured" else None

    def fn(z, W):
        if structured is not None:  # same values, Jacobian by structured forward sensitivities
            return structured(z, W, tr, fixed, data), None
        es, _ = errors(z)
        return weighted(es, W), None

    ny = len(struct.model.outputs)
    R0 = jnp.broadcast_to(jnp.eye(ny), (M, ny, ny))
    f_struct, aux_struct = jax.eval_shape(fn, z0, R0)
    state0 = solver.init(fn, z0, R0, _OPTIONS, f_struct, aux_struct, _TAGS)
    dyn0, static = eqx.partition(state0, eqx.is_array)
    e_struct = jax.eval_shape(lambda z: errors(z)[0], z0)

    k_rows = n_iter + 1
    carry0 = dict(
        z=z0, dyn=dyn0, e_acc=[jnp.zeros(s.shape) for s in e_struct], R=R0,
        k=jnp.array(0), n_acc=jnp.array(0), done=~active,
        status=jnp.where(active, MAX_ITERATIONS, SKIPPED),
        theta=jnp.full((k_rows, nf), jnp.nan), cost=jnp.full(k_rows, jnp.nan),
        det_R=jnp.full(k_rows, jnp.nan), step_norm=jnp.full(k_rows, jnp.nan),
        div_m=jnp.zeros(M, bool), div_s=jnp.zeros(M, int), div_x=jnp.full(M, -1),
    )

    def body(c):
        state = eqx.combine(c["dyn"], static)
        y_eval = state.y_eval
        es, divs = errors(y_eval)
        R = noise_covariance(struct, es, floor)
        W = weighting(struct, R)
        cost = ml_cost(es, W, R)
        div_m = jnp.stack([d.diverged for d in divs])
        diverged = jnp.any(div_m)
        first = c["n_acc"] == 0
        stop = diverged & (first | is_gn)

        def step(dyn):
            st = eqx.combine(dyn, static)
            # Re-weight the stored residual so LM compares costs under one R.
            st = eqx.tree_at(lambda s: s.f_info.residual, st, weighted(c["e_acc"], W))
            z_new, st, _ = solver.step(fn, c["z"], W, _OPTIONS, st, _TAGS)
            return z_new, eqx.partition(st, eqx.is_array)[0]

        z_new, dyn = jax.lax.cond(stop, lambda d: (c["z"], d), step, c["dyn"])
        n_acc_before = c["dyn"].num_accepted_steps
        accepted = ~stop & ((dyn.num_accepted_steps > n_acc_before) | first)
        failed = stop | (accepted & diverged)
        accept = accepted & ~failed

        theta = tr.theta(struct.kinds, y_eval)
        i = c["n_acc"]
        prev = c["theta"][jnp.maximum(i - 1, 0)]
        step_norm = jnp.where(first, 0.0, jnp.linalg.norm(theta - prev))
        det_R = mean_det(es, R)
        dtheta = jnp.max(jnp.abs(theta - prev) / jnp.maximum(jnp.abs(theta), 1e-300)) if nf else 0.0
        converged = accept & ~first & (
            (dtheta <= settings.rtol)
            | (jnp.abs(cost - c["cost"][jnp.maximum(i - 1, 0)]) <= settings.cost_tol * (1 + jnp.abs(cost)))
        )
        nonfinite = accept & ~jnp.all(jnp.isfinite(eqx.combine(dyn, static).y_eval))

        record = accept | (first & stop)  # a diverged start is recorded too

        def put(arr, v):
            return jnp.where(record, arr.at[i].set(v), arr)

        if settings.progress:
            jax.debug.callback(_progress, coupling.label, record, i, cost, det_R, step_norm, failed)
        n_acc = c["n_acc"] + record
        k = c["k"] + 1
        out_of_steps = (n_acc >= k_rows) | (k >= k_rows + (0 if is_gn else settings.max_rejections))
        status = jnp.select(
            [failed, converged, nonfinite, out_of_steps],
            [DIVERGED, CONVERGED, SINGULAR, MAX_ITERATIONS],
            c["status"],
        )
        return dict(
            z=jnp.where(accept, z_new, c["z"]), dyn=dyn,
            e_acc=[jnp.where(accept, a, b) for a, b in zip(es, c["e_acc"])],
            R=jnp.where(accept, R, c["R"]), k=k, n_acc=n_acc,
            done=failed | converged | nonfinite | out_of_steps, status=status,
            theta=put(c["theta"], theta), cost=put(c["cost"], cost),
            det_R=put(c["det_R"], det_R), step_norm=put(c["step_norm"], step_norm),
            div_m=jnp.where(failed, div_m, c["div_m"]),
            div_s=jnp.where(failed, jnp.stack([d.sample for d in divs]), c["div_s"]),
            div_x=jnp.where(failed, jnp.stack([d.state for d in divs]), c["div_x"]),
        )

    c = jax.lax.while_loop(lambda c: ~c["done"], body, carry0)
    return StageOut(
        z=c["z"], R=c["R"], status=c["status"], iterations=jnp.maximum(c["n_acc"] - 1, 0),
        theta=c["theta"], cost=c["cost"], det_R=c["det_R"], step_norm=c["step_norm"],
        div_maneuver=c["div_m"], div_sample=c["div_s"], div_state=c["div_x"],
    )


def _progress(label, record, i, cost, det_R, step, failed):
    if bool(record):
        logger.info("  %-14s iteration %2d  cost %14.6f  det R %11.4e  step %10.3e%s", label, int(i),
                    float(cost), float(det_R), float(step), "  DIVERGED" if bool(failed) else "")
    elif bool(failed):
        logger.info("  %-14s diverged", label)


def information(struct: Structure, coupling: Coupling, theta, fixed, data, R):
    """Fisher information Σ (∂ŷ/∂θ)ᵀ R⁻¹ (∂ŷ/∂θ), forward mode through the scan."""
    W = weighting(struct, R)

    def r(th):
        return weighted(residuals(struct, coupling, th, fixed, data)[0], W)

    if struct.jacobian == "structured":
        J = jacobian_theta(struct, coupling, theta, fixed, data, W)[1]
    else:
        J = jax.jacfwd(r)(theta)
    return J.T @ J


def covariance(M):
    """M⁻¹ by lineax (Cholesky of the scaled information matrix)."""
    d = jnp.sqrt(jnp.diag(M))
    s = jnp.where(d > 0, 1.0 / d, 0.0)
    Mn = M * s[:, None] * s[None, :]
    op = lx.MatrixLinearOperator(Mn, lx.positive_semidefinite_tag)
    solve = jax.vmap(lambda b: lx.linear_solve(op, b, lx.Cholesky(), throw=False).value)
    inv = solve(jnp.eye(M.shape[0])).T
    return inv * s[:, None] * s[None, :]
