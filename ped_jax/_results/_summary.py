"""The text of :meth:`EstimationResult.summary`: parameter and maneuver tables, reference offsets, notes."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .._model._model import Model
    from ._modal import Modes
    from ._results import EstimationResult


def _fixed_value(r, name: str) -> float:
    """A fixed parameter's value; the filter error method's fixed measurement noise ``R_<output>``
    is not a model parameter and stands on R's diagonal."""
    if name in r.params or not name.startswith("R_") or name[2:] not in r.outputs:
        return r.params[name]
    i = r.outputs.index(name[2:])
    return float((r.R if r.R.ndim == 2 else r.R[0])[i, i])


def summary_text(r: EstimationResult, reference: Mapping[str, float] | None,
                 modes: Model | Modes | None) -> str:
    """The text of :meth:`EstimationResult.summary` (``modes`` as given there)."""
    missing = missing_std(r)
    ref, m_ref = _reference(r, reference)
    found = r._modes(modes)
    lines = [
        f"ped_jax estimation: {r.model}  ({len(r.maneuvers)} maneuver(s), "
        f"{sum(res.shape[0] for res in r.residuals)} samples)",
        f"status: {r.status.value} - {r.message}",
    ]
    if r.fallback:
        lines.append(f"fallback: {r.fallback}")
    how = (f"final coupling: {r.coupling}" if r.filter is None else
           f"method: filter error ({r.filter.form} Kalman filter)")
    lines.append(
        f"iterations: {r.iterations}   {how}   "
        f"cost: {_cell(r.cost, 0, '.6g')}   det R: {_cell(r.det_R, 0, '.4g')}"
    )
    if r.filter is None:
        lines.append("schedule: " + ";  ".join(
            f"{s.coupling} {s.iterations}/{s.max_iterations} ({s.status})" for s in r.stages
        ))
    lines += _step_lines(r)
    lines += _parameter_table(r, ref)
    lines += _why_missing(r, missing)
    if r.filter is not None:
        lines += _process_noise_lines(r)
    if ref or m_ref:
        lines.append("offset: estimate - reference, in % of |reference| and in classical CR std")
    if r.fixed:
        lines.append("fixed: " + ", ".join(f"{n} = {_fixed_value(r, n):.6g}" for n in r.fixed))
    if any(r.maneuver_params.values()):
        lines += _maneuver_table(r, m_ref)
    Rs = r.R if r.R.ndim == 3 else r.R[None]
    for k, Rm in enumerate(Rs):
        label = "" if r.R.ndim == 2 else f" [{r.maneuvers[k]}]"
        lines += [("" if k else "\n") + f"output noise std (sqrt diag R){label}: " + ", ".join(
            f"{o} {_cell(math.sqrt(Rm[i, i]) if Rm[i, i] >= 0 else math.nan, 0, '.4g')}"
            for i, o in enumerate(r.outputs))]
    if r.filter is not None:  # the filter error method: the innovation covariance G beside R (issue 24)
        lines += r.filter.innovation_lines(r.outputs, r.maneuvers)
    lines.append(_correlation_line(r, missing))
    lines += _residual_lines(r)
    if r.filter is not None:
        lines += _filter_lines(r)
    if found is not None:
        lines += ["", found.table()]
    return "\n".join(lines)


_QUALIFIED = re.compile(r"^(.+)\[(.+)\]$")


def _reference(r: EstimationResult, reference) -> tuple[dict[str, float], dict[tuple[str, str], float]]:
    """The reference values of model parameters, and of per-maneuver ones by (maneuver, name).

    A per-maneuver parameter is named as ``start=`` names it: plain for every maneuver
    (``"x0_q"``) or qualified for one (``"x0_q[m1]"``), which wins over the plain name."""
    if reference is None:
        return {}, {}
    if not isinstance(reference, Mapping):
        raise TypeError(f"reference: expected a mapping parameter name -> value, got {type(reference).__name__}")
    from .._data._maneuver import real_number

    ref, plain, one = {}, {}, {}
    for key, value in reference.items():
        v = real_number(f"reference[{key!r}]", value)
        q = _QUALIFIED.match(key) if isinstance(key, str) else None
        targets = [(m, key) for m, vals in r.maneuver_params.items() if key in vals]
        if key in r.params:
            ref[key] = v
        elif q and q.group(2) in r.maneuver_params and q.group(1) in r.maneuver_params[q.group(2)]:
            one[(q.group(2), q.group(1))] = v
        elif targets:
            plain.update({t: v for t in targets})
        else:
            per = {n: m for m, vals in r.maneuver_params.items() for n in vals}
            example = next(iter(per.items()), None)
            base = q.group(1) if q else key
            if isinstance(base, str) and re.fullmatch(r"bias_.+_dot", base) and f"dot_bias_{base[5:-4]}" in per:
                new = f"dot_bias_{base[5:-4]}" + (f"[{q.group(2)}]" if q else "")
                raise ValueError(f"reference: {key!r} is the old name of the bias of state {base[5:-4]!r}'s "
                                 f"equation; it is now {new!r}")
            raise ValueError(f"reference: {key!r} is not a parameter of this result (parameters: "
                             f"{', '.join(list(r.params) + list(per))}" + (
                                 f"; a per-maneuver one plain, or qualified: '{example[0]}[{example[1]}]'"
                                 if example else "") + ")")
    return ref, plain | one


def _offsets(value: float, ref: float | None, sd: float | None) -> str:
    """The reference columns: reference, offset in %, offset in CR std (blank without a reference)."""
    if ref is None:
        return f"  {'':>13}  {'':>9}  {'':>10}"
    pct = 100.0 * (value - ref) / abs(ref) if ref != 0 else math.nan
    in_std = (value - ref) / sd if sd is not None and math.isfinite(sd) and sd > 0 else math.nan
    signed = lambda x, w: f"{x:>+{w}.3g}" if math.isfinite(x) else f"{'n/a':>{w}}"  # noqa: E731
    return f"  {ref:>13.6g}  {signed(pct, 9)}  {signed(in_std, 10)}"


def _parameter_table(r: EstimationResult, ref: dict[str, float]) -> list[str]:
    w = max([9] + [len(n) for n in r.free])
    extra = f"  {'reference':>13}  {'offset %':>9}  {'offset/std':>10}" if ref else ""
    lines = ["", f"{'parameter':<{w}}  {'start':>13}  {'estimate':>13}  {'CR std':>11}  {'std %':>8}  "
             f"{'corrected':>11}{extra}", "-" * (w + 67 + len(extra))]
    for n in r.free:
        note = f"  ON {r.on_bounds[n].upper()}" if n in r.on_bounds else ""
        cols = _offsets(r.params[n], ref.get(n), r.std[n]) if ref else ""
        lines.append(
            f"{n:<{w}}  {r.start[n]:>13.6g}  {r.params[n]:>13.6g}  "
            f"{_cell(r.std[n], 11, '.4g')}  {_cell(r.rel_std_pct[n], 8, '.3g')}  "
            f"{_cell(r.std_corrected.get(n, math.nan), 11, '.4g')}{cols}{note}".rstrip()
        )
    return lines


def _maneuver_table(r: EstimationResult, m_ref: dict[tuple[str, str], float]) -> list[str]:
    """The per-maneuver parameters with the columns of the parameter table ("fixed" for a fixed one)."""
    # the widths of old (14, 18) unless a name needs more: one space at least between columns
    wm = max([14] + [len(m) + 1 for m, vals in r.maneuver_params.items() if vals])
    wn = max([18] + [len(n) + 1 for vals in r.maneuver_params.values() for n in vals])
    extra = f"  {'reference':>13}  {'offset %':>9}  {'offset/std':>10}" if m_ref else ""
    lines = ["", f"{'maneuver':<{wm}}{'parameter':<{wn}}{'start':>13}  {'estimate':>13}  {'CR std':>11}  "
             f"{'std %':>8}  {'corrected':>11}{extra}", "-" * (wm + wn + 65 + len(extra))]
    for m, vals in r.maneuver_params.items():
        for n, v in vals.items():
            start = r.maneuver_start.get(m, {}).get(n)
            sd = r.maneuver_std.get(m, {}).get(n)
            if sd is None:
                bounds = f"{'fixed':>11}  {'':>8}  {'':>11}"
            else:
                pct = 100.0 * sd / abs(v) if v != 0 and math.isfinite(sd) else math.nan
                bounds = (f"{_cell(sd, 11, '.4g')}  {_cell(pct, 8, '.3g')}  "
                          f"{_cell(r.maneuver_std_corrected.get(m, {}).get(n, math.nan), 11, '.4g')}")
            cols = _offsets(v, m_ref.get((m, n)), sd) if m_ref else ""
            lines.append(f"{m:<{wm}}{n:<{wn}}{_cell(start, 13, '.6g')}  {v:>13.6g}  {bounds}{cols}".rstrip())
    return lines


STEP_LINES = 8  # at most this many of the history's step notes; the rest counted


def _step_lines(r: EstimationResult) -> list[str]:
    """The iterations whose step raised the cost or was rejected (:meth:`History.steps`)."""
    notes = r.history.steps()
    if len(notes) <= STEP_LINES + 1:
        return notes
    return notes[:STEP_LINES] + [f"... and {len(notes) - STEP_LINES} more (result.history.steps())"]


def _cell(v, width: int, fmt: str) -> str:
    """``v`` formatted, or "n/a" where it is not a finite number."""
    return f"{v:>{width}{fmt}}" if v is not None and math.isfinite(v) else f"{'n/a':>{width}}"


def missing_std(r: EstimationResult) -> dict[str, str]:
    """Free parameter (per-maneuver ones qualified) -> why it has no CR std."""
    diverged = r.status.value == "diverged"
    if diverged:
        why = "diverged: no stage gave estimates, so there is no information matrix"
    elif r.status.value == "singular":
        why = "singular information matrix: not identifiable"
    else:
        why = "the information matrix is not finite"
    stds = {**r.std, **{f"{n}[{m}]": v for m, vals in r.maneuver_std.items() for n, v in vals.items()}}
    return {n: why if diverged else r.cr_removed.get(n, why)
            for n in r.correlation_names if not math.isfinite(stds.get(n, math.nan))}


def _why_missing(r: EstimationResult, missing: dict[str, str]) -> list[str]:
    lines = []
    for why in dict.fromkeys(missing.values()):
        group = [n for n, w in missing.items() if w == why]
        names = "every parameter" if len(group) == len(r.correlation_names) else ", ".join(group)
        lines.append(f"CR std not available for {names} ({why})")
    if r.cr_removed and len(r.cr_removed) < len(r.correlation_names):
        lines.append(f"the other CR std are conditional on {', '.join(r.cr_removed)} held at "
                     "the values above")
    zero = [n for n in r.free if n not in missing and not math.isfinite(r.rel_std_pct[n])]
    if zero:
        lines.append(f"std % n/a for {', '.join(zero)}: the estimate is 0")
    return lines


def _correlation_line(r: EstimationResult, missing: dict[str, str]) -> str:
    if missing and len(missing) == len(r.correlation_names):
        return "correlations: not available (no CR bounds, see above)"
    hc = r.high_correlations
    text = "correlations above 0.9: " + (", ".join(f"{a}/{b} {c:+.3f}" for a, b, c in hc) if hc else "none")
    return text + (f" (not available for {', '.join(missing)})" if missing else "")


def _residual_lines(r: EstimationResult) -> list[str]:
    d = r.residual_diagnostics
    if d is None:
        return []
    what = "residuals" if r.filter is None else "innovations"
    lag1 = ", ".join(f"{o} {d.lag1[o]:+.2f}" for o in d.outputs)
    span = f"lags 1-{d.max_lag} ({d.max_lag * d.dt:.3g} s)"
    if d.coloured:
        advice = ("  the classical CR std assume white residuals and are too small: report the corrected ones"
                  if r.filter is None else
                  "  the CR std assume white innovations and are too small: the model or its process noise "
                  "misses part of the dynamics")
        return [f"{what}: COLOURED ({', '.join(d.coloured)}; {span} outside ±1.96/√N: " + ", ".join(
            f"{o} {100 * d.outside[o]:.0f} %" for o in d.coloured) + f"); lag-1 autocorrelation {lag1}", advice]
    return [f"{what}: white ({span} within ±1.96/√N as for white noise); lag-1 autocorrelation {lag1}"]


def _process_noise_lines(r: EstimationResult) -> list[str]:
    """Which states the process noise drives (its entries F_<state> are in the table above)."""
    f = r.filter
    quiet = [s for s in f.states if s not in f.process_noise]
    driven = ", ".join(f.process_noise) or "no state"
    entries = ", ".join(f"F_{s}" for s in f.process_noise)
    text = (f"process noise in {driven}" + (f" ({entries} above, in the state's unit/s/√Hz)" if entries else "")
            + (f"; none in {', '.join(quiet)}" if quiet else ""))
    return [text, "corrected CR std: not computed by the filter error method"]


def _filter_lines(r: EstimationResult) -> list[str]:
    """Per maneuver, the checks of the Kalman filter at the estimates."""
    f = r.filter
    w = max([9] + [len(m) + 1 for m in r.maneuvers])
    where = "; the model linearised at each maneuver's first sample" if f.form == "steady-state" else ""
    lines = ["", f"Kalman filter ({f.form}{where})",
             f"{'maneuver':<{w}}  {'spectral radius Φ(I-KC)':>23}  {'max diag(KC)':>12}  {'Riccati residual':>16}",
             "-" * (w + 57)]
    for k, m in enumerate(r.maneuvers):
        rho, kc, err = (_at(v, k) for v in (f.spectral_radius, f.kc_max, f.riccati_error))
        flags = ["UNSTABLE"] * (rho >= 1.0) + ["KC > 1"] * (kc > 1.0)  # False for NaN
        lines.append(f"{m:<{w}}  {_cell(rho, 23, '.6f')}  {_cell(kc, 12, '.4f')}  {_cell(err, 16, '.2e')}"
                     + "".join(f"  {x}" for x in flags))
    lines += ["a stable filter has spectral radius < 1; diag(KC) <= 1: no correction overshoots its measurement",
              "constraint diag(KC) <= 1: " + ("ACTIVE (it holds the estimate on its boundary)" if f.kc_active
                                              else "not active")]
    return lines


def _at(values, k: int) -> float:
    return float(values[k]) if k < len(values) else math.nan
