"""The filter error method's likelihood: innovations, their cost, gradient and Fisher information.

The parameters Θ = [θ, F, diag R] (model parameters, process-noise entries,
measurement-noise variances) enter the innovation likelihood

    L(Θ) = ½ Σ_m [Σ_k ν_kᵀ G_m⁻¹ ν_k + N_m ln det G_m],   G_m = C P(Θ) Cᵀ + R.

Both ν and G depend on Θ (through the gain), so the step is Fisher scoring on the
stacked residuals

    r₁ = L⁻¹ ν_k (G = L Lᵀ held),   r₂ = √(N/2) vec(L⁻¹ S Lᵀ⁻¹ - I),  S = (1/N) Σ ν νᵀ,

whose Jacobians L⁻¹ ∂ν and -√(N/2) vec(L⁻¹ ∂G Lᵀ⁻¹) give rᵀJ = ∂L/∂Θ exactly and
JᵀJ = Σ ∂νᵀ G⁻¹ ∂ν + (N/2) tr(G⁻¹ ∂G G⁻¹ ∂G): the Fisher information of the
innovations, which also gives the Cramér-Rao bounds.  With F = 0 the gain is 0,
G = R does not depend on θ, and the θ part of the step is the output error method's.
The derivatives pass forward through the fixed number of doubling steps (not
implicit differentiation): the tangents converge with the iterates.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Hashable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._model._model import Model
from .._oem._problem import Transform
from .._types import Array
from ._extended import extended_innovations
from ._filter import Filter, innovations, steady_filter


@dataclasses.dataclass(frozen=True)
class Spec:
    """The static structure of a filter error problem (the jit cache key)."""

    model: Model = dataclasses.field(compare=False, hash=False, repr=False)
    model_key: Hashable
    free: tuple[str, ...]  # model parameters, then F entries, then R_<output> entries
    fixed: tuple[str, ...]
    kinds: tuple[int, ...]
    noisy: tuple[str, ...]  # the states with a process-noise entry, in state order
    method: str
    off_diagonal: tuple[tuple[str, int, int], ...] = ()  # a full F: (name, row, column) below the diagonal
    form: str = "steady-state"  # or "extended": the time-varying filter (:mod:`ped_jax._fem._extended`)
    n_extra: int = 0  # free per-maneuver parameters (initial states, biases), after ``free`` in θ
    maneuver_free: tuple[str, ...] = dataclasses.field(default=(), compare=False, hash=False)  # their names

    @property
    def names(self) -> tuple[str, ...]:
        """The names of θ's entries, in order: ``free``, then the qualified per-maneuver ones."""
        return self.free + self.maneuver_free

    def split(self, theta, fixed_values):
        """(model parameter dict, F (nx, nx), diagonal of R) from the free and fixed vectors."""
        v = {n: theta[i] for i, n in enumerate(self.free)}
        v.update({n: fixed_values[i] for i, n in enumerate(self.fixed)})
        p = {n: v[n] for n in self.model.parameter_names}
        F = jnp.diag(jnp.stack([v[f"F_{s}"] if s in self.noisy else jnp.zeros(()) for s in self.model.states]))
        for name, i, j in self.off_diagonal:
            F = F.at[i, j].set(v[name])
        Rd = jnp.stack([v[f"R_{o}"] for o in self.model.outputs])
        return p, F, Rd


class Run(NamedTuple):
    """One maneuver's filter at θ: the steady-state filter at trim (the extended form's start and
    checks), the innovations ν, their covariance G (per sample in the extended form), finiteness."""

    filter: Filter
    nu: Array
    G: Array
    finite: Array


def _run(spec: Spec, theta, fixed_values, data) -> list[Run]:
    """Per maneuver: the filter, the innovations, their covariance and their finiteness."""
    p, F, Rd = spec.split(theta, fixed_values)
    out = []
    for d in data:
        x0, out_bias, state_bias = d.pick(theta)  # the maneuver's initial state and biases, free or fixed
        flt = steady_filter(spec.model, p, F, jnp.diag(Rd), x0, d.U[0], d.h)
        if spec.form == "extended":
            nu, G, kc, finite = extended_innovations(spec.model, spec.method, p, F, jnp.diag(Rd), flt.P,
                                                     x0, d.U, d.Z, d.h, out_bias, state_bias)
            out.append(Run(flt, nu, G, finite & (kc <= 1.0)))
        else:
            nu, _, finite = innovations(spec.model, spec.method, p, flt.K, x0, d.U, d.Z, d.h, out_bias, state_bias)
            out.append(Run(flt, nu, flt.G, finite))
    return out


def ml_cost(nus, Gs):
    """½ Σ_m Σ_k [ν_kᵀG⁻¹ν_k + ln det G] (without 2π); G per maneuver, or per sample (N, ny, ny)."""
    total = 0.0
    for nu, G in zip(nus, Gs):
        L = jnp.linalg.cholesky(G)
        if G.ndim == 3:
            w = jax.scipy.linalg.solve_triangular(L, nu[..., None], lower=True)
            logdet = jnp.sum(jnp.log(jnp.diagonal(L, axis1=-2, axis2=-1)))
        else:
            w = jax.scipy.linalg.solve_triangular(L, nu.T, lower=True)
            logdet = nu.shape[0] * jnp.sum(jnp.log(jnp.diagonal(L)))
        total = total + 0.5 * jnp.sum(w * w) + logdet
    return total


def _cost(runs) -> tuple[Array, Array]:
    """The cost of the runs (inf where the filter is unusable) and whether it is usable."""
    ok = usable(runs)
    cost = ml_cost([r.nu for r in runs], [r.G for r in runs])
    return jnp.where(ok & jnp.isfinite(cost), cost, jnp.inf), ok


def evaluate(spec: Spec, tr: Transform, z, fixed_values, data):
    """At z: innovations, filters, the cost and whether everything is usable (no derivatives)."""
    runs = _run(spec, tr.theta(spec.kinds, z), fixed_values, data)
    cost, ok = _cost(runs)
    return [r.nu for r in runs], [r.filter for r in runs], cost, ok, [r.finite for r in runs]


def usable(runs) -> Array:
    return jnp.all(jnp.stack([r.filter.ok & r.finite for r in runs]))


def _stacked(nus, Gs, Jnu, JG):
    """The scoring residuals r = [r₁; r₂] and their Jacobian in θ (see the module text)."""
    rs, Js = [], []
    for nu, G, Jn, Jg in zip(nus, Gs, Jnu, JG):
        N, ny = nu.shape
        if G.ndim == 3:
            r, J = _stacked_per_sample(nu, G, Jn, Jg)
            rs.append(r)
            Js.append(J)
            continue
        L = jnp.linalg.cholesky(G)
        Li = jax.scipy.linalg.solve_triangular(L, jnp.eye(ny), lower=True)
        S = nu.T @ nu / N
        c = jnp.sqrt(N / 2.0)
        rs += [(nu @ Li.T).ravel(), c * (Li @ S @ Li.T - jnp.eye(ny)).ravel()]
        Js += [jnp.einsum("ij,njk->nik", Li, Jn).reshape(N * ny, -1),
               -c * jnp.einsum("ij,jlk,ml->imk", Li, Jg, Li).reshape(ny * ny, -1)]
    return jnp.concatenate(rs), jnp.concatenate(Js)


def _stacked_per_sample(nu, G, Jn, Jg):
    """The scoring residuals with a covariance G_k per sample: L_k⁻¹ν_k and (1/√2) vec(L_k⁻¹ν_kν_kᵀL_k⁻ᵀ - I)."""
    N, ny = nu.shape
    L = jnp.linalg.cholesky(G)
    Li = jax.scipy.linalg.solve_triangular(L, jnp.broadcast_to(jnp.eye(ny), G.shape), lower=True)
    w = jnp.einsum("kij,kj->ki", Li, nu)
    c = jnp.sqrt(0.5)
    r2 = c * (w[:, :, None] * w[:, None, :] - jnp.eye(ny)[None])
    J1 = jnp.einsum("kij,kjp->kip", Li, Jn)
    J2 = -c * jnp.einsum("kij,kjlp,kml->kimp", Li, Jg, Li)
    return (jnp.concatenate([w.ravel(), r2.ravel()]),
            jnp.concatenate([J1.reshape(N * ny, -1), J2.reshape(N * ny * ny, -1)]))


def information(spec: Spec, tr: Transform, z, fixed_values, data):
    """At z: the gradient of the cost in z, the Fisher information in z and in θ, and the runs.

    One forward-mode pass (jacfwd) through the Riccati solution, the gain and the
    prediction scan gives ∂ν and ∂G; the scoring residuals' Jacobian J gives both
    the exact gradient Jᵀr and the information JᵀJ.  The runs: per maneuver
    (filter, innovations, finite), as :func:`evaluate` has them.
    """
    theta = tr.theta(spec.kinds, z)

    def nu_and_G(th):
        runs = _run(spec, th, fixed_values, data)
        return ([r.nu for r in runs], [r.G for r in runs]), runs

    (Jnu, JG), runs = jax.jacfwd(nu_and_G, has_aux=True)(theta)
    r, J_theta = _stacked([r.nu for r in runs], [r.G for r in runs], Jnu, JG)
    r, J_theta = jnp.where(jnp.isfinite(r), r, 0.0), jnp.where(jnp.isfinite(J_theta), J_theta, 0.0)
    J_z = J_theta * tr.slope(spec.kinds, z)[None, :]
    return J_z.T @ r, J_z.T @ J_z, J_theta.T @ J_theta, runs


class AtPoint(NamedTuple):
    """What the result reads at a point: the Fisher information in θ and, per maneuver, the
    innovations, the filter and whether the innovations stayed finite."""

    information: Array
    innovations: list
    filters: list
    finite: list


def scoring_pass(spec: Spec, tr: Transform, z, fixed_values, data):
    """At z, in one forward pass: the cost (:func:`evaluate`'s), its gradient and the Fisher
    information in z, and the :class:`AtPoint`.

    The filter's values are the primal part of the pass that differentiates it, so one
    pass serves both the step control (the cost at a trial point) and the next step.
    """
    g, M_z, M, runs = information(spec, tr, z, fixed_values, data)
    cost, _ = _cost(runs)
    return cost, g, M_z, AtPoint(M, [r.nu for r in runs], [r.filter for r in runs], [r.finite for r in runs])
