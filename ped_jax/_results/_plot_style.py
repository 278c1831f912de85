"""The look of :mod:`ped_jax.plot`: palette, line styles, units and degrees, panels, coupling stages, saving."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backend_bases import FigureCanvasBase
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from .._data._maneuver import label_map, unit_label
from ._residuals import WHITE_LEVEL, WHITENESS_LAG_S, autocorrelation

DPI = 150
# Okabe & Ito (2008), the colour-blind-safe palette; yellow left out (too pale on white).
OKABE_ITO = ("#D55E00", "#0072B2", "#009E73", "#E69F00", "#CC79A7", "#56B4E9", "#000000")
STYLES = ("--", "-.", ":", (0, (6, 1.5, 1, 1.5, 1, 1.5)), (0, (9, 2.5)), "-")
MARKERS = ("o", "s", "^", "D", "v", "P", "X")
MEASURED = dict(color="0.15", lw=1.0, ls="-", label="measured")
INPUT_COLOR = "#0072B2"
RESIDUAL_COLOR = "#0072B2"
MARKS_PER_CURVE = 12
_RADIANS = re.compile(r"^\s*rad\s*(?=$|/)")  # "rad", "rad/s", "rad/s^2"; not "radius"


def curve_style(j: int, n_samples: int, n_curves: int = 1) -> dict:
    """Line style of the j-th model curve: colour, dash pattern and marker all differ, so that the
    curves stay apart in grey print too; markers every ~N/12 samples, staggered between curves."""
    step = max(1, n_samples // MARKS_PER_CURVE)
    return dict(color=OKABE_ITO[j % len(OKABE_ITO)], ls=STYLES[j % len(STYLES)], lw=1.2,
                marker=MARKERS[j % len(MARKERS)], ms=4.0, mfc="none", mew=1.0,
                markevery=((j * step) // max(1, n_curves), step))


def series_style(j: int) -> dict:
    """Style of the j-th of many series with few points (convergence): markers on every point."""
    return dict(color=OKABE_ITO[j % len(OKABE_ITO)], marker=MARKERS[j % len(MARKERS)], ms=3.5,
                ls=STYLES[(j // len(OKABE_ITO)) % len(STYLES)] if j >= len(OKABE_ITO) else "-", lw=1.1)


# -- units and degrees ------------------------------------------------------------------------
def merged_units(maneuver_units: Mapping[str, str] | None, units) -> dict[str, str]:
    """The maneuver's units, overridden by the caller's ``units=``."""
    return {**dict(maneuver_units or {}), **label_map("units", units, unit_label)}


def to_degrees(unit: str | None) -> str:
    """The label of a radian unit in degrees: rad -> deg, rad/s -> deg/s; unknown -> deg."""
    return "deg" if not unit else _RADIANS.sub("deg", unit.strip())


def display(degrees, units: Mapping[str, str], channels: Sequence[str]) -> dict[str, tuple[float, str | None]]:
    """Channel -> (scale from SI, unit label) for the axes.

    ``degrees``: False (as stored), True (every channel whose unit is rad or rad/...), or
    the channel names to convert (a channel without a unit is taken as radians, the
    library's convention; one with another unit is refused).
    """
    out = {ch: (1.0, units.get(ch)) for ch in channels}
    if degrees is None or degrees is False:
        return out
    if degrees is True:
        names = [ch for ch in channels if _RADIANS.match(units.get(ch) or "")]
    else:
        names = [degrees] if isinstance(degrees, str) else degrees
        if not isinstance(names, Sequence) or not all(isinstance(n, str) for n in names):
            raise TypeError(f"degrees: expected True, False or a list of channel names, got {degrees!r}")
        bad = [n for n in names if n not in out]
        if bad:
            raise ValueError(f"degrees: {bad} not among the plotted channels {list(channels)}")
        other = {n: units[n] for n in names if units.get(n) and not _RADIANS.match(units[n])}
        if other:
            raise ValueError(f"degrees: channels {other} do not have radian units (rad, rad/s); "
                             "only radians are converted to degrees")
    for ch in names:
        out[ch] = (180.0 / math.pi, to_degrees(units.get(ch)))
    return out


def label(name: str, unit: str | None) -> str:
    return f"{name} [{unit}]" if unit else name


def channels(field: str, wanted, available: Sequence[str]) -> list[str]:
    if wanted is None:
        return list(available)
    if isinstance(wanted, str):
        wanted = [wanted]
    wanted = list(wanted)
    bad = [c for c in wanted if c not in available]
    if bad:
        raise ValueError(f"{field}: {bad} not among {list(available)}")
    return wanted


# -- saving -------------------------------------------------------------------------------------
def formats(value) -> tuple[str, ...]:
    """Checked file formats (suffixes without the dot), e.g. ("png", "pdf")."""
    vals = (value,) if isinstance(value, str) else value
    if not isinstance(vals, Sequence) or not vals or not all(isinstance(v, str) for v in vals):
        raise TypeError(f"formats: expected a format or a non-empty list of them, e.g. ('png', 'pdf'), got {value!r}")
    vals = tuple(dict.fromkeys(v.lower().lstrip(".") for v in vals))
    known = FigureCanvasBase.get_supported_filetypes()
    bad = [v for v in vals if v not in known]
    if bad:
        raise ValueError(f"formats: {bad} not supported; use png, pdf or svg (or one of {sorted(known)})")
    return vals


def finish(fig: Figure, path, dpi: int) -> Figure:
    """Save to ``path`` if given, in the format of its suffix (PNG raster; PDF, SVG vector)."""
    if path is not None:
        path = Path(path)
        if path.suffix:
            formats(path.suffix)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi)
    return fig


# -- panels -------------------------------------------------------------------------------------
def legend(fig: Figure, axes) -> None:
    """One legend for the figure, below the panels (not over the data)."""
    seen: dict[str, object] = {}
    for ax in axes:
        for hnd, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, hnd)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="outside lower center", fontsize=8,
                   ncols=min(len(seen), 4), frameon=False)


def grid(axes) -> None:
    for ax in axes:
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.yaxis.set_major_locator(MaxNLocator(nbins=4))


def panels(n_rows: int, title: str, width: float = 10.0, row_height: float = 1.55):
    fig = Figure(figsize=(width, 1.0 + row_height * n_rows), layout="constrained")
    axes = fig.subplots(n_rows, 1, sharex=True, squeeze=False)[:, 0]
    fig.suptitle(title, fontsize=11)
    grid(axes)
    return fig, axes


def residual_and_acf_panels(n_rows: int, title: str):
    """Residual panels (wide, shared time axis) with an autocorrelation panel beside each."""
    fig = Figure(figsize=(12.0, 1.0 + 1.7 * n_rows), layout="constrained")
    gs = fig.add_gridspec(n_rows, 2, width_ratios=(3.2, 1.0))
    left = [fig.add_subplot(gs[0, 0])]
    left += [fig.add_subplot(gs[k, 0], sharex=left[0]) for k in range(1, n_rows)]
    right = [fig.add_subplot(gs[0, 1])]
    right += [fig.add_subplot(gs[k, 1], sharex=right[0]) for k in range(1, n_rows)]
    fig.suptitle(title, fontsize=11)
    grid(left + right)
    for ax in left[:-1] + right[:-1]:
        ax.tick_params(labelbottom=False)
    return fig, np.array(left), np.array(right)


def note_above(ax, text: str) -> None:
    """A small note above the top right corner of the axes, outside the frame (never over the data)."""
    ax.text(1.0, 1.02, text, transform=ax.transAxes, ha="right", va="bottom", fontsize=7.5, color="0.2")


def residual_panel(ax, t, e, sd: float, unit: str | None, *, what: str = "residual", source: str = "R") -> None:
    """One channel's residuals (or innovations), ±2σ inside the frame (σ from ``source``), the statistics above it."""
    ax.plot(t, e, color=RESIDUAL_COLOR, lw=0.9, label=what)
    ax.axhline(0.0, color="0.3", lw=0.6)
    if np.isfinite(sd):
        ax.axhline(2 * sd, color="0.3", lw=0.9, ls="--", label=f"±2σ (from {source})")
        ax.axhline(-2 * sd, color="0.3", lw=0.9, ls="--")
    # symmetric y-range holding every residual and both 2σ lines, with a margin
    peak = max(float(np.nanmax(np.abs(e))) if np.any(np.isfinite(e)) else 0.0,
               2 * sd if np.isfinite(sd) else 0.0)
    if peak > 0.0 and np.isfinite(peak):
        ax.set_ylim(-1.12 * peak, 1.12 * peak)
    u = f" {unit}" if unit else ""
    rms = float(np.sqrt(np.nanmean(e * e)))
    stats = f"RMS {rms:.3g}{u}   mean {float(np.nanmean(e)):+.3g}{u}"
    note_above(ax, stats + (f"   σ ({source.split()[0]}) {sd:.3g}{u}" if np.isfinite(sd) else ""))


def acf_panels(axes, E, columns, result, maneuver) -> None:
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
        ax.vlines(lags, 0.0, rho[:, k], color=RESIDUAL_COLOR, lw=1.2)
        ax.axhline(0.0, color="0.3", lw=0.6)
        ax.axhspan(-band, band, color="0.6", alpha=0.3, lw=0)
        ax.set_ylim(min(-0.3, float(rho[:, k].min()) - 0.05), 1.05)
        ax.text(0.97, 0.94, f"lag 1: {rho[1, k]:+.2f}", transform=ax.transAxes, ha="right", va="top",
                fontsize=7.5, bbox=dict(fc="white", ec="none", alpha=0.7))
    axes[0].set_title("autocorrelation (band: ±1.96/√N, white)", fontsize=8.5)
    axes[-1].set_xlabel("lag [s]" if dt else "lag [samples]")


# -- convergence ------------------------------------------------------------------------------
def parameter_panels(fig, gs, h, pct, absolute, ref, has_reference: bool) -> list:
    """The offsets of ``pct`` from their reference in % (gridspec row 1, if any), then a small
    panel per parameter of ``absolute`` with its value (rows below, four to a row)."""
    axes = []
    if pct:
        top = fig.add_subplot(gs[1, :])
        for j, n in enumerate(pct):
            per_stage(top, h, 100.0 * (h.params[n] - ref[n]) / abs(ref[n]), label=n, **series_style(j))
        top.axhline(0.0, color="0.3", lw=0.7)
        top.set_ylabel("offset from reference [%]")
        top.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
        axes.append(top)
    row0, ncols = 1 + bool(pct), gs.ncols
    for j, n in enumerate(absolute):
        ax = fig.add_subplot(gs[row0 + j // ncols, j % ncols], sharex=axes[0] if axes else None)
        per_stage(ax, h, h.params[n], color=OKABE_ITO[1], marker="o", ms=3, lw=1.0)
        if n in ref:  # a zero reference: no % offset, the value against its line
            ax.axhline(ref[n], color="0.3", lw=0.8, ls="--")
        note = f" (reference {ref[n]:g})" if n in ref else " (no reference)" if has_reference else ""
        ax.set_title(n + note, fontsize=9, pad=2)
        ax.tick_params(labelsize=7)
        ax.yaxis.set_major_locator(MaxNLocator(nbins=4))
        axes.append(ax)
    return axes


def cost_panels(fig, gs, h, sharex):
    """The ML cost and det R (log scale) in the last two gridspec rows."""
    cost_ax = fig.add_subplot(gs[-2, :], sharex=sharex)
    per_stage(cost_ax, h, h.cost, color="0.15", marker="o", ms=3, lw=1.1)
    cost_ax.set_ylabel("ML cost")
    det_ax = fig.add_subplot(gs[-1, :], sharex=cost_ax)
    det = np.where(np.asarray(h.det_R) > 0, h.det_R, np.nan)
    per_stage(det_ax, h, det, color=OKABE_ITO[4], marker="s", ms=3, lw=1.1)
    if np.any(np.isfinite(det)):
        det_ax.set_yscale("log")
    det_ax.set_ylabel("det R")
    det_ax.set_xlabel("iteration")
    return cost_ax, det_ax


# -- coupling stages ----------------------------------------------------------------------------
def stage_bounds(h) -> list[tuple[int, float, float, str]]:
    """(stage, first iteration, last iteration, coupling) of each stage of a history."""
    stages = np.asarray(h.stage)
    x = np.asarray(h.iteration, dtype=float)
    out = []
    for s in np.unique(stages):
        rows = np.flatnonzero(stages == s)
        out.append((int(s), x[rows[0]], x[rows[-1]], h.coupling[rows[0]]))
    return out


def stage_marks(axes, h, strip) -> None:
    """Shade the coupling stages on every axes; name them in ``strip``, an axes of its own above the
    curves, on two staggered rows so that a short stage's name does not run into the next one's."""
    bounds = stage_bounds(h)
    for j, (s, a, b, coupling) in enumerate(bounds):
        for ax in [*axes, strip]:
            if j % 2:
                ax.axvspan(a, max(b, a + 0.25), color="0.92", zorder=0, lw=0)
            if j and ax is not strip:
                ax.axvline(a, color="0.35", lw=0.9, ls=":", zorder=1)
        strip.text(a, 0.55 if j % 2 == 0 else 0.05, f" stage {s}: {coupling}",
                   transform=strip.get_xaxis_transform(), ha="left", va="bottom", fontsize=8, color="0.2")
    strip.set_ylim(0.0, 1.0)
    strip.set_axis_off()


def per_stage(ax, h, y, **kw) -> None:
    """Plot y against the iteration, one segment per stage (a stage restarts at its row 0)."""
    stages = np.asarray(h.stage)
    first = True
    for s in np.unique(stages):
        rows = np.flatnonzero(stages == s)
        ax.plot(np.asarray(h.iteration)[rows], np.asarray(y)[rows], **({**kw} if first else {**kw, "label": None}))
        first = False
