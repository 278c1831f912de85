"""Measured flight test data: a uniformly sampled maneuver addressed by channel name."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


def _vector(field: str, values, n: int | None) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{field}: expected numbers, got {type(values).__name__}") from None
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


class Maneuver:
    """One flight test maneuver: time, input and measured output time histories.

    Arguments:
        time: uniformly sampled, strictly increasing sample times [s].
        inputs: channel name -> time history of the control inputs.
        outputs: channel name -> time history of the measured outputs.  Channels
            that measure states (for decoupling and initial states) live here too.
        name: a label used in reports and divergence messages.
        initial_state: state name -> initial value, overriding the default (the
            first sample of the state's measured channel).
        units: optional channel name -> unit label, carried along for reports.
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
    ):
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
        h = (t[-1] - t[0]) / (t.size - 1)
        dev = np.abs(dt - h)
        if dev.max() > 1e-6 * h + 1e-12:
            k = int(dev.argmax())
            raise ValueError(
                f"time: non-uniform sampling at sample {k + 1}: step {dt[k]} differs from the mean step {h}"
            )
        self.time = t
        self.inputs = _channels("inputs", inputs, t.size)
        self.outputs = _channels("outputs", outputs, t.size)
        clash = sorted(set(self.inputs) & set(self.outputs))
        if clash:
            raise ValueError(f"channels {clash} are both inputs and outputs")
        self.name = str(name)
        x0 = {}
        for k, v in dict(initial_state or {}).items():
            v = float(v)
            if not np.isfinite(v):
                raise ValueError(f"initial_state[{k!r}]: not finite ({v})")
            x0[k] = v
        self.initial_state = x0
        self.units = dict(units or {})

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
        lo = -np.inf if t_start is None else t_start
        hi = np.inf if t_end is None else t_end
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
