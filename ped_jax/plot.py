"""Report plots of an estimation (matplotlib; PNG files).

Every function returns a :class:`matplotlib.figure.Figure` and, given ``path``,
saves it there (the format follows the extension; PNG is the usual one).  The
figures are built with the object-oriented API, not ``pyplot``: they work under
any backend (Agg included), need no display and are not kept alive by pyplot,
so a batch run does not pile up open figures.

* :func:`time_histories` - measured against model outputs, with the inputs;
* :func:`residuals` - the output errors with their ±2σ bands;
* :func:`convergence` - the parameters (or their % offset from reference
  values) and the cost / det R against the iteration, coupling stages marked;
* :func:`correlation` - the correlation matrix of the estimates as a heat map;
* :func:`compare` - several results or simulations (e.g. coupled against
  decoupled) over the same measurements;
* :func:`report` - all of the above for a result, written into a folder.

Axis labels take their units from ``maneuver.units`` where known.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from ._maneuver import Maneuver
from ._residuals import WHITE_LEVEL, WHITENESS_LAG_S, autocorrelation
from ._results import CORRELATION_FLAG, EstimationResult
from ._simulate import Simulation

__all__ = ["compare", "convergence", "correlation", "report", "residuals", "time_histories"]

MEASURED = dict(color="0.15", lw=1.0, label="measured")
INPUT_COLOR = "tab:blue"
COLORS = ("tab:red", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:cyan", "tab:olive")
STYLES = ("-", "--", "-.", ":")
DPI = 150


# -- helpers ------------------------------------------------------------------------------
def _label(name: str, units: Mapping[str, str] | None) -> str:
    unit = (units or {}).get(name)
    return f"{name} [{unit}]" if unit else name


def _finish(fig: Figure, path, dpi: int) -> Figure:
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi)
    return fig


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
    if isinstance(obj, EstimationResult):
        i = _result_index(obj, maneuver, index)
        return obj.outputs, np.asarray(obj.model_outputs[i]), f"{obj.coupling}, {obj.status.value}"
    if isinstance(obj, Simulation):
        if obj.outputs.shape[0] != maneuver.n_samples:
            raise ValueError(f"simulation of {obj.maneuver!r} has {obj.outputs.shape[0]} samples, "
                             f"maneuver {maneuver.name!r} has {maneuver.n_samples}")
        return obj.output_names, np.asarray(obj.outputs), (
            f"{obj.coupling} simulation" + (", diverged" if obj.diverged else ""))
    raise TypeError(f"expected an EstimationResult or a Simulation, got {type(obj).__name__}")


def _channels(field: str, wanted, available: Sequence[str]) -> list[str]:
    if wanted is None:
        return list(available)
    if isinstance(wanted, str):
        wanted = [wanted]
    wanted = list(wanted)
    bad = [c for c in wanted if c not in available]
    if bad:
        raise ValueError(f"{field}: {bad} not among {list(available)}")
    return wanted


def _legend(fig: Figure, axes) -> None:
    """One legend for the figure, below the panels (not over the data)."""
    seen: dict[str, object] = {}
    for ax in axes:
        for hnd, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, hnd)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="outside lower center", fontsize=8,
                   ncols=min(len(seen), 4), frameon=False)


def _panels(n_rows: int, title: str, width: float = 10.0, row_height: float = 1.55):
    fig = Figure(figsize=(width, 1.0 + row_height * n_rows), layout="constrained")
    axes = fig.subplots(n_rows, 1, sharex=True, squeeze=False)[:, 0]
    fig.suptitle(title, fontsize=11)
    for ax in axes:
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.yaxis.set_major_locator(MaxNLocator(nbins=4))
    return fig, axes


def _signal_panels(maneuver: Maneuver, curves: list[tuple[str, Sequence[str], np.ndarray, dict]],
                   outputs, inputs, title: str) -> Figure:
    """Measured outputs with model curves, then the inputs, on shared time axes."""
    names_all = list(dict.fromkeys(n for _, names, _, _ in curves for n in names))
    outs = _channels("outputs", outputs, names_all)
    ins = _channels("inputs", inputs, list(maneuver.inputs))
    fig, axes = _panels(len(outs) + len(ins), title)
    t = maneuver.time
    for ax, ch in zip(axes, outs):
        if ch in maneuver.outputs:
            ax.plot(t, maneuver.outputs[ch], **MEASURED)
        for label, names, Y, style in curves:
            if ch in names:
                ax.plot(t, Y[:, list(names).index(ch)], label=label, **style)
        ax.set_ylabel(_label(ch, maneuver.units), fontsize=9)
    for ax, ch in zip(axes[len(outs):], ins):
        ax.plot(t, maneuver.inputs[ch], color=INPUT_COLOR, lw=1.0)
        ax.set_ylabel(_label(ch, maneuver.units), fontsize=9)
        ax.set_facecolor("#f4f7fb")
    _legend(fig, axes)
    axes[-1].set_xlabel(_label("time", {"time": maneuver.units.get("t", "s")}))
    axes[-1].set_xlim(t[0], t[-1])
    return fig


# -- the plots ------------------------------------------------------------------------------
def time_histories(
    result_or_sim: EstimationResult | Simulation,
    maneuver: Maneuver,
    *,
    outputs: Sequence[str] | None = None,
    inputs: Sequence[str] | None = None,
    index: int | None = None,
    title: str | None = None,
    path: str | os.PathLike | None = None,
    dpi: int = DPI,
) -> Figure:
    """Measured against model outputs, one panel per channel, inputs below.

    Arguments:
        result_or_sim: an :class:`~ped_jax.EstimationResult` or a :class:`~ped_jax.Simulation`.
        maneuver: the measured data (the result's maneuver: found by name, or ``index``).
        outputs, inputs: the channels to show (default: all).
        index: which of a multi-maneuver result's maneuvers.
        title: the figure title (default: model, maneuver, coupling and status).
        path: save the figure there.
    """
    names, Y, desc = _model_curves(result_or_sim, maneuver, index)
    model_name = getattr(result_or_sim, "model", None) or "model"
    label = f"model ({desc})"
    title = title or f"{model_name}: maneuver {maneuver.name!r}, measured and model outputs"
    fig = _signal_panels(maneuver, [(label, names, Y, dict(color=COLORS[0], lw=1.2, ls="--"))],
                         outputs, inputs, title)
    return _finish(fig, path, dpi)


def residuals(
    result: EstimationResult,
    maneuver: Maneuver | None = None,
    *,
    outputs: Sequence[str] | None = None,
    index: int | None = None,
    title: str | None = None,
    path: str | os.PathLike | None = None,
    dpi: int = DPI,
    autocorrelation: bool = True,
) -> Figure:
    """The output errors z - y of each channel, with ±2σ (σ from R) and their RMS.

    With ``maneuver`` the axis is its time and the labels carry its units;
    without it, the sample number.  With ``autocorrelation`` each channel has a
    panel beside it: the residuals' autocorrelation up to the whiteness lag
    (``result.residual_diagnostics``, 1 s by default) with the ±1.96/√N band a
    white sequence stays in 95 % of the time.  The figure's first axes are the
    residual panels, then the autocorrelation panels.
    """
    if not isinstance(result, EstimationResult):
        raise TypeError(f"result: expected an EstimationResult, got {type(result).__name__}")
    i = _result_index(result, maneuver, index)
    E = np.asarray(result.residuals[i])
    outs = _channels("outputs", outputs, result.outputs)
    R = np.asarray(result.R)
    R = R[i] if R.ndim == 3 else R
    units = maneuver.units if maneuver is not None else {}
    t = maneuver.time if maneuver is not None else np.arange(E.shape[0])
    man = result.maneuvers[i]
    title = title or (f"{result.model}: output residuals z - y, maneuver {man!r} ({result.coupling}, "
                      f"{result.status.value})")
    if autocorrelation:
        fig, axes, acf_axes = _residual_and_acf_panels(len(outs), title)
        _acf(acf_axes, E, [result.outputs.index(ch) for ch in outs], result, maneuver)
    else:
        fig, axes = _panels(len(outs), title)
    for ax, ch in zip(axes, outs):
        k = result.outputs.index(ch)
        e = E[:, k]
        sd = math.sqrt(max(float(R[k, k]), 0.0)) if np.isfinite(R[k, k]) else math.nan
        ax.plot(t, e, color=COLORS[0], lw=0.9, label="residual")
        ax.axhline(0.0, color="0.3", lw=0.6)
        if np.isfinite(sd):
            ax.axhline(2 * sd, color="0.45", lw=0.8, ls="--", label="±2σ (from R)")
            ax.axhline(-2 * sd, color="0.45", lw=0.8, ls="--")
        rms = float(np.sqrt(np.mean(e * e)))
        ax.text(0.005, 0.96, f"RMS {rms:.3g}   mean {float(e.mean()):+.3g}", transform=ax.transAxes,
                va="top", fontsize=7.5, bbox=dict(fc="white", ec="none", alpha=0.7))
        ax.set_ylabel("Δ" + _label(ch, units), fontsize=9)
    _legend(fig, axes[:1])
    axes[-1].set_xlabel("time [s]" if maneuver is not None else "sample")
    axes[-1].set_xlim(t[0], t[-1])
    return _finish(fig, path, dpi)


def _residual_and_acf_panels(n_rows: int, title: str):
    """Residual panels (wide, shared time axis) with an autocorrelation panel beside each."""
    fig = Figure(figsize=(12.0, 1.0 + 1.55 * n_rows), layout="constrained")
    gs = fig.add_gridspec(n_rows, 2, width_ratios=(3.2, 1.0))
    left = [fig.add_subplot(gs[0, 0])]
    left += [fig.add_subplot(gs[k, 0], sharex=left[0]) for k in range(1, n_rows)]
    right = [fig.add_subplot(gs[0, 1])]
    right += [fig.add_subplot(gs[k, 1], sharex=right[0]) for k in range(1, n_rows)]
    fig.suptitle(title, fontsize=11)
    for ax in left + right:
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.yaxis.set_major_locator(MaxNLocator(nbins=4))
    for ax in left[:-1] + right[:-1]:
        ax.tick_params(labelbottom=False)
    return fig, np.array(left), np.array(right)


def _acf(axes, E, columns, result, maneuver) -> None:
    """Each column's residual autocorrelation against lag, with the white band."""
    dt = maneuver.dt if maneuver is not None else None
    d = result.residual_diagnostics
    if d is not None:
        max_lag = d.max_lag if dt is None else round(d.max_lag * d.dt / dt)
    else:
        max_lag = round(WHITENESS_LAG_S / dt) if dt else 20
    max_lag = int(max(1, min(max_lag, E.shape[0] - 1)))
    rho = autocorrelation([E], max_lag)
    lags = np.arange(max_lag + 1) * (dt if dt else 1.0)
    band = WHITE_LEVEL / math.sqrt(E.shape[0])
    for ax, k in zip(axes, columns):
        ax.vlines(lags, 0.0, rho[:, k], color=COLORS[0], lw=1.2)
        ax.axhline(0.0, color="0.3", lw=0.6)
        ax.axhspan(-band, band, color="0.6", alpha=0.3, lw=0)
        ax.set_ylim(min(-0.3, float(rho[:, k].min()) - 0.05), 1.05)
        ax.text(0.97, 0.94, f"lag 1: {rho[1, k]:+.2f}", transform=ax.transAxes, ha="right", va="top",
                fontsize=7.5, bbox=dict(fc="white", ec="none", alpha=0.7))
    axes[0].set_title("autocorrelation (band: ±1.96/√N, white)", fontsize=8.5)
    axes[-1].set_xlabel("lag [s]" if dt else "lag [samples]")


def _stage_marks(axes, h, label_ax) -> None:
    """Shade the coupling stages on every axes and label them in ``label_ax``."""
    stages = np.asarray(h.stage)
    x = np.asarray(h.iteration, dtype=float)
    if not stages.size:
        return
    bounds = []
    for s in np.unique(stages):
        rows = np.flatnonzero(stages == s)
        bounds.append((int(s), x[rows[0]], x[rows[-1]], h.coupling[rows[0]]))
    for j, (s, a, b, label) in enumerate(bounds):
        for ax in axes:
            if j % 2:
                ax.axvspan(a, max(b, a + 0.25), color="0.92", zorder=0, lw=0)
            if j:
                ax.axvline(a, color="0.35", lw=0.9, ls=":", zorder=1)
        label_ax.text(a, 0.05, f" stage {s}: {label}", transform=label_ax.get_xaxis_transform(),
                      ha="left", va="bottom", fontsize=8, color="0.2",
                      bbox=dict(fc="white", ec="none", alpha=0.7, pad=1.0))


def _per_stage(ax, h, y, **kw):
    """Plot y against the iteration, one segment per stage (a stage restarts at its row 0)."""
    stages = np.asarray(h.stage)
    first = True
    for s in np.unique(stages):
        rows = np.flatnonzero(stages == s)
        ax.plot(np.asarray(h.iteration)[rows], np.asarray(y)[rows], marker="o", ms=3,
                **({**kw} if first else {**kw, "label": None}))
        first = False


def convergence(
    result: EstimationResult,
    reference: Mapping[str, float] | None = None,
    *,
    params: Sequence[str] | None = None,
    title: str | None = None,
    path: str | os.PathLike | None = None,
    dpi: int = DPI,
) -> Figure:
    """The convergence history: parameters and cost against the iteration.

    Without ``reference`` each parameter gets its own small panel; with it (e.g.
    the true values of a simulation, or published estimates) one panel shows every
    parameter's offset from its reference in percent.  Below: the ML cost and
    det R (log scale).  Coupling stages are shaded and labelled; a stage starts by
    re-evaluating the previous estimates under its coupling, at the same iteration.
    """
    if not isinstance(result, EstimationResult):
        raise TypeError(f"result: expected an EstimationResult, got {type(result).__name__}")
    h = result.history
    names = _channels("params", params, list(h.params))
    title = title or (f"{result.model}: convergence ({result.status.value} after "
                      f"{result.iterations} iterations, final coupling {result.coupling})")
    if reference is not None:
        ref = {n: float(v) for n, v in dict(reference).items() if n in names and float(v) != 0.0}
        if not ref:
            raise ValueError(f"reference: no nonzero values for the parameters {names}")
        fig = Figure(figsize=(10, 7.2), layout="constrained")
        gs = fig.add_gridspec(3, 1, height_ratios=[2.2, 1, 1])
        top = fig.add_subplot(gs[0])
        for j, n in enumerate(ref):
            _per_stage(top, h, 100.0 * (h.params[n] - ref[n]) / abs(ref[n]), label=n,
                       color=COLORS[j % len(COLORS)], ls=STYLES[(j // len(COLORS)) % len(STYLES)], lw=1.1)
        top.axhline(0.0, color="0.3", lw=0.7)
        top.set_ylabel("offset from reference [%]")
        top.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
        param_axes = [top]
        rows = gs[1], gs[2]
    else:
        ncols = min(4, max(1, len(names)))
        nrows = math.ceil(len(names) / ncols)
        fig = Figure(figsize=(10, 2.0 * nrows + 3.6), layout="constrained")
        gs = fig.add_gridspec(nrows + 2, ncols, height_ratios=[1.0] * nrows + [1.1, 1.1])
        param_axes = []
        for j, n in enumerate(names):
            ax = fig.add_subplot(gs[j // ncols, j % ncols])
            _per_stage(ax, h, h.params[n], color=COLORS[0], lw=1.0)
            ax.set_title(n, fontsize=9, pad=2)
            ax.tick_params(labelsize=7)
            ax.yaxis.set_major_locator(MaxNLocator(nbins=4))
            param_axes.append(ax)
        rows = gs[nrows, :], gs[nrows + 1, :]
    cost_ax = fig.add_subplot(rows[0])
    _per_stage(cost_ax, h, h.cost, color="0.15", lw=1.1)
    cost_ax.set_ylabel("ML cost")
    det_ax = fig.add_subplot(rows[1], sharex=cost_ax)
    det = np.where(np.asarray(h.det_R) > 0, h.det_R, np.nan)
    _per_stage(det_ax, h, det, color="tab:purple", lw=1.1)
    if np.any(np.isfinite(det)):
        det_ax.set_yscale("log")
    det_ax.set_ylabel("det R")
    det_ax.set_xlabel("iteration")
    all_axes = param_axes + [cost_ax, det_ax]
    for ax in all_axes:
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    _stage_marks(all_axes, h, cost_ax)
    fig.suptitle(title, fontsize=11)
    return _finish(fig, path, dpi)


def correlation(
    result: EstimationResult,
    *,
    threshold: float = CORRELATION_FLAG,
    title: str | None = None,
    path: str | os.PathLike | None = None,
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
    return _finish(fig, path, dpi)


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
    path: str | os.PathLike | None = None,
    dpi: int = DPI,
) -> Figure:
    """Several results or simulations over the same measurements, e.g.
    ``{"coupled": r1, "decoupled": r2}``: one panel per output, inputs below.

    A label gets the result's coupling and status (or "diverged") appended.
    """
    if not isinstance(results, Mapping) or not results:
        raise TypeError("results: expected a non-empty mapping label -> EstimationResult or Simulation")
    curves = []
    for j, (label, obj) in enumerate(results.items()):
        names, Y, desc = _model_curves(obj, maneuver, index)
        style = dict(color=COLORS[j % len(COLORS)], ls=STYLES[j % len(STYLES)] if j else "--", lw=1.2)
        curves.append((f"{label} ({desc})", names, Y, style))
    title = title or f"maneuver {maneuver.name!r}: " + " vs ".join(map(str, results))
    fig = _signal_panels(maneuver, curves, outputs, inputs, title)
    return _finish(fig, path, dpi)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "maneuver"


def report(
    result: EstimationResult,
    maneuvers: Maneuver | Sequence[Maneuver],
    directory: str | os.PathLike,
    *,
    reference: Mapping[str, float] | None = None,
    extra: Mapping[str, EstimationResult | Simulation] | None = None,
    dpi: int = DPI,
) -> list[Path]:
    """Write every plot of ``result`` into ``directory``; returns the PNG paths.

    ``time_histories_<maneuver>.png`` and ``residuals_<maneuver>.png`` per
    maneuver, ``convergence.png`` and ``correlation.png``; with ``extra`` (label ->
    result or simulation of the same maneuver) also ``compare_<maneuver>.png``.
    """
    ms = [maneuvers] if isinstance(maneuvers, Maneuver) else list(maneuvers)
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    seen: dict[str, int] = {}

    def out(stem: str) -> Path:
        p = d / f"{stem}.png"
        paths.append(p)
        return p

    for i, m in enumerate(ms):
        tag = _safe(m.name)
        seen[tag] = seen.get(tag, 0) + 1
        if seen[tag] > 1:
            tag = f"{tag}_{seen[tag]}"
        idx = i if len(ms) == len(result.maneuvers) else None
        time_histories(result, m, index=idx, path=out(f"time_histories_{tag}"), dpi=dpi)
        residuals(result, m, index=idx, path=out(f"residuals_{tag}"), dpi=dpi)
        if extra:
            mine = {k: v for k, v in extra.items()
                    if not isinstance(v, Simulation) or v.maneuver == m.name}
            if mine:
                compare({"estimate": result, **mine}, m, index=idx, path=out(f"compare_{tag}"), dpi=dpi)
    convergence(result, reference, path=out("convergence"), dpi=dpi)
    if len(getattr(result, "correlation_names", result.free)) > 1:
        correlation(result, path=out("correlation"), dpi=dpi)
    return paths
