"""The filter error method: maximum likelihood on the innovations of a Kalman filter.

For x' = f(x, u, θ) + F w, y = g(x, u, θ) + v with F diagonal (one entry per
named state) or lower triangular, and R diagonal.  The classical two-step iteration (Jategaonkar,
*Flight Vehicle System Identification*, 2nd ed., 2015, ch. 5) alternates (a) θ and
F by Gauss-Newton with R fixed and (b) R from the innovations.  Tried here with
R = diag(S - C P Cᵀ), S = (1/N) Σ ν νᵀ, as step (b), it drove R to its floor and
diag(KC) to 1 on a short period with process noise, without converging in 30
iterations (what Jategaonkar's F compensation corrects).  So R = diag(S - C P Cᵀ)
only starts the iteration; then θ, F and R take joint Fisher-scoring steps on the
exact innovation likelihood (ν and G = C P Cᵀ + R both differentiated; R's effect
on the gain included), in one program (:mod:`ped_jax._fem._solve`).  With F = 0 it
converges to the output error method's estimates and R.  This module sets the
problem up and reads the solution; :mod:`ped_jax._fem._core` has the maths.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import jax
import numpy as np

from .._model._model import Model
from .._oem._assemble import _singular
from .._oem._estimate import METHOD_ALIASES, _as_maneuvers, _start_value
from .._oem._problem import _FREE, _LOWER, Transform, make_transform, prepare, transform_kinds
from .._results._filter_info import FilterInfo
from .._results._residuals import covariance, diagnose
from .._results._results import EstimationResult, History, StageRecord
from .._status import Status
from ._core import Spec
from ._solve import (
    CONVERGED,
    NO_DESCENT,
    UNUSABLE_START,
    solve_fem,
    solve_fem_batch,
)
from ._solve import MAX_ITERATIONS as MAX_ITERATIONS_CODE

DEFAULT_F_FRACTION = 0.1
"""Default start of F_i: a random walk F w over the maneuver's duration T moves state i by F√T;
the start makes that 10 % of the measured state's standard deviation (a small model error)."""
R_MIN = 1e-6
"""R's diagonal is kept above this fraction of the channel's variance."""
F_ZERO = 1e-6
"""An F entry below this fraction of its start value counts as 0 (on its bound)."""
KC_MARGIN = 1e-6
"""diag(KC) within this of 1 counts as the constraint diag(KC) <= 1 being active."""


def _noise_starts(model: Model, maneuvers, process_noise) -> dict[str, float]:
    """state -> start value of its F entry."""
    if process_noise is None:
        process_noise = model.states
    if isinstance(process_noise, str):
        process_noise = [process_noise]
    given = dict(process_noise) if isinstance(process_noise, Mapping) else {s: None for s in process_noise}
    unknown = [s for s in given if s not in model.states]
    if unknown:
        raise ValueError(f"process_noise: {unknown} are not states of model {model.name!r}; "
                         f"they are {list(model.states)}")
    out = {}
    for s in model.states:
        if s not in given:
            continue
        v = given[s]
        if v is None:
            ch = model.measurement_channel(s)
            spreads = [np.std(m.outputs[ch]) / math.sqrt(m.dt * (m.n_samples - 1))
                       for m in maneuvers if ch in m.outputs]
            v = DEFAULT_F_FRACTION * float(np.mean(spreads)) if spreads else 1e-3
        out[s] = _start_value(f"F_{s}", v)
        if out[s] < 0:
            raise ValueError(f"process_noise[{s!r}]: F must be >= 0, got {out[s]}")
    return out


def off_diagonal_entries(model: Model, noisy) -> tuple[tuple[str, int, int], ...]:
    """A full F's entries below the diagonal among the noisy states: (``F_<row>__<column>``, row, column)."""
    ix = [model.states.index(s) for s in noisy]
    return tuple((f"F_{model.states[i]}__{model.states[j]}", i, j) for i in ix for j in ix if j < i)


class _Setup(NamedTuple):
    """One filter error problem, checked: its structure, transform, start and fixed values."""

    spec: Spec
    tr: Transform
    z0: np.ndarray
    theta0: np.ndarray
    values: dict
    fixed_values: np.ndarray
    relax: tuple[int, ...]  # the R entries started from the innovations


class _Run(NamedTuple):
    """The checked iteration options, as the compiled program takes them."""

    method: str
    full: bool
    form: str
    capacity: int  # history rows: a bucket of 64, so that max_iterations is data


def _setup(model, ms, start, fixed, process_noise, integrator, full=False, form="steady-state") -> _Setup:
    if not isinstance(model, Model):
        raise TypeError(f"model: expected a ped_jax.Model, got {type(model).__name__}")
    F0 = _noise_starts(model, ms, process_noise)
    off = off_diagonal_entries(model, tuple(F0)) if full else ()
    fnames = tuple(f"F_{s}" for s in F0) + tuple(e[0] for e in off)
    clash = [n for n in fnames if n in model.parameters]
    if clash:
        raise ValueError(f"process_noise: the names {clash} are already model parameters")
    if start is not None and not isinstance(start, Mapping):
        raise TypeError(f"start: expected a mapping name -> value, got {type(start).__name__}")
    start = {n: _start_value(n, v) for n, v in dict(start or {}).items()}
    fixed = [fixed] if isinstance(fixed, str) else list(fixed or ())
    rnames = tuple(f"R_{o}" for o in model.outputs)
    names = model.parameter_names + fnames + rnames
    for field, keys in (("start", start), ("fixed", fixed)):
        unknown = [n for n in keys if n not in names]
        if unknown:
            raise ValueError(f"{field}: {unknown} are not parameters of model {model.name!r} or process-noise "
                             f"entries; they are {list(names)}")
    R0 = {f"R_{o}": float(np.mean([np.var(m.outputs[o]) for m in ms])) for o in model.outputs}
    values = {**model.default_params(), **{f"F_{s}": v for s, v in F0.items()}, **{e[0]: 0.0 for e in off},
              **R0, **start}
    free_m = tuple(n for n in model.parameter_names if model.parameters[n].free and n not in fixed)
    free_f = tuple(n for n in fnames + rnames if n not in fixed)
    for n in (n for n in free_f if n not in {e[0] for e in off}):
        if not values[n] > 0:
            raise ValueError(f"start[{n!r}]: a free noise entry needs a start > 0, got {values[n]}"
                             + (" (fix it at 0 to estimate without process noise in that state)"
                                if n in fnames else ""))
    free = free_m + free_f
    if not free:
        raise ValueError("fixed: every parameter is fixed; nothing to estimate")
    fixed_names = tuple(n for n in names if n not in free)
    # R and F's diagonal on a log scale (F Fᵀ with F lower triangular and its diagonal >= 0 is unique);
    # a full F's entries below the diagonal are unbounded, scaled by their row's and column's diagonal.
    offs = {e[0]: e for e in off}
    kinds = transform_kinds(model, free_m) + tuple(_FREE if n in offs else _LOWER for n in free_f)
    theta0 = np.array([values[n] for n in free], dtype=np.float64)
    tr_m, z_m = make_transform(model, free_m, theta0[: len(free_m)])
    # R's floor keeps C' R⁻¹ C within float64's reach in the doubling (a numerical guard, 1e-6 of the variance).
    lo = np.array([R_MIN * R0[n] if n in rnames else -np.inf if n in offs else 0.0 for n in free_f])
    bounded = [k for k, n in enumerate(free_f) if n not in offs]
    if np.any(theta0[len(free_m):][bounded] <= lo[bounded]):
        bad = [free_f[k] for k in bounded if theta0[len(free_m) + k] <= lo[k]]
        raise ValueError(f"start: {bad} must be above {R_MIN:g} times the channel's variance")
    diag = lambda i: values[f"F_{model.states[i]}"]
    scale = np.array([np.sqrt(max(diag(offs[n][1]) * diag(offs[n][2]), 1e-300)) if n in offs else 1.0
                      for n in free_f])
    nf = len(free_f)
    # NumPy on the host: an eager jnp operation compiles a small program of its own.
    tr = Transform(np.concatenate([np.asarray(tr_m.lo), lo]), np.concatenate([np.asarray(tr_m.hi), np.full(nf, np.inf)]),
                   np.concatenate([np.asarray(tr_m.scale), scale]))
    th_f = theta0[len(free_m):]
    z_f = np.where(np.isin(np.array(free_f), list(offs)), th_f / scale, np.log(np.maximum(th_f - lo, 1e-300)))
    z0 = np.concatenate([np.asarray(z_m), z_f])
    spec = Spec(model, model.structure_key, free, fixed_names, kinds, tuple(F0), integrator, off, form)
    fixed_values = np.asarray([values[n] for n in fixed_names], dtype=np.float64)
    relax = tuple(i for i, n in enumerate(free) if n in rnames and n not in start)
    return _Setup(spec, tr, z0, theta0, values, fixed_values, relax)


def _check_options(method, max_iterations, rtol, integrator, noise_form, filter_form) -> _Run:
    if noise_form not in ("diagonal", "full"):
        raise ValueError(f"process_noise_form: {noise_form!r} is not one of ['diagonal', 'full']")
    if filter_form not in ("steady-state", "extended"):
        raise ValueError(f"filter_form: {filter_form!r} is not one of ['steady-state', 'extended']")
    method = METHOD_ALIASES.get(method, method)
    if method not in ("gauss-newton", "levenberg-marquardt"):
        raise ValueError(f"method: {method!r} is not one of ['gauss-newton', 'levenberg-marquardt']")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) or max_iterations < 1:
        raise ValueError(f"max_iterations: must be an integer >= 1, got {max_iterations!r}")
    if isinstance(rtol, bool) or not isinstance(rtol, (int, float)) or not 0 < rtol < 1:
        raise ValueError(f"rtol: must be a number in (0, 1), got {rtol!r}")
    if integrator not in ("rk4", "rk2", "euler"):
        raise ValueError(f"integrator: {integrator!r} is not one of ['rk4', 'rk2', 'euler']")
    return _Run(method, noise_form == "full", filter_form, 64 * (1 + max_iterations // 64))


def _failure(flts, finite, names, extended=False) -> tuple[Status, str]:
    """Why the filter is unusable at a point: the status and the words."""
    for m, f, fin in zip(names, flts, finite):
        err = float(f.riccati_error)
        if not err <= 1e-8:
            how = f"relative residual {err:.3g}" if np.isfinite(err) else "the doubling iteration overflowed"
            return Status.SINGULAR, (f"maneuver {m!r}: the Riccati equation has no converged solution ({how}; "
                                     "an unstable model needs process noise in its unstable states)")
        if not bool(np.isfinite(np.asarray(f.K)).all()):
            return Status.SINGULAR, f"maneuver {m!r}: the Kalman gain is not finite"
        if not float(f.spectral_radius) < 1.0:
            return Status.DIVERGED, (f"maneuver {m!r}: the gain does not stabilise the filter (spectral radius "
                                     f"of Φ(I - KC) {float(f.spectral_radius):.4f} >= 1)")
        if not bool(fin):
            return Status.DIVERGED, f"maneuver {m!r}: the innovations are not finite" + (
                " or a correction overshoots its measurement (diag(KC) > 1)" if extended else "")
    return Status.SINGULAR, "the innovation covariance is not positive definite"

def estimate_fem(
    model: Model,
    maneuvers,
    start: Mapping[str, float] | None = None,
    fixed: Sequence[str] = (),
    *,
    process_noise: Sequence[str] | Mapping[str, float] | None = None,
    process_noise_form: str = "diagonal",
    method: str = "gauss-newton",
    max_iterations: int = 30,
    rtol: float = 1e-6,
    integrator: str = "rk4",
    filter_form: str = "steady-state",
) -> EstimationResult:
    """Estimate θ and the process noise F by the filter error method (turbulence; unstable aircraft).

    The model is x' = f(x, u, θ) + F w, y = g(x, u, θ) + v, w unit white noise, F
    diagonal with an entry ``F_<state>`` for each state in ``process_noise``, v white
    with a diagonal covariance R.  A steady-state Kalman filter, from the model
    linearised at each maneuver's first sample, corrects the model's own prediction
    at every sample; θ, F and R maximise the likelihood of its innovations ν
    (Gauss-Newton / Fisher scoring, forward-mode derivatives through the Riccati
    solution, the gain and the prediction scan).  R starts at
    diag((1/N) Σ ν νᵀ - C P Cᵀ) and is kept above 1e-6 of each channel's variance.

    Arguments:
        model, maneuvers, start, fixed: as for :func:`estimate`; ``start`` and
            ``fixed`` also take the ``F_<state>`` names (fix them at 0: the output
            error method).
        process_noise: the states driven by process noise: None (all), a sequence
            of state names (default start, see ``DEFAULT_F_FRACTION``), or state ->
            start value of F (in state units / s / √Hz).
        process_noise_form: "diagonal" (one entry ``F_<state>`` per noisy state) or
            "full": F lower triangular over the noisy states (Q = F Fᵀ any covariance),
            its entries below the diagonal named ``F_<row>__<column>``, starting at 0.
        method: "gauss-newton" (Fisher scoring with step halving) or "levenberg-marquardt" (a trust region).
        max_iterations: Gauss-Newton steps at most.
        rtol: converged when no free parameter (R included) changes by more than this
            (relative), or the cost (a log-likelihood) by less than 1e-12.
        integrator: the prediction's Runge-Kutta step, "rk4", "rk2" or "euler".
        filter_form: "steady-state" (one gain per maneuver, from the model linearised
            at its first sample) or "extended": the time-varying filter, linearised at
            every sample about its own estimate, P from the steady-state solution at
            trim (the same filter for a linear model); ``.filter`` then holds the
            steady-state gain at trim.  About twice the cost per iteration.

    Returns:
        An :class:`EstimationResult`: the free parameters include the ``F_<state>``
        entries, ``residuals`` are the innovations, ``R`` the measurement-noise
        covariance, the CR bounds come from the innovations' Fisher information, and
        ``.filter`` (a :class:`FilterInfo`) holds F, the gain and the filter's checks.
    """
    ms = _as_maneuvers(maneuvers)
    run = _check_options(method, max_iterations, rtol, integrator, process_noise_form, filter_form)
    su = _setup(model, ms, start, fixed, process_noise, integrator, run.full, run.form)
    data = prepare(model, ms, 10.0)
    out = solve_fem(su.spec, su.tr, su.z0, su.fixed_values, data, np.int64(max_iterations), np.float64(rtol),
                    method=run.method, relax=su.relax, capacity=run.capacity)
    return _from_iteration(model, ms, su.spec, su.tr, su.values, jax.device_get(out), int(max_iterations), data)


def estimate_fem_batch(
    model: Model,
    maneuvers: Sequence,
    start: Mapping[str, float] | None = None,
    fixed: Sequence[str] = (),
    *,
    process_noise: Sequence[str] | Mapping[str, float] | None = None,
    process_noise_form: str = "diagonal",
    method: str = "gauss-newton",
    max_iterations: int = 30,
    rtol: float = 1e-6,
    integrator: str = "rk4",
    filter_form: str = "steady-state",
) -> list[EstimationResult]:
    """:func:`estimate_fem` for many independent estimations in one vmapped, jitted program.

    Each member of ``maneuvers`` (a maneuver, or a sequence of maneuvers estimated
    together) is estimated on its own, with the same start values, process-noise
    states and options; members must have the same number of maneuvers and of
    samples in each.  For Monte-Carlo studies and campaigns of maneuvers.

    Returns one result per member, in input order.
    """
    members = [_as_maneuvers(m) for m in maneuvers]
    if not members:
        raise ValueError("maneuvers: the batch is empty")
    shapes = {tuple(m.n_samples for m in ms) for ms in members}
    if len(shapes) > 1:
        raise ValueError(f"maneuvers: every member needs the same maneuvers' sample counts, got {sorted(shapes)}")
    run = _check_options(method, max_iterations, rtol, integrator, process_noise_form, filter_form)
    setups = [_setup(model, ms, start, fixed, process_noise, integrator, run.full, run.form) for ms in members]
    spec, relax = setups[0].spec, setups[0].relax
    if any(su.spec != spec or su.relax != relax for su in setups):
        raise ValueError("maneuvers: the members do not give the same filter error problem (their channels differ)")
    datas = [prepare(model, ms, 10.0) for ms in members]
    stack = lambda *xs: np.stack([np.asarray(x) for x in xs])  # noqa: E731
    out = solve_fem_batch(spec, jax.tree_util.tree_map(stack, *[su.tr for su in setups]),
                          stack(*[su.z0 for su in setups]), stack(*[su.fixed_values for su in setups]),
                          jax.tree_util.tree_map(stack, *datas), np.int64(max_iterations), np.float64(rtol),
                          method=run.method, relax=relax, capacity=run.capacity)
    out = jax.device_get(out)
    return [_from_iteration(model, ms, spec, su.tr, su.values,
                            jax.tree_util.tree_map(lambda a, i=i: a[i], out), int(max_iterations), d)
            for i, (ms, su, d) in enumerate(zip(members, setups, datas))]


def _from_iteration(model, ms, spec, tr, values, out, max_iterations, data) -> EstimationResult:
    """The host's reading of one member's :class:`Iteration` (fetched, NumPy): status, words and the result."""
    rows = int(out.rows)
    hist = [(np.asarray(out.theta[k]), float(out.cost[k])) for k in range(rows)]
    code, it = int(out.status), max(rows - 1, 0)
    ok = bool(out.usable)
    status, why = {CONVERGED: (Status.CONVERGED, ""), MAX_ITERATIONS_CODE: (Status.MAX_ITERATIONS, ""),
                   NO_DESCENT: (Status.MAX_ITERATIONS, "no step along the Gauss-Newton direction lowered the cost"),
                   }.get(code, (None, ""))
    if code == UNUSABLE_START or not ok:
        status, why = _failure(out.filters, out.finite, [m.name for m in ms], spec.form == "extended")
    M = np.asarray(out.information) if ok else None
    return _result(model, ms, spec, tr, values, out.innovations, out.filters, M, hist, it, status, why,
                   max_iterations, data)


def _result(model, ms, spec, tr, values, nus, flts, M, rows, it, status, why,
            max_iterations, data) -> EstimationResult:
    """The estimation result; the R entries are estimated with θ and F but reported as R, like the OEM's.

    ``rows`` are the accepted iterates (θ, cost): the first is the start, the last the solution
    (the iteration's first step always accepts the start).
    """
    theta_all = rows[-1][0]
    values = {**values, **dict(zip(spec.free, theta_all.tolist()))}
    pub = [i for i, n in enumerate(spec.free) if not n.startswith("R_")]
    free = tuple(spec.free[i] for i in pub)
    theta, theta0 = theta_all[pub], rows[0][0][pub]
    nf = len(free)
    diagonal = {f"F_{s}" for s in spec.noisy}
    # An F entry that fell to a negligible fraction of its start sits on its bound 0: that state has no
    # process noise the data can see; like any parameter on a bound it gets no CR bound.
    on_bounds = {n: "lower bound 0" for i, n in enumerate(free)
                 if n in diagonal and theta[i] <= F_ZERO * max(theta0[i], 1e-300)}
    removed = {}
    cov = np.full((nf, nf), np.nan)
    info = np.full((nf, nf), np.nan)
    if M is not None:
        removed = {n: "on its lower bound 0: the CR bound does not apply" for n in on_bounds}
        keep = [i for i, n in enumerate(spec.free) if n not in removed]
        removed.update({spec.free[keep[j]]: "singular information matrix: not identifiable"
                        for j, _ in enumerate(keep) if spec.free[keep[j]] in
                        _singular(tuple(spec.free[i] for i in keep), M[np.ix_(keep, keep)])})
        keep = np.array([i for i, n in enumerate(spec.free) if n not in removed], dtype=int)
        if keep.size:  # the bounds of θ and F with R estimated too: the (θ, F) block of M⁻¹
            full = np.full(M.shape, np.nan)
            full[np.ix_(keep, keep)] = covariance(M[np.ix_(keep, keep)])
            cov = full[np.ix_(pub, pub)]
            ok = np.all(np.isfinite(cov))
            info = np.linalg.inv(cov) if ok else info
        removed = {n: w for n, w in removed.items() if not n.startswith("R_")}
        singular = [n for n in removed if n not in on_bounds]
        if singular and status is Status.CONVERGED:
            status, why = Status.SINGULAR, "not identifiable: " + ", ".join(singular)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
        rel = 100.0 * std / np.abs(theta)
    np.fill_diagonal(corr, 1.0)
    K = tuple(np.asarray(f.K) for f in flts)
    kc = tuple(float(np.max(np.diag(np.asarray(f.K) @ np.asarray(f.C)))) if f.K.size else 0.0 for f in flts)
    text = "filter error method: " + status.message if not why else f"filter error method: {status.value}: {why}"
    if status is Status.CONVERGED:
        text += f" after {it} iterations"
    low = [o for o in model.outputs if f"R_{o}" in spec.free
           and values[f"R_{o}"] <= 1.001 * float(tr.lo[spec.free.index(f"R_{o}")])]
    if low:
        text += ("; the measurement noise of " + ", ".join(low) + " is at its floor (not separable from the "
                 "process noise in these data)")
    if on_bounds:
        text += "; no process noise found in " + ", ".join(n[2:] for n in on_bounds) + " (F on its bound 0)"
    if any(k > 1.0 for k in kc):
        text += f"; diag(KC) reaches {max(kc):.3f} > 1: a correction overshoots its measurement"
    params = {n: values[n] for n in model.parameter_names + tuple(f"F_{s}" for s in spec.noisy)
              + tuple(e[0] for e in spec.off_diagonal)}
    params.update(dict(zip(free, theta.tolist())))
    rix = [spec.free.index(f"R_{o}") for o in model.outputs if f"R_{o}" in spec.free]
    thetas = np.array([r[0][pub] for r in rows])
    k = len(thetas)
    history = History(iteration=np.arange(k), stage=np.zeros(k, int), coupling=("filter error",) * k,
                      cost=np.array([r[1] for r in rows]),
                      det_R=np.array([np.prod(r[0][rix]) for r in rows]),
                      step_norm=np.r_[0.0, np.linalg.norm(np.diff(thetas, axis=0), axis=1)],
                      params={n: thetas[:, i] for i, n in enumerate(free)})
    es = tuple(np.asarray(nu) for nu in nus)
    empty = {m.name: {} for m in ms}
    result = EstimationResult(
        model=model.name, free=free, fixed=spec.fixed, params=params, start=dict(zip(free, theta0.tolist())),
        std=dict(zip(free, std.tolist())), rel_std_pct=dict(zip(free, rel.tolist())), maneuver_free=(),
        maneuver_params=empty, maneuver_std=dict(empty), correlation=corr,
        information=info, R=np.diag([values[f"R_{o}"] for o in model.outputs]),
        outputs=model.outputs, maneuvers=tuple(m.name for m in ms), residuals=es,
        model_outputs=tuple(np.asarray(d.Z) - e for d, e in zip(data, es)), iterations=it, history=history,
        stages=(StageRecord("filter error", (), max_iterations, it, status.value, text),),
        coupling="filter error", status=status, message=text, maneuver_std_corrected=dict(empty),
        cr_removed=removed, on_bounds=on_bounds, residual_diagnostics=diagnose(es, model.outputs, min(m.dt for m in ms)),
    )
    kc_on = any(k >= 1.0 - KC_MARGIN for k in kc)
    info = FilterInfo(
        form=spec.form, states=model.states, process_noise=spec.noisy,
        F=_F_matrix(model, spec, params), gain=K,
        prediction_covariance=tuple(np.asarray(f.P) for f in flts),
        innovation_covariance=tuple(np.asarray(f.G) for f in flts),
        riccati_error=tuple(float(f.riccati_error) for f in flts),
        spectral_radius=tuple(float(f.spectral_radius) for f in flts), kc_max=kc, kc_active=kc_on,
    )
    return dataclasses.replace(result, filter=info)


def _F_matrix(model, spec, params) -> np.ndarray:
    F = np.diag([params.get(f"F_{s}", 0.0) for s in model.states])
    for name, i, j in spec.off_diagonal:
        F[i, j] = params[name]
    return F
