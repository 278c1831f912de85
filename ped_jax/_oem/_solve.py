"""The whole estimation as one pure, jittable and vmappable program.

The coupling schedule is data: (padded) stages, each with its KO and iteration
count, run one OEM pass at a time by one loop, so that an estimation can stop
after any pass and go on later.  A stage whose simulation diverges falls back to
the estimates of the stage before it; the later stages are skipped.  The program
returns the kept stage's weighted Jacobian and residuals; what runs once after the
iterations (the information matrix, the CR bounds, the coloured-residual sandwich,
naming a diverged state) is done on the host (:mod:`ped_jax._oem._assemble`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .._compile import program
from .._status import DIVERGED, SINGULAR, SKIPPED
from .._types import Array, Bool, Float, Int
from ._problem import Problem, Transform, noise_covariance, weighted, weighting
from ._stage import Divergences, History, Settings, Stage, StageState, no_divergences, strong


class ScheduleData(eqx.Module):
    """The coupling schedule as arrays, padded to a bucket of stages."""

    KO: Float[Array, "S nx nx"]
    iterations: Int[Array, " S"]
    n_stages: Int[Array, ""]


class StageRecords(eqx.Module):
    """How each stage ended."""

    status: Int[Array, " S"]
    iterations: Int[Array, " S"]
    rule: Int[Array, " S"]  # a converged stage's STOP_* (see ped_jax._oem._stage)
    R: Float[Array, "S M ny ny"]
    div: Divergences  # (S, M) per maneuver, θ (S, n)


class Solution(eqx.Module):
    """What the program returns (arrays only, so that it vmaps)."""

    theta: Float[Array, " n"]
    final: Int[Array, ""]
    J: Float[Array, "n_res n"]
    """The weighted Jacobian dr/dθ the last accepted iteration formed, at the kept stage's
    coupling and R: the information matrix is JᵀJ (NaN without a usable stage)."""
    r: Float[Array, " n_res"]
    """The weighted residuals there, for the coloured-residual bounds."""
    R: Float[Array, "M ny ny"]
    residuals: list
    stages: StageRecords
    history: History


class Progress(eqx.Module):
    """The whole estimation between two OEM passes: it can stop after any pass and go on
    later (:mod:`ped_jax._batch._rounds` runs batches that way)."""

    s: Int[Array, ""]  # the stage running
    stage: StageState
    z: Float[Array, " n"]  # the estimates of the last usable stage (z0 before one)
    final: Int[Array, ""]  # that stage, -1 for none
    records: StageRecords
    e_kept: list  # the kept stage's errors, R and weighted Jacobian at its last accepted point
    R_kept: Float[Array, "M ny ny"]
    J_kept: Float[Array, "n_res n"]
    passes: Int[Array, ""]  # evaluations of the model so far (LM's rejected steps included)
    finished: Bool[Array, ""]


# How often each program was traced (a Python side effect runs at trace time only).
TRACES = {"solve": 0, "solve_batch": 0}


def noise_floor(data):
    """The smallest variance R may take per output: far below any real sensor's."""
    Z = jnp.concatenate([d.Z for d in data])
    return (1e-9 * jnp.sqrt(jnp.mean(Z * Z, axis=0)) + 1e-150) ** 2


def make_stage(problem: Problem, method: str, settings: Settings, tr: Transform, fixed, data, plain=None) -> Stage:
    return Stage(problem, method, settings, tr, fixed, data, noise_floor(data), plain)


def begin(stage: Stage, capacity: int, schedule: ScheduleData, z0) -> Progress:
    """The estimation before its first pass: stage 0 starts at z0."""
    S, n, M, ny = schedule.KO.shape[0], z0.shape[0], len(stage.data), stage.floor.shape[0]
    history = History(jnp.full((capacity, n), jnp.nan), jnp.full(capacity, jnp.nan),
                      jnp.full(capacity, jnp.nan), jnp.full(capacity, jnp.nan),
                      jnp.full(capacity, -1), jnp.zeros(capacity, int), jnp.zeros(capacity, int), jnp.array(0))
    records = StageRecords(jnp.full(S, SKIPPED), jnp.zeros(S, int), jnp.zeros(S, int),
                           jnp.full((S, M, ny, ny), jnp.nan), no_divergences((S,), M, n))
    n_res = sum(d.Z.size for d in stage.data)
    return strong(Progress(jnp.array(0), stage.start(z0, history), z0, jnp.array(-1), records,
                           [jnp.zeros(d.Z.shape) for d in stage.data], jnp.full((M, ny, ny), jnp.nan),
                           jnp.full((n_res, n), jnp.nan), jnp.array(0), jnp.array(False)))


def _end_stage(stage: Stage, schedule: ScheduleData, p: Progress, st, J_acc) -> Progress:
    """Stage s has ended (``J_acc``: its Jacobian at the last accepted point): record it, keep
    it if usable, and start the next one or finish.
    A stage whose simulation diverged falls back to the one before it; the later stages
    are skipped, as they are after a singular one."""
    s = p.s
    usable = st.status != DIVERGED
    rec = p.records
    rec = StageRecords(rec.status.at[s].set(st.status), rec.iterations.at[s].set(jnp.maximum(st.n_acc - 1, 0)),
                       rec.rule.at[s].set(st.rule), rec.R.at[s].set(st.R),
                       jax.tree_util.tree_map(lambda a, b: a.at[s].set(b), rec.div, st.div))
    # With no usable stage, the errors at the first stage's start stand.
    e_kept = [jnp.where(usable, a, jnp.where(s == 0, b, c)) for a, b, c in zip(st.e_acc, st.e_start, p.e_kept)]
    z = jnp.where(usable, st.z, p.z)
    go_on = usable & (st.status != SINGULAR) & (s + 1 < schedule.n_stages)
    nxt = jax.lax.cond(go_on, lambda: stage.start(z, st.history), lambda: st)
    return Progress(jnp.where(go_on, s + 1, s), nxt, z, jnp.where(usable, s, p.final), rec, e_kept,
                    jnp.where(usable, st.R, p.R_kept), jnp.where(usable, J_acc, p.J_kept), p.passes, ~go_on)


def one_pass(stage: Stage, schedule: ScheduleData, p: Progress) -> Progress:
    """One OEM pass of the running stage, and the stage's end if it ends there."""
    st, J_acc = stage.iterate(p.stage, p.s, schedule.KO[p.s], schedule.iterations[p.s])
    p = eqx.tree_at(lambda q: (q.stage, q.passes), p, (st, p.passes + 1))
    return jax.lax.cond(st.done, lambda: _end_stage(stage, schedule, p, st, J_acc), lambda: p)


def advance(stage: Stage, schedule: ScheduleData, p: Progress, budget=None) -> Progress:
    """Passes until the estimation is finished, or ``budget`` more passes."""
    if budget is None:
        go = lambda q: ~q.finished  # noqa: E731
    else:
        stop = p.passes + budget
        go = lambda q: ~q.finished & (q.passes < stop)  # noqa: E731
    return jax.lax.while_loop(go, lambda q: one_pass(stage, schedule, q), p)


def finish(stage: Stage, p: Progress) -> Solution:
    """The solution of a finished estimation: the Jacobian the last accepted iteration
    formed, at the kept stage's coupling and R, and the residuals there, weighted alike."""
    problem = stage.problem
    es = p.e_kept
    R = jnp.where(p.final >= 0, p.R_kept, noise_covariance(problem, es, stage.floor))
    return Solution(stage.tr.theta(problem.kinds, p.z), p.final, p.J_kept, weighted(es, weighting(problem, R)),
                    R, es, p.records, p.stage.history)


def solve(problem: Problem, method: str, capacity: int, settings: Settings, schedule: ScheduleData,
          z0, fixed, tr: Transform, data) -> Solution:
    """Run the schedule from z0; ``capacity`` rows of history (static)."""
    TRACES["solve"] += 1
    stage = make_stage(problem, method, settings, tr, fixed, data)
    return finish(stage, advance(stage, schedule, begin(stage, capacity, schedule, z0)))


solve_jit = program(solve)

