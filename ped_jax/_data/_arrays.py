"""Records already in memory: :func:`from_arrays` (an ``(N, k)`` array) and :func:`from_dataframe`
(a pandas ``DataFrame``).  Rows in errors are 0-based samples (a DataFrame's also give the index label)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ._channels import _and, _build, _channel_list, _check_names, _column_map, _how_often, _sample_row
from ._derived import Columns as _Columns
from ._derived import Derived, derived_map
from ._derived import compute as _derive
from ._maneuver import Maneuver, real_array

__all__ = ["from_arrays", "from_dataframe"]


def from_arrays(
    time,
    data,
    names: Sequence[str],
    inputs: Sequence[str],
    outputs: Sequence[str],
    *,
    units: Mapping[str, str] | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
    name: str = "maneuver",
    initial_state: Mapping[str, float] | None = None,
    scale: Mapping[str, float] | None = None,
    time_tolerance: float = 1e-3,
    derived: Derived | None = None,
) -> Maneuver:
    """A maneuver from an ``(N, k)`` array whose columns are named by ``names``.

    Arguments:
        time: the ``(N,)`` sample times [s], or the name of the time column in ``names``.
        data: ``(N, k)`` array, one column per channel.
        names: the ``k`` channel names of the columns.
        inputs, outputs: the channels that become the maneuver's inputs / outputs.
        units: channel -> unit label, carried into ``Maneuver.units``.
        t_start, t_end: keep the samples with ``t_start <= t <= t_end``.
        name: the maneuver's label.
        initial_state: passed to :class:`~ped_jax.Maneuver`.
        scale: channel -> factor applied on loading (e.g. ``math.pi / 180``).
        time_tolerance: allowed deviation of a time step from the mean step, relative
            (default 1e-3: recorders often print jittered time stamps such as
            18.40001); within it the times are replaced by the uniform grid
            ``t[0] + k * mean step``, beyond it the sampling is an error.
        derived: channel -> function of the loaded columns, for channels computed on
            loading, e.g. ``{"delta_a": lambda c: (c["da_right"] - c["da_left"]) / 2}``: the
            function gets a read-only mapping column name -> ``(N,)`` float64 array (the
            whole record, before the time slice and before ``scale``, which applies to
            its result) and returns the ``(N,)`` values.  The same in every loader.

    Rows in error messages are 0-based sample indices.
    """
    source = f"arrays {name!r}"
    names = _channel_list("names", names)
    arr = real_array(f"{source}: data", data)
    if arr.ndim == 1 and len(names) == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{source}: data must be an (N, k) array, got shape {arr.shape}")
    if arr.shape[1] != len(names):
        raise ValueError(f"{source}: data has {arr.shape[1]} columns but {len(names)} names were given")
    col = {n: arr[:, j] for j, n in enumerate(names)}
    if isinstance(time, str):
        if time not in col:
            raise ValueError(f"{source}: time channel {time!r} is not among the names {list(names)}")
        time_name, t = time, col[time]
    else:
        time_name, t = "time", real_array(f"{source}: time", time)
        if t.shape != (arr.shape[0],):
            raise ValueError(f"{source}: time has shape {t.shape} but data has {arr.shape[0]} rows")
    inputs, outputs = _check_names(source, inputs, outputs, time_name)
    derived = derived_map(source, derived, inputs, outputs)
    missing = [c for c in inputs + outputs if c not in col and c not in derived]
    if missing:
        raise ValueError(f"{source}: channel {missing[0]!r} is not among the names {list(names)}")
    chans = {c: col[c] for c in inputs + outputs if c not in derived}
    chans.update(_derive(source, derived, _Columns(names, col.__getitem__), arr.shape[0]))
    return _build(source, time_name, t, chans, _sample_row, inputs, outputs, units, t_start, t_end,
                  name, initial_state, scale, time_tolerance)


def from_dataframe(
    df,
    inputs: Sequence[str],
    outputs: Sequence[str],
    time: str | None = "t",
    *,
    columns: Mapping[str, str] | None = None,
    units: Mapping[str, str] | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
    name: str = "maneuver",
    initial_state: Mapping[str, float] | None = None,
    scale: Mapping[str, float] | None = None,
    time_tolerance: float = 1e-3,
    derived: Derived | None = None,
) -> Maneuver:
    """A maneuver from a pandas ``DataFrame`` (pandas is optional: it is not imported here).

    ``time`` names the time column (``None``: the index); ``columns`` maps a
    channel to its DataFrame column label where they differ.  Other arguments as
    for :func:`from_arrays` (``derived`` functions get the columns by label and by
    the channel names of ``columns``).  Rows in errors: the 0-based position and the index label.
    """
    source = f"DataFrame {name!r}"
    if not hasattr(df, "columns") or not hasattr(df, "index"):
        raise TypeError(f"{source}: expected a pandas DataFrame, got {type(df).__name__}")
    columns = _column_map(source, columns)
    labels = list(df.columns)
    time_name = "t" if time is None else str(time)
    inputs, outputs = _check_names(source, inputs, outputs, time_name)
    derived = derived_map(source, derived, inputs, outputs)

    def get(ch: str, label) -> np.ndarray:
        if label not in labels:
            raise ValueError(f"{source}: channel {ch!r}: no column {label!r}; columns are {labels}")
        where = [j for j, lab in enumerate(labels) if lab == label]
        if len(where) > 1:
            raise ValueError(f"{source}: channel {ch!r}: column label {label!r} appears {_how_often(len(where))}, "
                             f"at positions {_and(where)} (0-based)")
        try:
            return np.asarray(df[label].to_numpy(dtype=np.float64), dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: channel {ch!r} (column {label!r}) is not numeric: {err}") from None

    if time is None:
        try:
            t = np.asarray(df.index.to_numpy(dtype=np.float64), dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: the index is not numeric time: {err}") from None
    else:
        t = get(time_name, columns.get(time_name, time_name))
    chans = {c: get(c, columns.get(c, c)) for c in inputs + outputs if c not in derived}
    names = [str(lab) for lab in labels] + list(columns)
    chans.update(_derive(source, derived, _Columns(names, lambda c: get(c, columns.get(c, c))), t.size))
    index = list(df.index)

    def row(k: int) -> str:
        return f"sample {k} (0-based, index {index[k]!r})"

    return _build(source, time_name, t, chans, row, inputs, outputs, units, t_start, t_end,
                  name, initial_state, scale, time_tolerance)
