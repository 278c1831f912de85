"""The whole estimation as one pure, jittable and vmappable program.

The coupling schedule is data: a loop over (padded) stages, each with its KO and
iteration count.  A stage whose simulation diverges falls back to the estimates
of the stage before it; the later stages are skipped.  At the end the
information matrix is formed at the kept stage's coupling and R.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ._oem import Divergences, History, Settings, Stage, covariance
from ._problem import Problem, Transform, noise_covariance, weighted, weighting
from ._residuals import coloured_information
from ._status import DIVERGED, SINGULAR, SKIPPED
from ._types import Array, Float, Int


class ScheduleData(eqx.Module):
    """The coupling schedule as arrays, padded to a bucket of stages."""

    KO: Float[Array, "S nx nx"]
    iterations: Int[Array, " S"]
    n_stages: Int[Array, ""]


class StageRecords(eqx.Module):
    """How each stage ended."""

    status: Int[Array, " S"]
    iterations: Int[Array, " S"]
    R: Float[Array, "S M ny ny"]
    div: Divergences


class Solution(eqx.Module):
    """What the program returns (arrays only, so that it vmaps)."""

    theta: Float[Array, " n"]
    final: Int[Array, ""]
    information: Float[Array, "n n"]
    cov: Float[Array, "n n"]
    coloured: Float[Array, "n n"]
    """The middle matrix of the coloured-residual sandwich (:mod:`ped_jax._residuals`)."""
    R: Float[Array, "M ny ny"]
    residuals: list
    stages: StageRecords
    history: History


# How often each program was traced (a Python side effect runs at trace time only).
TRACES = {"solve": 0, "solve_batch": 0}


def noise_floor(data):
    """The smallest variance R may take per output: far below any real sensor's."""
    Z = jnp.concatenate([d.Z for d in data])
    return (1e-9 * jnp.sqrt(jnp.mean(Z * Z, axis=0)) + 1e-150) ** 2


def solve(problem: Problem, method: str, capacity: int, settings: Settings, schedule: ScheduleData,
          z0, fixed, tr: Transform, data) -> Solution:
    """Run the schedule from z0; ``capacity`` rows of history (static)."""
    TRACES["solve"] += 1
    floor = noise_floor(data)
    stage = Stage(problem, method, settings, tr, fixed, data, floor)
    S, n, M, ny = schedule.KO.shape[0], z0.shape[0], len(data), floor.shape[0]
    history = History(jnp.full((capacity, n), jnp.nan), jnp.full(capacity, jnp.nan),
                      jnp.full(capacity, jnp.nan), jnp.full(capacity, jnp.nan),
                      jnp.full(capacity, -1), jnp.array(0))
    records = StageRecords(jnp.full(S, SKIPPED), jnp.zeros(S, int), jnp.full((S, M, ny, ny), jnp.nan),
                           Divergences(jnp.zeros((S, M), bool), jnp.zeros((S, M), int), jnp.full((S, M), -1),
                                       jnp.zeros((S, M), int)))

    def body(s, carry):
        z, active, final, history, rec, kept = carry
        run = active & (s < schedule.n_stages)
        out = stage.run(s, schedule.KO[s], schedule.iterations[s], z, run, history)
        usable = run & (out.status != DIVERGED)
        rec = StageRecords(
            rec.status.at[s].set(out.status), rec.iterations.at[s].set(jnp.maximum(out.n_acc - 1, 0)),
            rec.R.at[s].set(out.R),
            jax.tree_util.tree_map(lambda a, b: a.at[s].set(b), rec.div, out.div),
        )
        # The kept stage's last accepted point: its errors, R and weighted Jacobian.
        # With no usable stage, the errors at the first stage's start stand.
        e_k, R_k, J_k = kept
        e_k = [jnp.where(usable, a, jnp.where(s == 0, b, c)) for a, b, c in zip(out.e_acc, out.e_start, e_k)]
        kept = (e_k, jnp.where(usable, out.R, R_k), jnp.where(usable, out.J_acc, J_k))
        return (jnp.where(usable, out.z, z), usable & (out.status != SINGULAR),
                jnp.where(usable, s, final), out.history, rec, kept)

    n_res = sum(d.Z.size for d in data)
    kept = ([jnp.zeros(d.Z.shape) for d in data], jnp.full((M, ny, ny), jnp.nan), jnp.full((n_res, n), jnp.nan))
    carry = (z0, jnp.array(True), jnp.array(-1), history, records, kept)
    z, _, final, history, records, (es, R, J) = jax.lax.fori_loop(0, S, body, carry)
    ok = final >= 0
    # The information matrix from the Jacobian the last accepted iteration formed.
    information = jnp.where(ok, J.T @ J, jnp.nan)
    R = jnp.where(ok, R, noise_covariance(problem, es, floor))
    # The same Jacobian and the residuals there, weighted alike, for the coloured-residual bounds.
    coloured = coloured_information(J, weighted(es, weighting(problem, R)), [d.Z.shape for d in data])
    coloured = jnp.where(ok, coloured, jnp.nan)
    return Solution(tr.theta(problem.kinds, z), final, information, covariance(information), coloured, R,
                    es, records, history)


solve_jit = eqx.filter_jit(solve)


@eqx.filter_jit
def solve_batch(problem, method, capacity, settings, schedule, z0, fixed, tr, data) -> Solution:
    """:func:`solve` vmapped over maneuvers of equal length (z0, tr and data batched)."""
    TRACES["solve_batch"] += 1

    def one(z, t, d):
        return solve(problem, method, capacity, settings, schedule, z, fixed, t, d)

    return jax.vmap(one)(z0, tr, data)
