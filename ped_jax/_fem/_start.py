"""Starting the filter error method where an engineer starts: from an output error estimate.

``estimate_fem(model, maneuvers, start=<EstimationResult>)`` takes the output error
method's estimates as the start of θ (and of the per-maneuver parameters the call
estimates), the process noise from that estimate's residuals, R from the innovations
(as always), and reports the output error stages and the filter error stage as one
schedule: the result's ``stages`` and ``history`` hold both, ``iterations`` counts all.

The process noise from the residuals: a residual e of the channel measuring state i,
left by process noise of intensity F_i², is close to a first-order Gauss-Markov
process plus white measurement noise.  Its autocovariance at lags k >= 1 is then
σ² aᵏ (the white noise adds to lag 0 only), so a = c₂/c₁, the correlation time
τ = -Δt/ln a, σ² = c₁²/c₂ and F_i = σ √(2/τ) (the white-noise intensity that keeps
σ² in a first-order lag of time constant τ).  On the lateral gust example (a 0.3° rms
first-order side gust, τ = 1 s) it gives F_β within a factor two of the truth.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._model._model import Model
from .._oem._problem import split_qualified
from .._results._history import History
from .._results._results import EstimationResult

MIN_CORRELATION = math.exp(-1.0)
"""a = c₂/c₁ is taken in [this, 1 - Δt/T]: τ between Δt and the record's duration."""


def _intensity(e: np.ndarray, dt: float) -> float | None:
    """F from one residual (see the module text); None where its autocovariance gives none."""
    e = np.asarray(e, dtype=np.float64)
    e = e[np.isfinite(e)]
    n = e.size
    if n < 8:
        return None
    e = e - e.mean()
    c1, c2 = float(e[1:] @ e[:-1]) / n, float(e[2:] @ e[:-2]) / n
    if not (c1 > 0 and c2 > 0):
        return None
    a = min(max(c2 / c1, MIN_CORRELATION), 1.0 - 1.0 / n)
    tau = -dt / math.log(a)
    var = min(c1 * c1 / c2, float(e @ e) / n)
    return math.sqrt(2.0 * var / tau)


def noise_from_residuals(model: Model, ms, prior: EstimationResult, states) -> dict[str, float]:
    """state -> start of its F entry from ``prior``'s residuals (states without a usable residual: absent)."""
    out = {}
    for s in states:
        ch = model.measurement_channel(s)
        if ch not in prior.outputs:
            continue
        j = prior.outputs.index(ch)
        vals = [_intensity(e[:, j], m.dt) for e, m in zip(prior.residuals, ms) if e.ndim == 2]
        vals = [v for v in vals if v is not None and v > 0]
        if vals:
            out[s] = float(np.mean(vals))
    return out


def start_from(model: Model, prior: EstimationResult) -> dict[str, float]:
    """The model parameters' start values from ``prior`` (its estimates of this model's parameters)."""
    if not isinstance(prior, EstimationResult):
        raise TypeError(f"start: expected a mapping name -> value or an EstimationResult, got {type(prior).__name__}")
    missing = [n for n in model.parameter_names if n not in prior.params]
    if len(missing) == len(model.parameter_names) and missing:
        raise ValueError(f"start: the EstimationResult of model {prior.model!r} holds none of the parameters of "
                         f"model {model.name!r}")
    return {n: float(prior.params[n]) for n in model.parameter_names if n in prior.params}


def noise_start(model: Model, ms, prior: EstimationResult, process_noise) -> tuple[dict, dict]:
    """(``process_noise`` as state -> start or None, the starts taken from ``prior``): a filter error
    ``prior``'s own F entries, else F from an output error ``prior``'s residuals; given values kept."""
    states = model.states if process_noise is None else [process_noise] if isinstance(process_noise, str) \
        else list(process_noise)
    given = dict(process_noise) if isinstance(process_noise, dict) else {}
    open_ = [s for s in states if given.get(s) is None]
    if prior.filter is not None:
        taken = {s: float(prior.params[f"F_{s}"]) for s in open_ if prior.params.get(f"F_{s}", 0.0) > 0}
    else:
        taken = noise_from_residuals(model, ms, prior, open_)
    return {s: given.get(s, taken.get(s)) for s in states}, taken


def maneuver_starts(prior: EstimationResult, qualified_names) -> dict[str, float]:
    """``prior``'s values of the per-maneuver parameters the filter error call estimates, by qualified name."""
    out = {}
    for q in qualified_names:
        name, m = split_qualified(q)
        if m in prior.maneuver_params and name in prior.maneuver_params[m]:
            out[q] = float(prior.maneuver_params[m][name])
    return out


def _joined_history(a: History, b: History) -> History:
    """``a``'s rows, then ``b``'s, ``b``'s stages numbered after ``a``'s; parameters one lacks are NaN there."""
    na, nb = len(a), len(b)
    pad = lambda d, e, n, m: {k: np.r_[d.get(k, np.full(n, np.nan)), e.get(k, np.full(m, np.nan))]  # noqa: E731
                              for k in list(d) + [k for k in e if k not in d]}
    last = int(a.stage.max()) + 1 if na else 0
    return History(
        iteration=np.arange(na + nb), stage=np.r_[a.stage, b.stage + last].astype(int),
        coupling=tuple(a.coupling) + tuple(b.coupling), cost=np.r_[a.cost, b.cost], det_R=np.r_[a.det_R, b.det_R],
        step_norm=np.r_[a.step_norm, b.step_norm], params=pad(a.params, b.params, na, nb),
        maneuver_params=pad(a.maneuver_params, b.maneuver_params, na, nb))


def after(prior: EstimationResult, result: EstimationResult, noise_start: dict[str, float]) -> EstimationResult:
    """``result`` (the filter error stage) with ``prior``'s stages before it: one schedule as it ran."""
    F = ", ".join(f"F_{s} {v:.3g}" for s, v in noise_start.items())
    text = (f"{result.message} (started from the output error estimate: {len(prior.stages)} stages, "
            f"{prior.iterations} iterations, {prior.status.value}" + (f"; process noise from its residuals: {F})"
                                                                       if F else ")"))
    stage = dataclasses.replace(result.stages[-1], message=text)
    return dataclasses.replace(result, stages=tuple(prior.stages) + (stage,),
                               history=_joined_history(prior.history, result.history),
                               iterations=prior.iterations + result.iterations, message=text)
