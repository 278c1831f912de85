"""The filter error iteration as one pure, jittable and vmappable program.

Fisher scoring from optimistix's parts: at every trial point one forward pass
(:func:`ped_jax._fem._core.scoring_pass`) gives the cost, its gradient and the
Fisher information of the innovations; optimistix's search accepts or rejects the
trial from the cost, and on acceptance its descent takes the next direction from
the gradient and the information.  With the Newton descent and Armijo backtracking
it is Gauss-Newton with step halving; with the damped Newton descent and the
classical trust region it is Levenberg-Marquardt.  The step is optimistix's
quasi-Newton step with the information as the Hessian, without the cost's separate
linearisation: the filter, the model's equations in it and their derivatives stand
in the program once.  Every accepted iteration is recorded, and the stopping rule
is the estimator's.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from .._compile import program
from .._oem._problem import _LOWER, Transform
from .._types import Array, Bool, Float, Int
from ._core import AtPoint, Spec, scoring_pass

CONVERGED, MAX_ITERATIONS, NO_DESCENT, UNUSABLE_START = 0, 1, 2, 3
HALVINGS = 10
"""Gauss-Newton: step halvings (LM: trust-region shrinks) in a row before the iteration gives up."""
COST_TOL = 1e-12
STEP_CR = 1e4
"""Gauss-Newton: converged when the next scoring step over θ and F is below STEP_CR × rtol CR std (its
Mahalanobis norm in the Fisher information, √(δzᵀ M δz); 0.01 CR std at the default rtol 1e-6): a step
that no bound could tell from none.  Measured: on the lateral gust from the output error estimate a
tiny, poorly determined F_r (2.8e-5, its steps shrinking by about 0.8 an iteration) kept the relative
change rule going for 60 iterations, the cost flat to 0.005 after 15."""
FLAT = 1e-13
"""A trial step predicted to lower the cost by less than this, relative, cannot be told from rounding."""
R_START_FLOOR = 0.1
"""The start of R's diagonal is at least this fraction of the innovation variance."""
RELAX_ROUNDS = 2
"""R is started from the innovations this many times before the scoring steps."""
ON_BOUND = 1e-6
"""On its floor: R within this fraction of the floor above it; a Gauss-Newton step that reaches past
the floor from there holds it."""
STEP_FACTOR = 10.0
"""A noise entry (F's diagonal, R) moves by at most this factor (its distance from the bound) in one
Gauss-Newton or Levenberg-Marquardt step.  Measured: on the lateral gust from a 30-50 % start F's log
step put F_β up by e^5990 along a near-singular direction of the information, beyond what ten halvings
bring back (Gauss-Newton stopped after 1 iteration on 5 of 16 seeds); and a fall by e^-7.6 in one step
left F_α of a turbulent short period at 1.4e-7, where its gradient on the log scale vanishes and it
cannot come back."""
HOLD_F = 1e-3
"""An F entry below this fraction of its start whose Gauss-Newton step in θ reaches past 0 goes onto its
bound (1e-7 of its start, below ``_result.F_ZERO``) and is held there.
Measured: on the lateral gust from the output error estimate F_p and F_r at 2e-5 to 5e-5 of their
starts, their log steps of -10⁴ promised a fall of the cost that no move could give, and Armijo's test
rejected ten halvings in a row ('no step lowered the cost', 2 of 16 seeds)."""
NEAR_BOUND = 1e-3
"""R's step down where no F is free takes it at most this factor nearer its floor."""


def make_parts(method: str):
    """(descent, search): Gauss-Newton (SVD: an unidentifiable direction takes no step) or Levenberg-Marquardt."""
    if method == "gauss-newton":
        return optx.NewtonDescent(linear_solver=lx.SVD()), optx.BacktrackingArmijo()
    return optx.DampedNewtonDescent(linear_solver=lx.Cholesky()), optx.ClassicalTrustRegion()


class Iteration(eqx.Module):
    """The solution of the filter error iteration (arrays only, so that it vmaps)."""

    z: Float[Array, " n"]
    theta: Float[Array, "H n"]  # accepted iterates, row 0 the start
    cost: Float[Array, " H"]
    rows: Int[Array, ""]
    status: Int[Array, ""]
    information: Float[Array, "n n"]  # in θ, at z
    innovations: list  # per maneuver, at z
    filters: list
    usable: Bool[Array, ""]
    finite: list


class _Carry(eqx.Module):
    """The loop's state: the accepted point y and what is known there, the trial y_eval, the
    optimistix search and descent states, and the estimator's own bookkeeping."""

    relax_left: Int[Array, ""]  # R relaxations still to do before the scoring steps
    y: Float[Array, " n"]
    y_eval: Float[Array, " n"]
    f_info: optx.FunctionInfo.EvalGradHessian  # cost, gradient and information at y
    at: AtPoint
    search_state: object
    descent_state: object
    rows: Int[Array, ""]  # accepted points recorded (the start is row 0)
    misses: Int[Array, ""]  # rejected trials in a row
    stop: Bool[Array, ""]
    status: Int[Array, ""]
    history: tuple  # (θ per row, cost per row)


def _relaxed_R(spec: Spec, tr: Transform, z, at: AtPoint, relax):
    """R = diag(S - C P Cᵀ) pooled over the maneuvers, at least R_START_FLOOR × diag(S), into z.

    Kept only where the filter is usable and the new z finite."""
    nus, flts = at.innovations, at.filters
    ok = jnp.all(jnp.stack([f.ok & fin for f, fin in zip(flts, at.finite)]))
    N = sum(nu.shape[0] for nu in nus)
    S = sum(jnp.diagonal(nu.T @ nu) for nu in nus) / N
    CPC = sum(nu.shape[0] * jnp.diagonal(f.C @ f.P @ f.C.T) for nu, f in zip(nus, flts)) / N
    R = jnp.maximum(S - CPC, R_START_FLOOR * jnp.maximum(S, 1e-300))
    ix = np.asarray(relax)  # constants (NumPy: no eager program at trace time)
    outs = np.asarray([spec.model.outputs.index(spec.free[i][2:]) for i in relax])
    z_new = z.at[ix].set(jnp.log(R[outs] - tr.lo[ix]))
    return jnp.where(ok & jnp.all(jnp.isfinite(z_new)), z_new, z)


def trial_point(z, dz, noise: tuple[tuple[int, ...], tuple[int, ...]], hold_below, newton: bool, off=(),
                scale=None, r_entries=(), hold_at=None):
    """(the trial point, the step with the held entries zeroed): z + dz, where the noise entries (F's
    diagonal and R, θ = lo + eᶻ, :func:`noise_entries`) move by at most a factor :data:`STEP_FACTOR`;
    R where no F is free falls faster (down to :data:`NEAR_BOUND` of the way in one step); and, for
    Gauss-Newton (Levenberg-Marquardt's trust region judges the move itself), an entry is held where it
    sits on its bound (z below ``hold_below``) and its step in θ reaches past it (dz <= -1): a
    projected step.  ``off``: (z index, its row's and column's diagonal z index) of a full F's entries
    below the diagonal (``scale`` their z scale); ``r_entries``: R's.  Steps with |dz| <= 1/2 are z + dz, as before."""
    grow, fall = noise
    if not grow:
        return z + dz, dz
    ix = np.asarray(grow)
    x = dz[ix]
    held = (x <= -1.0) & (z[ix] <= hold_below[ix]) & newton
    dz = dz.at[ix].set(jnp.where(held, 0.0, x))
    x = dz[ix]
    # a held F goes onto its bound (below _result.F_ZERO of its start, where the result says so)
    onto = jnp.where(held & (hold_below[ix] > hold_at[ix]), jnp.minimum(z[ix], hold_at[ix]), z[ix])
    # at most a factor STEP_FACTOR up, and for F down, in one step (a trust region on the log scale);
    # R falls as before (onto its floor at once where the data put it there)
    is_r = np.asarray([i in r_entries for i in grow])
    low = np.where(is_r, -np.inf, -np.log(STEP_FACTOR))
    z1 = (z + dz).at[ix].set(onto + jnp.clip(x, low, np.log(STEP_FACTOR)))
    if off:  # a full F's entry below the diagonal: by at most STEP_FACTOR - 1 times √(F_ii F_jj)
        k, a, b = (np.asarray(v) for v in zip(*off))
        most = (STEP_FACTOR - 1.0) * jnp.sqrt(jnp.exp(z[a] + z[b])) / scale[k]  # F_ii F_jj: log scale, bound 0
        z1 = z1.at[k].set(z[k] + jnp.clip(dz[k], -most, most))
    if fall:
        ix = np.asarray(fall)
        x = dz[ix]
        down = jnp.minimum(x, -0.5 + jnp.log(jnp.maximum(2.0 * (1.0 + x), NEAR_BOUND)))
        z1 = z1.at[ix].set(jnp.where(x < -0.5, z[ix] + down, z1[ix]))
    return z1, dz


def _scoring_step(descent, search, c: _Carry, trial, kinds_theta, max_iterations, rtol, capacity,
                  noise=((), ()), newton=False, hold_below=None, r_entries=(), off=(), tr_scale=None,
                  hold_at=None) -> _Carry:
    """One trial of optimistix's quasi-Newton step (the search judges, the descent proposes),
    then the estimator's record and stopping rule."""
    f, g, M, at = trial
    first = c.rows == 0  # the first trial (the start) is always accepted
    step_size, accept, _, search_state = search.step(first, c.y, c.y_eval, c.f_info, optx.FunctionInfo.Eval(f),
                                                     c.search_state)
    new_info = optx.FunctionInfo.EvalGradHessian(f, g, lx.MatrixLinearOperator(M, lx.positive_semidefinite_tag))
    z, f_info, at, descent_state = jax.lax.cond(
        accept, lambda: (c.y_eval, new_info, at, descent.query(c.y_eval, new_info, c.descent_state)),
        lambda: (c.y, c.f_info, c.at, c.descent_state))
    y_descent, _ = descent.step(step_size, descent_state)
    y_eval, y_step = trial_point(z, y_descent, noise, hold_below, newton, off, tr_scale, r_entries,
                                  hold_at)
    # After an acceptance the search restarts at the full step: -g·δz is its squared size in CR std.  Not
    # while an R not yet held on its floor steps past it (a noise-free channel: the floor is its answer).
    pending = jnp.any(y_step[np.asarray(r_entries)] <= -1.0) if r_entries else False
    small_step = (newton & accept & (c.rows > 0) & ~pending
                  & (-jnp.dot(new_info.grad, y_step) <= (STEP_CR * rtol) ** 2))

    T, F = c.history
    rows = c.rows
    f = f_info.f
    theta = kinds_theta(z)
    prev = T[jnp.maximum(rows - 1, 0)]
    change = jnp.max(jnp.abs(theta - prev) / jnp.maximum(jnp.abs(theta), 1e-300))
    converged = accept & (rows > 0) & ((change <= rtol) | (jnp.abs(f - F[rows - 1]) <= COST_TOL))
    converged = converged | small_step
    # A rejected trial whose predicted decrease is below the cost's rounding: nothing left to gain.
    pred = jnp.dot(f_info.grad, y_eval - z)
    converged = converged | (~accept & (rows > 1) & (jnp.abs(pred) <= FLAT * (1.0 + jnp.abs(f))))
    unusable = accept & (rows == 0) & ~jnp.isfinite(f)
    T = jnp.where(accept, T.at[rows].set(theta), T)
    F = jnp.where(accept, F.at[rows].set(f), F)
    rows = rows + accept
    misses = jnp.where(accept, 0, c.misses + 1)
    out_of = (rows > max_iterations) | (rows >= capacity)
    stop = converged | unusable | out_of | (misses > HALVINGS)
    status = jnp.where(converged, CONVERGED, jnp.where(unusable, UNUSABLE_START,
                       jnp.where(out_of, MAX_ITERATIONS, jnp.where(misses > HALVINGS, NO_DESCENT, c.status))))
    return _Carry(c.relax_left, z, y_eval, f_info, at, search_state, descent_state, rows, misses, stop, status,
                  (T, F))


def noise_entries(spec: Spec) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(grow, fall): the entries of z that are F's diagonal or R, and those R entries whose step down is
    taken as the step in θ (where no F entry is free).

    dz is the Fisher-scoring step in z, so x = dz = δθ / (θ - lo) is the step in θ relative to the
    distance from the bound, which lands at (θ - lo)(1 + x); z + dz lands at (θ - lo) eˣ instead.  For
    x <= -1 (the data put R below its floor: a noise-free record) that is a factor e a step: measured,
    R falling a factor e an iteration, the cost by N·ny/2, 21 iterations on the noise-free unstable
    fighter with F_q fixed.  So R's step down is ln max(2(1 + x), NEAR_BOUND) - 1/2 for x < -1/2 (C⁰ at
    -1/2) unless x is below that.  Only where F is fixed: where F is free, a falling R may be F absorbing
    the innovations (the degenerate likelihood); measured, with that faster fall R_β went to its floor
    on the lateral gust from a 30-50 % start, and F_β to 4e-7 on another seed.
    """
    f_free = any(n.startswith("F_") for n in spec.names if n not in spec.model.parameters)
    r_names = {f"R_{o}" for o in spec.model.outputs}
    f_names = {f"F_{s}" for s in spec.noisy}
    lower = [i for i, (n, k) in enumerate(zip(spec.free, spec.kinds)) if k == _LOWER]
    grow = tuple(i for i in lower if spec.free[i] in r_names | f_names)
    fall = () if f_free else tuple(i for i in lower if spec.free[i] in r_names)
    return grow, fall


def off_diagonal_steps(spec: Spec) -> tuple[tuple[int, int, int], ...]:
    """(z index, its row's diagonal z index, its column's) of a full F's free entries below the diagonal."""
    ix = {n: i for i, n in enumerate(spec.free)}
    st = spec.model.states
    return tuple((ix[n], ix[f"F_{st[i]}"], ix[f"F_{st[j]}"]) for n, i, j in spec.off_diagonal
                 if n in ix and f"F_{st[i]}" in ix and f"F_{st[j]}" in ix)


@functools.partial(jax.jit, static_argnums=0)
def _pass(spec: Spec, tr: Transform, z, fixed_values, data):
    """:func:`scoring_pass`, jitted so that the loop's start (for the structure) and its body share one trace."""
    return scoring_pass(spec, tr, z, fixed_values, data)


# How often each program was traced (a Python side effect runs at trace time only).
TRACES = {"fem": 0, "fem_batch": 0}
_STATIC = ("spec", "method", "relax", "capacity")


@program(jit=jax.jit, static_argnames=_STATIC)
def solve_fem(spec: Spec, tr: Transform, z0, fixed_values, data, max_iterations, rtol, *,
              method: str, relax: tuple[int, ...], capacity: int) -> Iteration:
    """The whole filter error iteration from z0 (R relaxed twice from the innovations first)."""
    TRACES["fem"] += 1
    return _solve(spec, tr, z0, fixed_values, data, max_iterations, rtol, method, relax, capacity)


@program(jit=jax.jit, static_argnames=_STATIC)
def solve_fem_batch(spec: Spec, tr: Transform, z0, fixed_values, data, max_iterations, rtol, *,
                    method: str, relax: tuple[int, ...], capacity: int) -> Iteration:
    """:func:`solve_fem` vmapped over the members (leading axis of ``tr``, ``z0``, ``fixed_values``, ``data``)."""
    TRACES["fem_batch"] += 1
    one = lambda t, z, f, d: _solve(spec, t, z, f, d, max_iterations, rtol, method, relax, capacity)
    return jax.vmap(one)(tr, z0, fixed_values, data)


def _start(spec, tr, z0, fixed_values, data, search, descent, relax, capacity) -> _Carry:
    """The loop's first state at z0: nothing accepted yet, the information a placeholder."""
    n = z0.shape[0]
    eye = lx.MatrixLinearOperator(jnp.eye(n), lx.positive_semidefinite_tag)
    f_info = optx.FunctionInfo.EvalGradHessian(jnp.zeros(()), jnp.zeros(n), eye)
    f_struct = eqx.filter_eval_shape(lambda: f_info)
    at = jax.eval_shape(_pass, spec, tr, z0, fixed_values, data)[3]
    at = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), at)
    return _Carry(jnp.array(RELAX_ROUNDS if relax else 0), z0, z0, f_info, at, search.init(z0, f_struct),
                  descent.init(z0, f_struct), jnp.array(0), jnp.array(0), jnp.array(False), jnp.array(MAX_ITERATIONS),
                  (jnp.zeros((capacity, n)), jnp.full((capacity,), jnp.nan)))


def _solve(spec, tr, z0, fixed_values, data, max_iterations, rtol, method, relax, capacity) -> Iteration:
    """R relaxed from the innovations (``relax``: its entries in z), then Fisher scoring, in one loop
    whose body makes one forward pass at its trial point."""
    descent, search = make_parts(method)
    kinds_theta = lambda z: tr.theta(spec.kinds, z)  # noqa: E731
    noise = noise_entries(spec)
    r_entries = tuple(i for i in noise[0] if spec.free[i].startswith("R_"))
    off = off_diagonal_steps(spec)
    # On its bound: R within ON_BOUND of its floor (relative), F (bound 0) below ON_BOUND of its start.
    hold_below = jnp.where(tr.lo > 0, jnp.log(ON_BOUND * jnp.maximum(tr.lo, 1e-300)), z0 + np.log(HOLD_F))
    hold_at = jnp.where(tr.lo > 0, hold_below, z0 + np.log(0.1 * ON_BOUND))  # F: 1e-7 of its start

    def body(c: _Carry) -> _Carry:
        trial = _pass(spec, tr, c.y_eval, fixed_values, data)
        relaxing = lambda c: eqx.tree_at(lambda k: (k.y_eval, k.relax_left), c,  # noqa: E731
                                         (_relaxed_R(spec, tr, c.y_eval, trial[3], relax), c.relax_left - 1))
        scoring = lambda c: _scoring_step(descent, search, c, trial, kinds_theta, max_iterations, rtol,  # noqa: E731
                                          capacity, noise, method == "gauss-newton", hold_below, r_entries, off,
                                          tr.scale, hold_at)
        return jax.lax.cond(c.relax_left > 0, relaxing, scoring, c) if relax else scoring(c)

    c = jax.lax.while_loop(lambda c: ~c.stop, body, _start(spec, tr, z0, fixed_values, data, search, descent, relax,
                                                             capacity))
    # The first scoring trial is always accepted, so ``at`` holds the values at the last accepted point z.
    at = c.at
    ok = jnp.all(jnp.stack([f.ok & fin for f, fin in zip(at.filters, at.finite)]))
    T, F = c.history
    return Iteration(c.y, T, F, c.rows, c.status, at.information, at.innovations, at.filters, ok, at.finite)
