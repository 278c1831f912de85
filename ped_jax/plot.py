"""Report plots of an estimation (matplotlib; PNG, PDF or SVG files).

Every function returns a :class:`matplotlib.figure.Figure` and, given ``path``,
saves it there in the format of its suffix: ``.png`` (raster, ``dpi``), ``.pdf``
or ``.svg`` (vector, for reports).  The figures are built with the
object-oriented API, not ``pyplot``: they work under any backend (Agg
included), need no display and are not kept alive by pyplot, so a batch run does
not pile up open figures.

* :func:`time_histories` - measured against model outputs, with the inputs;
* :func:`residuals` - the output errors with their ±2σ bands;
* :func:`convergence` - the parameters (their % offset from reference values
  where given, absolute values otherwise) and the cost / det R against the
  iteration, coupling stages marked;
* :func:`correlation` - the correlation matrix of the estimates as a heat map;
* :func:`compare` - several results or simulations (e.g. coupled against
  decoupled) over the same measurements;
* :func:`report` - all of the above for a result, written into a folder.

Axis labels carry the units of ``maneuver.units``, completed or overridden by
``units=``.  The data stay in SI units and radians; ``degrees=True`` shows every
channel in rad or rad/s in deg or deg/s (or ``degrees=["alpha", "q"]`` names the
channels).  The curves differ in colour (Okabe-Ito, colour-blind safe), dash
pattern and marker, so that they stay apart in grey print.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from ._data._maneuver import Maneuver
from ._oem._simulate import Simulation
from ._results import _plot_style as S
from ._results._results import CORRELATION_FLAG, EstimationResult

__all__ = ["compare", "convergence", "correlation", "report", "residuals", "time_histories"]

DPI = S.DPI
Degrees = bool | str | Sequence[str]
PathLike = str | os.PathLike


# -- data ---------------------------------------------------------------------------------------
def _result_index(result: EstimationResult, maneuver: Maneuver | None, index: int | None) -> int:
    n = len(result.maneuvers)
    if index is not None:
        if not 0 <= index < n:
            raise ValueError(f"index: {index} is out of range for a result of {n} maneuver(s)")
        i = index
    elif maneuver is None or n == 1:
        i = 0
    elif maneuver.name in result.maneuvers:
        i = result.maneuvers.index(maneuver.name)
    else:
        raise ValueError(f"maneuver {maneuver.name!r} is not one of the result's maneuvers "
                         f"{list(result.maneuvers)}; pass index=")
    if maneuver is not None and result.model_outputs[i].shape[0] != maneuver.n_samples:
        raise ValueError(
            f"maneuver {maneuver.name!r} has {maneuver.n_samples} samples but the result's maneuver "
            f"{result.maneuvers[i]!r} has {result.model_outputs[i].shape[0]}: not the same data"
        )
    return i


def _model_curves(obj, maneuver: Maneuver, index: int | None):
    """(output names, (N, ny) model outputs, a short description) of a result or simulation."""
    if isinstance(obj, EstimationResult):  # a filter error result's model outputs are the filter's predictions
        i = _result_index(obj, maneuver, index)
        return obj.outputs, np.asarray(obj.model_outputs[i]), f"{obj.coupling}, {obj.status.value}"
    if isinstance(obj, Simulation):
        if obj.outputs.shape[0] != maneuver.n_samples:
            raise ValueError(f"simulation of {obj.maneuver!r} has {obj.outputs.shape[0]} samples, "
                             f"maneuver {maneuver.name!r} has {maneuver.n_samples}")
        return obj.output_names, np.asarray(obj.outputs), (
            f"{obj.coupling} simulation" + (", diverged" if obj.diverged else ""))
    raise TypeError(f"expected an EstimationResult or a Simulation, got {type(obj).__name__}")


def _signal_panels(maneuver: Maneuver, curves: list[tuple[str, Sequence[str], np.ndarray]],
                   outputs, inputs, title: str, degrees, units) -> Figure:
    """Measured outputs with model curves, then the inputs, on shared time axes."""
    names_all = list(dict.fromkeys(n for _, names, _ in curves for n in names))
    outs = S.channels("outputs", outputs, names_all)
    ins = S.channels("inputs", inputs, list(maneuver.inputs))
    units = S.merged_units(maneuver.units, units)
    show = S.display(degrees, units, list(dict.fromkeys([*names_all, *maneuver.channels])))
    fig, axes = S.panels(len(outs) + len(ins), title)
    t = maneuver.time
    for ax, ch in zip(axes, outs):
        k, unit = show[ch]
        if ch in maneuver.outputs:
            ax.plot(t, k * maneuver.outputs[ch], **S.MEASURED)
        for j, (label, names, Y) in enumerate(curves):
            if ch in names:
                ax.plot(t, k * Y[:, list(names).index(ch)], label=label,
                        **S.curve_style(j, t.size, len(curves)))
        ax.set_ylabel(S.label(ch, unit), fontsize=9)
    for ax, ch in zip(axes[len(outs):], ins):
        k, unit = show[ch]
        ax.plot(t, k * maneuver.inputs[ch], color=S.INPUT_COLOR, lw=1.0)
        ax.set_ylabel(S.label(ch, unit), fontsize=9)
        ax.set_facecolor("#f4f7fb")
    S.legend(fig, axes)
    axes[-1].set_xlabel(S.label("time", maneuver.units.get("t", "s")))
    axes[-1].set_xlim(t[0], t[-1])
    return fig


# -- the plots ----------------------------------------------------------------------------------
def time_histories(
    result_or_sim: EstimationResult | Simulation,
    maneuver: Maneuver,
    *,
    outputs: Sequence[str] | None = None,
    inputs: Sequence[str] | None = None,
    index: int | None = None,
    title: str | None = None,
    path: PathLike | None = None,
    dpi: int = DPI,
    degrees: Degrees = False,
    units: Mapping[str, str] | None = None,
) -> Figure:
    """Measured against model outputs, one panel per channel, inputs below.

    For a filter error result (:func:`ped_jax.estimate_fem`) the model curve is the
    filter's one-step prediction (measurements minus innovations), labelled so.

    Arguments:
        result_or_sim: an :class:`~ped_jax.EstimationResult` or a :class:`~ped_jax.Simulation`.
        maneuver: the measured data (the result's maneuver: found by name, or ``index``).
        outputs, inputs: the channels to show (default: all).
        index: which of a multi-maneuver result's maneuvers.
        title: the figure title (default: model, maneuver, coupling and status).
        path: save the figure there (``.png``, ``.pdf``, ``.svg``).
        dpi: resolution of a PNG.
        degrees: show angles and rates in deg and deg/s: True for every channel whose
            unit is rad or rad/s, or the channel names (a channel without a unit is
            taken as radians).
        units: channel -> unit label, completing or overriding ``maneuver.units``.

    Returns:
        The figure.
    """
    names, Y, desc = _model_curves(result_or_sim, maneuver, index)
    model_name = getattr(result_or_sim, "model", None) or "model"
    fem = getattr(result_or_sim, "filter", None) is not None
    what = "filter-predicted" if fem else "model"
    title = title or f"{model_name}: maneuver {maneuver.name!r}, measured and {what} outputs"
    label = f"{'filter prediction' if fem else 'model'} ({desc})"
    fig = _signal_panels(maneuver, [(label, names, Y)], outputs, inputs, title, degrees, units)
    return S.finish(fig, path, dpi)


def residuals(
    result: EstimationResult,
    maneuver: Maneuver | None = None,
    *,
    outputs: Sequence[str] | None = None,
    index: int | None = None,
    title: str | None = None,
    path: PathLike | None = None,
    dpi: int = DPI,
    autocorrelation: bool = True,
    degrees: Degrees = False,
    units: Mapping[str, str] | None = None,
) -> Figure:
    """The output errors z - y of each channel, with ±2σ (σ from R) and their RMS.

    With ``maneuver`` the axis is its time and the labels carry its units;
    without it, the sample number.  Each panel's y-range holds the residuals and
    the ±2σ lines; the RMS, mean and σ stand above the panel, off the trace.  With
    ``autocorrelation`` each channel has a panel beside it: the residuals'
    autocorrelation up to the whiteness lag (``result.residual_diagnostics``, 1 s
    by default) with the ±1.96/√N band a white sequence stays in 95 % of the
    time.  The figure's first axes are the residual panels, then the
    autocorrelation panels.  For a filter error result the residuals are the
    innovations, and σ comes from their covariance G = C P Cᵀ + R
    (``result.filter.innovation_covariance``).

    Arguments:
        result: the estimate.
        maneuver: its measured data (optional: time axis and units).
        outputs, index, title, path, dpi, degrees, units: as for :func:`time_histories`.
        autocorrelation: draw the autocorrelation panels.

    Returns:
        The figure.
    """
    if not isinstance(result, EstimationResult):
        raise TypeError(f"result: expected an EstimationResult, got {type(result).__name__}")
    i = _result_index(result, maneuver, index)
    E = np.asarray(result.residuals[i])
    outs = S.channels("outputs", outputs, result.outputs)
    fem = result.filter is not None
    if fem:  # innovations: their covariance is G = C P Cᵀ + R, not R
        R = np.asarray(result.filter.innovation_covariance[i])
    else:
        R = np.asarray(result.R)
        R = R[i] if R.ndim == 3 else R
    units = S.merged_units(maneuver.units if maneuver is not None else {}, units)
    known = list(dict.fromkeys([*result.outputs, *(maneuver.channels if maneuver is not None else ())]))
    show = S.display(degrees, units, known)
    t = maneuver.time if maneuver is not None else np.arange(E.shape[0])
    what = "innovations z - ŷ (one step ahead)" if fem else "output residuals z - y"
    title = title or (f"{result.model}: {what}, maneuver {result.maneuvers[i]!r} "
                      f"({result.coupling}, {result.status.value})")
    if autocorrelation:
        fig, axes, acf_axes = S.residual_and_acf_panels(len(outs), title)
        S.acf_panels(acf_axes, E, [result.outputs.index(ch) for ch in outs], result, maneuver)
    else:
        fig, axes = S.panels(len(outs), title, row_height=1.7)
    for ax, ch in zip(axes, outs):
        k = result.outputs.index(ch)
        scale, unit = show[ch]
        sd = math.sqrt(max(float(R[k, k]), 0.0)) if np.isfinite(R[k, k]) else math.nan
        S.residual_panel(ax, t, scale * E[:, k], scale * sd, unit,
                         **(dict(what="innovation", source="G = CPCᵀ + R") if fem else {}))
        ax.set_ylabel("Δ" + S.label(ch, unit), fontsize=9)
    S.legend(fig, axes[:1])
    axes[-1].set_xlabel("time [s]" if maneuver is not None else "sample")
    axes[-1].set_xlim(t[0], t[-1])
    return S.finish(fig, path, dpi)


def _reference(reference, names: Sequence[str]) -> dict[str, float]:
    if reference is None:
        return {}
    if not isinstance(reference, Mapping):
        raise TypeError(f"reference: expected a mapping parameter -> value, got {type(reference).__name__}")
    ref = {}
    for n, v in reference.items():
        if n in names:
            try:
                ref[n] = float(v)
            except (TypeError, ValueError):
                raise TypeError(f"reference[{n!r}]: expected a number, got {v!r}") from None
            if not math.isfinite(ref[n]):
                raise ValueError(f"reference[{n!r}]: not a finite number ({v!r})")
    if not ref:
        raise ValueError(f"reference: none of {list(reference)} is among the parameters {list(names)}")
    return ref


def _per_maneuver_reference(reference, qualified: Sequence[str]):
    """``reference`` with a plain per-maneuver name (``"x0_q"``) given to each of its qualified ones."""
    if not isinstance(reference, Mapping):
        return reference
    out = dict(reference)
    for q in qualified:
        plain = q.split("[", 1)[0]  # a parameter name holds no "["; a maneuver name may
        if plain in reference and q not in reference:
            out[q] = reference[plain]
    return out


def convergence(
    result: EstimationResult,
    reference: Mapping[str, float] | None = None,
    *,
    params: Sequence[str] | None = None,
    title: str | None = None,
    path: PathLike | None = None,
    dpi: int = DPI,
) -> Figure:
    """The convergence history: parameters and cost against the iteration.

    The parameters with a nonzero ``reference`` value (e.g. the true values of a
    simulation, or published estimates) share one panel of their offsets from it
    in percent; every other parameter gets a small panel of its own with its
    absolute value (and its reference line, if that is 0).  Below: the ML cost
    and det R (log scale).  Coupling stages are shaded and named in a strip above
    the panels; a stage starts by re-evaluating the previous estimates under its
    coupling, at the same iteration.

    Every estimated parameter is shown: the model's, then the per-maneuver initial
    states and biases, qualified as in ``result.correlation_names`` (``"x0_q[m1]"``).

    Arguments:
        result: the estimate.
        reference: parameter -> reference value (optional, for some or all parameters;
            a per-maneuver one qualified, or plain for every maneuver: ``"x0_q"``).
        params: the parameters to show (default: all in the history).
        title, path, dpi: as for :func:`time_histories`.

    Returns:
        The figure.
    """
    if not isinstance(result, EstimationResult):
        raise TypeError(f"result: expected an EstimationResult, got {type(result).__name__}")
    h = dataclasses.replace(result.history, params={**result.history.params, **result.history.maneuver_params})
    names = S.channels("params", params, list(h.params))
    ref = _reference(_per_maneuver_reference(reference, list(result.history.maneuver_params)), names)
    pct = [n for n in names if ref.get(n, 0.0) != 0.0]
    absolute = [n for n in names if n not in pct]
    ncols = min(4, max(1, len(absolute)))
    nrows = math.ceil(len(absolute) / ncols)
    heights = [0.42] + [2.4] * bool(pct) + [1.3] * nrows + [1.2, 1.2]
    fig = Figure(figsize=(10, sum(heights) + 1.0), layout="constrained")
    gs = fig.add_gridspec(len(heights), ncols, height_ratios=heights)
    param_axes = S.parameter_panels(fig, gs, h, pct, absolute, ref, reference is not None)
    cost_ax, det_ax = S.cost_panels(fig, gs, h, param_axes[0] if param_axes else None)
    all_axes = param_axes + [cost_ax, det_ax]
    for ax in all_axes:
        ax.grid(True, lw=0.4, alpha=0.6)
    cost_ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    S.stage_marks(all_axes, h, fig.add_subplot(gs[0, :], sharex=cost_ax))
    how = "filter error method" if result.filter is not None else f"final coupling {result.coupling}"
    fig.suptitle(title or (f"{result.model}: convergence ({result.status.value} after "
                           f"{result.iterations} iterations, {how})"), fontsize=11)
    return S.finish(fig, path, dpi)
def correlation(
    result: EstimationResult,
    *,
    threshold: float = CORRELATION_FLAG,
    title: str | None = None,
    path: PathLike | None = None,
    dpi: int = DPI,
) -> Figure:
    """The correlation matrix of the estimates as a heat map with its values.

    Pairs beyond ``threshold`` (default 0.9) are framed; entries without a CR
    bound (unidentifiable parameters) are grey.
    """
    if not isinstance(result, EstimationResult):
        raise TypeError(f"result: expected an EstimationResult, got {type(result).__name__}")
    names = list(getattr(result, "correlation_names", result.free))
    C = np.asarray(result.correlation, dtype=float)
    n = len(names)
    size = min(11.0, 2.6 + 0.62 * n)
    fig = Figure(figsize=(size + 1.2, size), layout="constrained")
    ax = fig.add_subplot()
    masked = np.ma.masked_invalid(C)
    import matplotlib as mpl

    cmap = mpl.colormaps["RdBu_r"].with_extremes(bad="0.8")
    im = ax.imshow(masked, cmap=cmap, vmin=-1.0, vmax=1.0)
    fs = 9 if n <= 8 else 7.5 if n <= 14 else 6
    for i in range(n):
        for j in range(n):
            v = C[i, j]
            if not np.isfinite(v):
                ax.text(j, i, "n/a", ha="center", va="center", fontsize=fs, color="0.3")
                continue
            strong = i != j and abs(v) > threshold
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=fs,
                    color="white" if abs(v) > 0.6 else "black", fontweight="bold" if strong else "normal")
            if strong:
                ax.add_patch(mpl.patches.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="black", lw=1.6))
    ax.set_xticks(range(n), names, rotation=60, ha="right", rotation_mode="anchor", fontsize=fs + 0.5)
    ax.set_yticks(range(n), names, fontsize=fs + 0.5)
    cb = fig.colorbar(im, ax=ax, shrink=0.8)
    cb.set_label("correlation coefficient")
    hc = [(a, b, r) for a, b, r in _pairs(names, C) if abs(r) > threshold]
    sub = f"{len(hc)} pair(s) with |ρ| > {threshold:g} (framed)" if hc else f"no pair with |ρ| > {threshold:g}"
    ax.set_title(title or f"{result.model}: correlation of the estimates\n{sub}", fontsize=10)
    return S.finish(fig, path, dpi)


def _pairs(names, C):
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if np.isfinite(C[i, j]):
                yield names[i], names[j], float(C[i, j])


def compare(
    results: Mapping[str, EstimationResult | Simulation],
    maneuver: Maneuver,
    *,
    outputs: Sequence[str] | None = None,
    inputs: Sequence[str] | None = None,
    index: int | None = None,
    title: str | None = None,
    path: PathLike | None = None,
    dpi: int = DPI,
    degrees: Degrees = False,
    units: Mapping[str, str] | None = None,
) -> Figure:
    """Several results or simulations over the same measurements, e.g.
    ``{"coupled": r1, "decoupled": r2}``: one panel per output, inputs below.

    A label gets the result's coupling and status (or "diverged") appended.  The
    curves differ in colour, dash pattern and marker.

    Arguments:
        results: label -> :class:`~ped_jax.EstimationResult` or :class:`~ped_jax.Simulation`.
        maneuver, outputs, inputs, index, title, path, dpi, degrees, units: as for
            :func:`time_histories`.

    Returns:
        The figure.
    """
    if not isinstance(results, Mapping) or not results:
        raise TypeError("results: expected a non-empty mapping label -> EstimationResult or Simulation")
    curves = []
    for label, obj in results.items():
        names, Y, desc = _model_curves(obj, maneuver, index)
        curves.append((f"{label} ({desc})", names, Y))
    title = title or f"maneuver {maneuver.name!r}: " + " vs ".join(map(str, results))
    fig = _signal_panels(maneuver, curves, outputs, inputs, title, degrees, units)
    return S.finish(fig, path, dpi)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "maneuver"


def report(
    result: EstimationResult,
    maneuvers: Maneuver | Sequence[Maneuver],
    directory: PathLike,
    *,
    reference: Mapping[str, float] | None = None,
    extra: Mapping[str, EstimationResult | Simulation] | None = None,
    dpi: int = DPI,
    formats: str | Sequence[str] = ("png",),
    degrees: Degrees = False,
    units: Mapping[str, str] | None = None,
) -> list[Path]:
    """Write every plot of ``result`` into ``directory``; returns the file paths.

    ``time_histories_<maneuver>``, ``residuals_<maneuver>`` per maneuver,
    ``convergence`` and ``correlation``; with ``extra`` (label -> result or
    simulation of the same maneuver) also ``compare_<maneuver>``; each in every
    format of ``formats``.

    Arguments:
        result: the estimate.
        maneuvers: its measured data, one maneuver or several (in the result's order).
        directory: the folder (made if missing).
        reference: reference values for :func:`convergence`.
        extra: further results or simulations for :func:`compare`.
        dpi: resolution of the PNG files.
        formats: file formats, e.g. ``("png", "pdf")`` or ``"svg"`` (PDF and SVG are vector).
        degrees, units: as for :func:`time_histories`.

    Returns:
        The paths written, figure by figure, each figure in the order of ``formats``.
    """
    fmts = S.formats(formats)
    ms = [maneuvers] if isinstance(maneuvers, Maneuver) else list(maneuvers)
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    seen: dict[str, int] = {}

    def save(stem: str, fig: Figure) -> None:
        for f in fmts:
            paths.append(d / f"{stem}.{f}")
            S.finish(fig, paths[-1], dpi)

    for i, m in enumerate(ms):
        tag = _safe(m.name)
        seen[tag] = seen.get(tag, 0) + 1
        if seen[tag] > 1:
            tag = f"{tag}_{seen[tag]}"
        idx = i if len(ms) == len(result.maneuvers) else None
        signal = dict(index=idx, degrees=degrees, units=units)
        save(f"time_histories_{tag}", time_histories(result, m, **signal))
        save(f"residuals_{tag}", residuals(result, m, **signal))
        if extra:
            mine = {k: v for k, v in extra.items() if not isinstance(v, Simulation) or v.maneuver == m.name}
            if mine:
                save(f"compare_{tag}", compare({"estimate": result, **mine}, m, **signal))
    save("convergence", convergence(result, reference))
    if len(getattr(result, "correlation_names", result.free)) > 1:
        save("correlation", correlation(result))
    return paths
