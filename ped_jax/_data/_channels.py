"""What every loader shares: the requested channel names checked, and the loaded channels made
into a checked :class:`~ped_jax.Maneuver` by :func:`_build` (units, scale, the time slice, the
sampling, finite values; an angle channel in degrees is warned about)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from ._maneuver import Maneuver, check_tolerance, label_map, real_number, uniform_time, unit_label

ANGLE_KEYS = ("alpha", "alf", "theta", "the", "beta", "bet", "phi")
DEGREE_UNITS = ("deg", "degree", "degrees", "°")


def _channel_list(field: str, names) -> tuple[str, ...]:
    if names is None:
        return ()
    if isinstance(names, str) or not isinstance(names, (Sequence, Mapping)):
        raise TypeError(f"{field}: expected a list of channel names, got {names!r}")
    names = tuple(names)
    for n in names:
        if not isinstance(n, str) or not n:
            raise TypeError(f"{field}: channel names must be non-empty strings, got {n!r}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"{field}: duplicate channels {dup}")
    return names


def _how_often(n: int) -> str:
    return "twice" if n == 2 else f"{n} times"


def _and(numbers) -> str:
    """'3 and 5', '2, 3 and 5'."""
    words = [str(k) for k in numbers]
    return ", ".join(words[:-1]) + " and " + words[-1]


def _looks_like_angle(name: str, unit: str | None) -> bool:
    u = (unit or "").strip().lower()
    if u == "rad":
        return True
    if u:
        return False  # another declared unit: rad/s, m/s, or degrees on purpose
    low = name.lower()
    return any(k in low for k in ANGLE_KEYS)


def _build(
    source: str,
    time_name: str,
    time: np.ndarray,
    chans: Mapping[str, np.ndarray],
    row: Callable[[int], str],
    inputs: Sequence[str],
    outputs: Sequence[str],
    units: Mapping[str, str] | None,
    t_start: float | None,
    t_end: float | None,
    name: str,
    initial_state: Mapping[str, float] | None,
    scale: Mapping[str, float] | None,
    time_tolerance: float,
) -> Maneuver:
    """Check time and channels (row = a function sample index -> row text)."""
    units, scale, time_tolerance, t_start, t_end = _check_arguments(
        source, chans, units, scale, time_tolerance, t_start, t_end)
    t = _check_time(source, time_name, time, chans, row)
    lo, hi, ts = _time_slice(source, time_name, t, row, t_start, t_end, time_tolerance)
    data = {}
    for ch, v in chans.items():
        v = np.asarray(v, dtype=np.float64)[lo:hi + 1]
        _check_finite(source, row, ch, v, lo)
        data[ch] = v * scale[ch] if ch in scale else v
    _warn_degrees(source, data, units, row, lo)
    out_units = {k: v for k, v in units.items() if k in data or k == time_name}
    try:
        return Maneuver(
            ts, {c: data[c] for c in inputs}, {c: data[c] for c in outputs},
            name=name, initial_state=initial_state, units=out_units, time_tolerance=time_tolerance,
        )
    except (TypeError, ValueError) as err:
        raise type(err)(f"{source}: {err}") from None


def _check_arguments(source: str, chans, units, scale, time_tolerance, t_start, t_end):
    """The loader's units, scale, time_tolerance, t_start and t_end, checked (errors name the source)."""
    try:
        units = label_map("units", units, unit_label)
        scale = label_map("scale", scale, real_number)
        time_tolerance = check_tolerance("time_tolerance", time_tolerance)
        t_start = None if t_start is None else real_number("t_start", t_start)
        t_end = None if t_end is None else real_number("t_end", t_end)
    except (TypeError, ValueError) as err:
        raise type(err)(f"{source}: {err}") from None
    for k in scale:
        if k not in chans:
            raise ValueError(f"{source}: scale names channel {k!r}, which is not loaded; "
                             f"channels are {list(chans)}")
    return units, scale, time_tolerance, t_start, t_end


def _check_finite(source: str, row: Callable[[int], str], ch: str, v: np.ndarray, offset: int = 0) -> None:
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        k = int(bad[0])
        raise ValueError(f"{source}: channel {ch!r}, {row(offset + k)}: non-finite value {float(v[k])}"
                         + (f" ({bad.size} such samples)" if bad.size > 1 else ""))


def _check_time(source: str, time_name: str, time, chans, row) -> np.ndarray:
    """The time channel as a finite 1-D float64 array, every channel as long."""
    t = np.asarray(time, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"{source}: time channel {time_name!r} must be 1-D, got shape {t.shape}")
    n = t.size
    if n == 0:
        raise ValueError(f"{source}: no data rows")
    _check_finite(source, row, time_name, t)
    for ch, v in chans.items():
        if np.shape(v) != (n,):
            raise ValueError(f"{source}: channel {ch!r} has shape {np.shape(v)}, time has ({n},)")
    return t


def _time_slice(source: str, time_name: str, t: np.ndarray, row, t_start, t_end, time_tolerance):
    """(first, last sample kept, their uniform time grid): the slice [t_start, t_end] (inclusive),
    then the checks on what is kept (increasing, uniformly sampled)."""
    n = t.size
    if t_start is not None and t_end is not None and t_end < t_start:
        raise ValueError(f"{source}: time slice t_start = {t_start} > t_end = {t_end}")
    # slice edges match within the time-stamp tolerance (recorded 60.00002 is t = 60)
    tol = 1e-9 + time_tolerance * (float(np.median(np.abs(np.diff(t)))) if n > 1 else 0.0)
    keep = np.ones(n, dtype=bool)
    if t_start is not None:
        keep &= t >= t_start - tol
    if t_end is not None:
        keep &= t <= t_end + tol
    idx = np.flatnonzero(keep)
    if idx.size < 2:
        raise ValueError(
            f"{source}: time slice [{t_start}, {t_end}] of channel {time_name!r} keeps "
            f"{idx.size} sample(s), at least 2 are needed; the data run from t = {t.min():g} "
            f"({row(int(t.argmin()))}) to t = {t.max():g} ({row(int(t.argmax()))})"
        )
    lo, hi = int(idx[0]), int(idx[-1])
    if idx.size != hi - lo + 1:  # time goes back and forth: not one slice
        gap = int(idx[np.flatnonzero(np.diff(idx) > 1)[0]])
        raise ValueError(f"{source}: time channel {time_name!r} is not increasing after {row(gap)}")
    ts = t[lo:hi + 1]
    dt = np.diff(ts)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = lo + int(bad[0]) + 1
        raise ValueError(f"{source}: time channel {time_name!r} is not strictly increasing at "
                         f"{row(k)}: t = {float(t[k])} after t = {float(t[k - 1])}")
    grid, k = uniform_time(ts, time_tolerance)
    if k is not None:
        h = (ts[-1] - ts[0]) / (ts.size - 1)
        raise ValueError(
            f"{source}: time channel {time_name!r} is not uniformly sampled between {row(lo + k)} "
            f"and {row(lo + k + 1)}: "
            f"step {dt[k]:.9g} s (t = {ts[k]:.9g} -> {ts[k + 1]:.9g}) differs from the mean step "
            f"{h:.9g} s by more than {time_tolerance:g} relative"
        )
    return lo, hi, grid


def _warn_degrees(source: str, data: Mapping[str, np.ndarray], units: Mapping[str, str], row, lo: int) -> None:
    """A UserWarning for an angle channel beyond ±π (at the loader's caller: _build's caller's caller)."""
    for ch, v in data.items():
        unit = units.get(ch)
        if _looks_like_angle(ch, unit):
            k = int(np.abs(v).argmax())
            if abs(v[k]) > math.pi:
                warnings.warn(
                    f"{source}: angle channel {ch!r} reaches {v[k]:.6g} at {row(lo + k)}, beyond ±π: "
                    "it looks like degrees where the model expects radians "
                    "(convert with scale={%r: math.pi / 180})" % ch,
                    UserWarning, stacklevel=4,
                )

def _sample_row(k: int) -> str:
    return f"sample {k} (0-based)"


def _check_names(source: str, inputs, outputs, time_name: str):
    inputs = _channel_list("inputs", inputs)
    outputs = _channel_list("outputs", outputs)
    clash = sorted(set(inputs) & set(outputs))
    if clash:
        raise ValueError(f"{source}: channels {clash} are both inputs and outputs")
    if time_name in inputs or time_name in outputs:
        raise ValueError(f"{source}: the time channel {time_name!r} cannot also be an input or output")
    if not outputs and not inputs:
        raise ValueError(f"{source}: no channels requested (inputs and outputs are empty)")
    return inputs, outputs


def _column_map(source: str, columns) -> dict:
    if columns is None:
        return {}
    if not isinstance(columns, Mapping):
        raise TypeError(f"{source}: columns must map channel names to column names or 1-based numbers, "
                        f"got {columns!r}")
    return dict(columns)


def _units(source: str, units) -> dict[str, str]:
    try:
        return label_map("units", units, unit_label)
    except (TypeError, ValueError) as err:
        raise type(err)(f"{source}: {err}") from None
