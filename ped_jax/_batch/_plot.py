"""The plot engineers make of a campaign: each derivative against a flight condition, with CR error bars."""

from __future__ import annotations

import io
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .._data import _io
from ._config import RECORD

DPI = 150
ESTIMATE, NOT_CONVERGED, FAILED = "#0072B2", "#E69F00", "#D55E00"  # Okabe-Ito blue, orange, vermillion
LEGEND = ("converged", "not converged (max iterations, singular)", "failed (diverged, error)")


def _x_values(result, x: str) -> list[float]:
    if x == RECORD:
        return [float(k) for k in range(len(result.rows))]
    if result.rows and x not in result.rows[0].conditions:
        names = list(result.rows[0].conditions)
        raise ValueError(f"x: {x!r} is not a condition of this campaign; they are {names} (or {RECORD!r})")
    out = []
    for r in result.rows:
        v = r.conditions.get(x)
        if isinstance(v, str):
            raise ValueError(f"x: condition {x!r} is not numeric ({v!r} for {r.name!r})")
        out.append(math.nan if v is None else float(v))
    return out


def _series(result, p: str, xs, std: str, k: float):
    """(x, estimate, ± k std) of the converged, the not converged, and the x of the failed rows."""
    ok, other, failed = ([], [], []), ([], [], []), []
    for r, x in zip(result.rows, xs):
        if not math.isfinite(x):
            continue
        if r.failed:
            failed.append(x)
            continue
        res = r.result
        if p not in res.free:
            continue
        s = (res.std_corrected if std == "corrected" else res.std).get(p, math.nan)
        for lst, v in zip(ok if r.status == "converged" else other, (x, res.params[p], k * s)):
            lst.append(v)
    return ok, other, failed


def plot_campaign(result, x: str, path: str | os.PathLike | None = None, *, error_bars: float = 2.0,
                  std: str = "classical") -> Figure:
    """Each free parameter of a :class:`CampaignResult` against condition ``x`` (see its ``plot``)."""
    if std not in ("classical", "corrected"):
        raise ValueError(f"std: {std!r} is not one of ['classical', 'corrected']")
    if isinstance(error_bars, bool) or not isinstance(error_bars, (int, float)) or not error_bars > 0:
        raise ValueError(f"error_bars: must be a number of CR std > 0, got {error_bars!r}")
    xs = _x_values(result, x)
    params = list(result.parameters) or ["(no free parameter)"]
    ncols = min(3, len(params))
    nrows = math.ceil(len(params) / ncols)
    fig = Figure(figsize=(4.0 * ncols, 2.7 * nrows + 0.9), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    n_failed = sum(r.failed for r, v in zip(result.rows, xs) if math.isfinite(v))
    for ax, p in zip(axes, params):
        ok, other, failed = _series(result, p, xs, std, float(error_bars))
        if ok[0]:
            ax.errorbar(*ok[:2], yerr=ok[2], fmt="o", ms=4, color=ESTIMATE, ecolor=ESTIMATE, elinewidth=1,
                        capsize=2, label=LEGEND[0])
        if other[0]:
            ax.errorbar(*other[:2], yerr=other[2], fmt="o", ms=5, mfc="none", color=NOT_CONVERGED,
                        elinewidth=1, capsize=2, label=LEGEND[1])
        if failed:
            # on the axis' bottom edge (x in data, y in axes coordinates), whatever the estimates' range
            ax.plot(failed, np.zeros(len(failed)), ls="none", marker="x", ms=7, mew=1.8, color=FAILED,
                    transform=ax.get_xaxis_transform(), clip_on=False, zorder=5, label=LEGEND[2])
        ax.set_title(p, fontsize=10)
        ax.set_xlabel(_label(x, result.units))
        ax.grid(True, lw=0.4, alpha=0.5)
        if x == RECORD and len(result.rows) <= 40:
            ax.set_xticks(xs, [r.name for r in result.rows], rotation=90, fontsize=7)
    for ax in axes[len(params):]:
        ax.set_visible(False)
    found = {lab: h for ax in axes for h, lab in zip(*ax.get_legend_handles_labels())}
    handles = {lab: found[lab] for lab in LEGEND if lab in found}
    if handles:
        fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncols=len(handles),
                   fontsize=8, frameon=False)
    fig.suptitle(f"{len(result.rows)} maneuvers against {x}: error bars ±{error_bars:g} CR std ({std})"
                 + (f"; {n_failed} failed (×)" if n_failed else ""), fontsize=10)
    if path is not None:
        fig.savefig(path, dpi=DPI)
    return fig


def _label(x: str, units) -> str:
    if x == RECORD:
        return "record"
    return f"{x} [{units[x]}]" if units.get(x) else x


def save_plots(result, against: Sequence[str], out_dir: Path, pdf: bool = False) -> list[Path]:
    """campaign_<x>.png (and .pdf) for each ``x``, each written atomically."""
    paths = []
    for x in against:
        fig = plot_campaign(result, x, error_bars=result.error_bars, std=result.std)
        stem = "campaign_" + (re.sub(r"[^A-Za-z0-9._-]+", "_", x).strip("._") or "x")
        for fmt in ("png", "pdf") if pdf else ("png",):
            buf = io.BytesIO()
            fig.savefig(buf, format=fmt, dpi=DPI)
            paths.append(_io.write_atomic(out_dir / f"{stem}.{fmt}", buf.getvalue()))
    return paths
