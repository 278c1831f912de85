"""Derived channels: a maneuver channel computed on loading from the record's columns.

Every loader takes ``derived={channel: function}``: the function receives the loaded
columns by name (a read-only mapping of 1-D float64 arrays, the whole record before the
time slice and before ``scale=``) and returns the channel's values, one per sample, e.g. the
aileron from the two surfaces::

    derived={"delta_a": lambda c: (c["da_right"] - c["da_left"]) / 2}

A derived channel may use the loaded column of its own name (its raw values).  Only
callables are accepted, never text to evaluate.  A column is read when a function asks for
it, so a column no channel uses is never parsed.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence

import numpy as np

Derived = Mapping[str, Callable[[Mapping[str, np.ndarray]], object]]


def derived_map(source: str, derived, inputs: Sequence[str], outputs: Sequence[str]) -> dict[str, Callable]:
    """The checked ``derived`` argument: channel -> callable, every channel an input or output."""
    if derived is None:
        return {}
    if not isinstance(derived, Mapping):
        raise TypeError(f"{source}: derived must map channel names to functions of the loaded columns, "
                        f"got {type(derived).__name__}")
    out = {}
    for ch, f in derived.items():
        if not isinstance(ch, str) or not ch:
            raise TypeError(f"{source}: derived: channel names must be non-empty strings, got {ch!r}")
        if not callable(f):
            raise TypeError(f"{source}: derived channel {ch!r}: expected a function of the loaded columns "
                            f"(e.g. lambda c: (c['da_r'] - c['da_l']) / 2), got {type(f).__name__}")
        if ch not in inputs and ch not in outputs:
            raise ValueError(f"{source}: derived channel {ch!r} is neither an input nor an output "
                             f"(inputs {list(inputs)}, outputs {list(outputs)})")
        out[ch] = f
    return out


class Columns(Mapping):
    """The loaded columns by name, read on first access (a column that is not there: KeyError
    listing those that are)."""

    def __init__(self, names: Sequence[str], read: Callable[[str], np.ndarray]):
        self._names = tuple(dict.fromkeys(names))
        self._read = read
        self._cache: dict[str, np.ndarray] = {}

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._names:
            raise KeyError(f"no column {key!r}; the loaded columns are {list(self._names)}")
        if key not in self._cache:
            v = np.array(self._read(key), dtype=np.float64)
            v.setflags(write=False)
            self._cache[key] = v
        return self._cache[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, key: object) -> bool:
        return key in self._names


def compute(source: str, derived: Mapping[str, Callable], columns: Columns, n: int) -> dict[str, np.ndarray]:
    """The derived channels' values, each checked to be ``n`` real numbers."""
    out = {}
    for ch, f in derived.items():
        try:
            value = f(columns)
        except Exception as err:  # the user's function: say which channel failed, keep the traceback
            ours = isinstance(err, KeyError) and str(err.args[0] if err.args else "").startswith("no column ")
            what = err.args[0] if ours else f"the function raised {type(err).__name__}: {err}"
            raise ValueError(f"{source}: derived channel {ch!r}: {what}") from err
        try:
            v = np.asarray(value)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: derived channel {ch!r}: the function returned "
                             f"{type(value).__name__}, not numbers ({err})") from None
        if v.dtype.kind not in "biuf":
            what = "complex numbers" if v.dtype.kind == "c" else f"{v.dtype} values"
            raise ValueError(f"{source}: derived channel {ch!r}: the function returned {what}, "
                             "expected real numbers")
        if v.shape != (n,):
            raise ValueError(f"{source}: derived channel {ch!r}: the function returned shape {v.shape}, "
                             f"expected ({n},), one value per sample")
        out[ch] = np.array(v, dtype=np.float64)
    return out
