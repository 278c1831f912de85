"""Measured flight test data: a uniformly sampled maneuver addressed by channel name."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

TIME_TOLERANCE = 1e-3  # relative step jitter accepted (and regridded): recorders print 18.40001


def real_array(field: str, values) -> np.ndarray:
    """``values`` as a new float64 array (never a view of the caller's); complex or text refused."""
    try:
        raw = np.asarray(values)
    except (TypeError, ValueError, OverflowError) as err:
        raise TypeError(f"{field}: expected numbers, got {type(values).__name__} ({err})") from None
    if raw.dtype.kind == "c":
        raise TypeError(f"{field}: complex values are not allowed (the imaginary part would be dropped); "
                        "pass the real part")
    if raw.dtype.kind not in "biufO":
        raise TypeError(f"{field}: expected numbers, got {raw.dtype} values")
    try:
        return np.array(raw, dtype=np.float64)  # a copy
    except (TypeError, ValueError, OverflowError):
        raise TypeError(f"{field}: expected real numbers, got {type(values).__name__}") from None


def real_number(field: str, value, finite: bool = True) -> float:
    """A float from a number (Python, NumPy or JAX scalar); text, bool, complex, arrays refused,
    and NaN and ±inf unless not ``finite``."""
    x = None
    if not isinstance(value, (str, bytes, bool, np.bool_)):
        try:
            if np.ndim(value) == 0 and not np.iscomplexobj(value):
                x = float(value)
        except (TypeError, ValueError, OverflowError):
            pass
    if x is None:
        raise TypeError(f"{field}: expected a real number, got {value!r}")
    if finite and not math.isfinite(x):
        raise ValueError(f"{field}: not finite ({x})")
    return x


def check_tolerance(field: str, value) -> float:
    tol = real_number(field, value)
    if not 0 <= tol < 1:
        raise ValueError(f"{field}: must be in [0, 1) (a relative step deviation), got {value!r}")
    return tol


def uniform_time(t: np.ndarray, tolerance: float) -> tuple[np.ndarray, int | None]:
    """(t, None) with jitter within ``tolerance`` put on the uniform grid, or (t, k) where the
    step t[k] -> t[k+1] is off the mean step by more than that (t strictly increasing)."""
    dt = np.diff(t)
    h = (t[-1] - t[0]) / (t.size - 1)
    dev = np.abs(dt - h)
    k = int(dev.argmax())
    if dev[k] > tolerance * h + 1e-12:
        return t, k
    if dev[k] > 1e-9 * h:
        t = t[0] + h * np.arange(t.size)
    return t, None


def _vector(field: str, values, n: int | None) -> np.ndarray:
    arr = real_array(field, values)
    if arr.ndim != 1:
        raise ValueError(f"{field}: expected a 1-D time history, got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{field}: has {arr.shape[0]} samples but time has {n}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(f"{field}: non-finite value {arr[bad[0]]} at sample {bad[0]}")
    arr.setflags(write=False)
    return arr


def _channels(field: str, data, n: int) -> dict[str, np.ndarray]:
    if not isinstance(data, Mapping):
        raise TypeError(f"{field}: expected a mapping channel name -> time history")
    out = {}
    for name, values in data.items():
        if not isinstance(name, str) or not name:
            raise TypeError(f"{field}: channel names must be non-empty strings, got {name!r}")
        out[name] = _vector(f"{field}[{name!r}]", values, n)
    return out


def label_map(field: str, mapping, check) -> dict:
    """A mapping with non-empty string keys, its values checked by ``check(key_field, value)``."""
    if mapping is None:
        return {}
    if not isinstance(mapping, Mapping):
        raise TypeError(f"{field}: expected a mapping channel name -> value, got {type(mapping).__name__}")
    out = {}
    for k, v in mapping.items():
        if not isinstance(k, str) or not k:
            raise TypeError(f"{field}: keys must be non-empty strings, got {k!r}")
        out[k] = check(f"{field}[{k!r}]", v)
    return out


def unit_label(field: str, value) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{field}: a unit must be a string, got {value!r}")
    return value


def _time(time, tolerance: float) -> np.ndarray:
    t = _vector("time", time, None)
    if t.size < 2:
        raise ValueError(f"time: need at least 2 samples, got {t.size}")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0])
        raise ValueError(
            f"time: not strictly increasing at sample {k + 1} (t[{k}] = {t[k]}, t[{k + 1}] = {t[k + 1]})"
        )
    grid, k = uniform_time(t, tolerance)
    if k is not None:
        h = (t[-1] - t[0]) / (t.size - 1)
        raise ValueError(
            f"time: non-uniform sampling at sample {k + 1}: step {dt[k]} differs from the mean step {h} "
            f"by more than time_tolerance = {tolerance:g} relative"
        )
    if grid is not t:
        grid.setflags(write=False)
    return grid


class Maneuver:
    """One flight test maneuver: time, input and measured output time histories.

    The maneuver holds its own read-only copies of the data: changing the
    caller's arrays afterwards does not change it.

    Arguments:
        time: uniformly sampled, strictly increasing sample times [s].
        inputs: channel name -> time history of the control inputs.
        outputs: channel name -> time history of the measured outputs.  Channels
            that measure states (for decoupling and initial states) live here too.
        name: a label used in reports and divergence messages.
        initial_state: state name -> initial value, overriding the default (the
            first sample of the state's measured channel).
        units: optional channel name -> unit label, carried along for reports.
        time_tolerance: allowed deviation of a time step from the mean step,
            relative (default 1e-3, as for the loaders); within it the times are
            put on the uniform grid ``t[0] + k * mean step``.
    """

    __slots__ = ("time", "inputs", "outputs", "name", "initial_state", "units")

    def __init__(
        self,
        time,
        inputs: Mapping[str, object],
        outputs: Mapping[str, object],
        name: str = "maneuver",
        initial_state: Mapping[str, float] | None = None,
        units: Mapping[str, str] | None = None,
        *,
        time_tolerance: float = TIME_TOLERANCE,
    ):
        self.time = _time(time, check_tolerance("time_tolerance", time_tolerance))
        self.inputs = _channels("inputs", inputs, self.time.size)
        self.outputs = _channels("outputs", outputs, self.time.size)
        clash = sorted(set(self.inputs) & set(self.outputs))
        if clash:
            raise ValueError(f"channels {clash} are both inputs and outputs")
        self.name = str(name)
        self.initial_state = label_map("initial_state", initial_state, real_number)
        self.units = label_map("units", units, unit_label)

    @property
    def dt(self) -> float:
        """The sample interval [s]."""
        return float((self.time[-1] - self.time[0]) / (self.time.size - 1))

    @property
    def n_samples(self) -> int:
        return int(self.time.size)

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(self.inputs) + tuple(self.outputs)

    def __getitem__(self, channel: str) -> np.ndarray:
        if channel in self.inputs:
            return self.inputs[channel]
        if channel in self.outputs:
            return self.outputs[channel]
        raise KeyError(f"maneuver {self.name!r}: no channel {channel!r}; channels are {list(self.channels)}")

    def slice(self, t_start: float | None = None, t_end: float | None = None) -> Maneuver:
        """The samples with t_start <= t <= t_end, as a new maneuver."""
        lo = -np.inf if t_start is None else real_number("t_start", t_start)
        hi = np.inf if t_end is None else real_number("t_end", t_end)
        keep = (self.time >= lo - 1e-9) & (self.time <= hi + 1e-9)
        if keep.sum() < 2:
            raise ValueError(f"slice: [{t_start}, {t_end}] keeps fewer than 2 samples of {self.name!r}")
        return Maneuver(
            self.time[keep],
            {k: v[keep] for k, v in self.inputs.items()},
            {k: v[keep] for k, v in self.outputs.items()},
            name=self.name,
            initial_state=self.initial_state,
            units=self.units,
        )

    def with_outputs(self, outputs: Mapping[str, object], name: str | None = None) -> Maneuver:
        """The same maneuver with some output channels replaced (e.g. noisy copies)."""
        return Maneuver(
            self.time, self.inputs, {**self.outputs, **outputs},
            name=self.name if name is None else name,
            initial_state=self.initial_state, units=self.units,
        )

    def __repr__(self) -> str:
        return (
            f"Maneuver({self.name!r}, {self.n_samples} samples at {self.dt:g} s, "
            f"inputs={list(self.inputs)}, outputs={list(self.outputs)})"
        )
