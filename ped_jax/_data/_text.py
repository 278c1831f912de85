"""Loading flight test records into :class:`ped_jax.Maneuver`.

Every loader selects the ``inputs`` and ``outputs`` channels by name, takes an
optional time slice, checks the sampling, carries unit labels, and returns a
:class:`~ped_jax.Maneuver`.  Bad input raises ``ValueError`` naming the source
(file), the channel and the row:

* in text files (CSV, ASCII) a row is the **1-based line number of the file**,
  counting header, comment and blank lines, as an editor shows it;
* in arrays, NPZ files and DataFrames it is the **0-based sample index**
  (a DataFrame also gives the index label).

Column numbers in a ``columns`` map are **1-based** (column 1 is the first
column), as in the data sheets of flight test records; a string names a header.

An angle channel (a name containing alpha/alf/theta/the/beta/bet/phi, or the
unit ``"rad"``) with a value beyond ±π raises a :class:`UserWarning`: it looks
like degrees where the model expects radians.  Use ``scale={"alpha": math.pi / 180}``
to convert on loading.

A channel can also be computed from the loaded columns: ``derived={"delta_a": lambda c:
(c["da_right"] - c["da_left"]) / 2}`` (every loader; see :mod:`ped_jax._data._derived`).
"""

from __future__ import annotations

import codecs
import contextlib
import csv
import io
import json
import math
import os
import re
import tempfile
import warnings
import zipfile
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ._derived import Columns as _Columns
from ._derived import Derived, derived_map
from ._derived import compute as _derive
from ._maneuver import Maneuver, check_tolerance, label_map, real_array, real_number, uniform_time, unit_label

__all__ = ["from_arrays", "from_dataframe", "load_ascii", "load_csv", "load_npz", "save_csv", "save_npz"]

ANGLE_KEYS = ("alpha", "alf", "theta", "the", "beta", "bet", "phi")
DEGREE_UNITS = ("deg", "degree", "degrees", "°")
_UNIT_HEADER = re.compile(r"^\s*(?P<name>.*?)\s*\[(?P<unit>[^\]]*)\]\s*$")
_NPZ_META = "__ped_jax__"

Columns = Mapping[str, "str | int"]


# -- the common part: channels -> checked Maneuver ---------------------------------------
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
    t = np.asarray(time, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"{source}: time channel {time_name!r} must be 1-D, got shape {t.shape}")
    n = t.size
    if n == 0:
        raise ValueError(f"{source}: no data rows")

    def check_finite(ch: str, v: np.ndarray, offset: int = 0) -> None:
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"{source}: channel {ch!r}, {row(offset + k)}: non-finite value {float(v[k])}"
                             + (f" ({bad.size} such samples)" if bad.size > 1 else ""))

    check_finite(time_name, t)
    for ch, v in chans.items():
        if np.shape(v) != (n,):
            raise ValueError(f"{source}: channel {ch!r} has shape {np.shape(v)}, time has ({n},)")

    # time slice (inclusive), then the checks on what is kept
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
    ts = grid
    data = {}
    for ch, v in chans.items():
        v = np.asarray(v, dtype=np.float64)[lo:hi + 1]
        check_finite(ch, v, lo)
        data[ch] = v * scale[ch] if ch in scale else v

    for ch, v in data.items():
        unit = units.get(ch)
        if _looks_like_angle(ch, unit):
            k = int(np.abs(v).argmax())
            if abs(v[k]) > math.pi:
                warnings.warn(
                    f"{source}: angle channel {ch!r} reaches {v[k]:.6g} at {row(lo + k)}, beyond ±π: "
                    "it looks like degrees where the model expects radians "
                    "(convert with scale={%r: math.pi / 180})" % ch,
                    UserWarning, stacklevel=3,
                )
    out_units = {k: v for k, v in units.items() if k in data or k == time_name}
    try:
        return Maneuver(
            ts, {c: data[c] for c in inputs}, {c: data[c] for c in outputs},
            name=name, initial_state=initial_state, units=out_units, time_tolerance=time_tolerance,
        )
    except (TypeError, ValueError) as err:
        raise type(err)(f"{source}: {err}") from None


def _sample_row(k: int) -> str:
    return f"sample {k} (0-based)"


def _source(path) -> str:
    return f"file {os.fspath(path)!r}"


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


def _text_option(source: str, field: str, value, one_char: bool = False) -> str:
    if not isinstance(value, str) or (one_char and len(value) != 1):
        raise TypeError(f"{source}: {field} must be {'one character' if one_char else 'a string'}, got {value!r}")
    return value


def _time_key(time, columns):
    """(time channel name, its column spec)."""
    if isinstance(time, bool) or not isinstance(time, (str, int, np.integer)):
        raise TypeError(f"time: expected a channel name or a 1-based column number, got {time!r}")
    if isinstance(time, str):
        return time, (columns or {}).get(time, time)
    return "t", int(time)


# -- arrays ---------------------------------------------------------------------------------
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


# -- NPZ ------------------------------------------------------------------------------------
def load_npz(
    path: str | os.PathLike,
    inputs: Sequence[str] | None = None,
    outputs: Sequence[str] | None = None,
    time: str = "time",
    *,
    columns: Mapping[str, str] | None = None,
    units: Mapping[str, str] | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
    name: str | None = None,
    initial_state: Mapping[str, float] | None = None,
    scale: Mapping[str, float] | None = None,
    time_tolerance: float = 1e-3,
    derived: Derived | None = None,
) -> Maneuver:
    """A maneuver from an ``.npz`` file holding one 1-D array per channel.

    ``columns`` maps a channel to its array key where they differ.  A file written
    by :func:`save_npz` also carries the inputs, outputs, units, name and initial
    state, used where the arguments are not given.  ``derived`` as for
    :func:`from_arrays` (the functions get the arrays by key and by the channel names
    of ``columns``).  Rows in errors: 0-based samples.
    """
    source = _source(path)
    with _open_npz(path, source) as npz:
        keys = list(npz.files)
        meta = {}
        if _NPZ_META in keys:
            meta = json.loads(str(npz[_NPZ_META]))
            keys.remove(_NPZ_META)
        inputs = meta.get("inputs", ()) if inputs is None else inputs
        outputs = meta.get("outputs", ()) if outputs is None else outputs
        time = meta.get("time", time) if time == "time" and "time" not in keys else time
        units = {**meta.get("units", {}), **_units(source, units)}
        name = meta.get("name", Path(path).stem) if name is None else name
        if initial_state is None and meta.get("initial_state"):
            initial_state = meta["initial_state"]
        columns = _column_map(source, columns)
        inputs, outputs = _check_names(source, inputs, outputs, time)
        derived = derived_map(source, derived, inputs, outputs)

        def get(ch: str) -> np.ndarray:
            key = columns.get(ch, ch)
            if key not in keys:
                raise ValueError(f"{source}: channel {ch!r}: no array {key!r}; arrays are {keys}")
            a = _npz_array(npz, key, f"{source}: channel {ch!r}: array {key!r}")
            if a.ndim != 1:
                raise ValueError(f"{source}: channel {ch!r}: array {key!r} has shape {a.shape}, expected 1-D")
            try:
                return a.astype(np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"{source}: channel {ch!r}: array {key!r} is not numeric") from None

        t = get(time)
        chans = {}
        for c in inputs + outputs:
            if c in derived:
                continue
            a = get(c)
            if a.shape != t.shape:
                raise ValueError(f"{source}: channel {c!r} has {a.size} samples, time {time!r} has {t.size}")
            chans[c] = a
        chans.update(_derive(source, derived, _Columns(keys + list(columns), get), t.size))
    return _build(source, time, t, chans, _sample_row, inputs, outputs, units, t_start, t_end,
                  name, initial_state, scale, time_tolerance)


def _missing(err: OSError, source: str) -> Exception | None:
    """The error to raise for a data file that is not there or is a folder (None: another)."""
    if isinstance(err, FileNotFoundError):
        return FileNotFoundError(f"{source}: not found")
    if isinstance(err, IsADirectoryError):
        return ValueError(f"{source}: is a directory, not a data file")
    return None


_ZIP_SIGNATURES = (b"PK\x03\x04", b"PK\x05\x06")  # what np.load opens as an .npz archive
_NPY_MAGIC = b"\x93NUMPY"


def read_head(path, source: str, size: int) -> bytes:
    """The first ``size`` bytes of a data file, to tell what it is; a missing, folder or unreadable
    file is an error naming it."""
    try:
        with open(os.fspath(path), "rb") as f:
            return f.read(size)
    except OSError as err:
        raise _missing(err, source) or ValueError(f"{source}: cannot be read ({err.strerror or err})") from None


def _open_npz(path, source: str):
    """The archive, or an error saying what the file is instead (NumPy would try it as a pickle)."""
    head = read_head(path, source, 4096)
    if not head.startswith(_ZIP_SIGNATURES):
        raise ValueError(f"{source}: {_not_npz(head)}")
    try:
        return np.load(os.fspath(path), allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"{source}: is a damaged or truncated .npz archive ({err})") from None


def _not_npz(head: bytes) -> str:
    if not head:
        return "is empty, not an .npz archive"
    if head.startswith(_NPY_MAGIC):
        return ("holds one NumPy array (.npy), not an .npz archive of named arrays: read it with np.load "
                "and pass it to from_arrays")
    line = _first_text_line(head)
    if line is None:
        return "not an .npz archive (not a zip file)"
    return (f"not an .npz archive: it looks like a text file ({line}); read it with load_csv (delimited "
            "columns under a header row) or load_ascii (whitespace-separated columns)")


def _first_text_line(head: bytes) -> str | None:
    """'line k: text' of the first non-blank line, if ``head`` reads as UTF-8 text."""
    if b"\x00" in head:
        return None
    try:
        text = codecs.getincrementaldecoder("utf-8-sig")().decode(head)  # a cut last character is fine
    except UnicodeDecodeError:
        return None
    for k, ln in enumerate(text.splitlines()):
        if ln.strip():
            return f"line {k + 1}: {ln.strip()[:60]!r}"
    return "blank lines only"


def _npz_array(npz, key: str, what: str) -> np.ndarray:
    try:
        return npz[key]
    except ValueError as err:
        if "allow_pickle" in str(err):  # NumPy's advice to unpickle is not ours to pass on
            raise ValueError(f"{what} holds Python objects, not numbers") from None
        raise ValueError(f"{what} cannot be read ({err})") from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        raise ValueError(f"{what} cannot be read: the archive is damaged ({err})") from None


def save_npz(maneuver: Maneuver, path: str | os.PathLike, time: str = "time") -> Path:
    """Write ``maneuver`` to an ``.npz`` that :func:`load_npz` reads back as it was (atomically)."""
    if not isinstance(maneuver, Maneuver):
        raise TypeError(f"save_npz: expected a Maneuver, got {type(maneuver).__name__}")
    if time in maneuver.channels:
        raise ValueError(f"save_npz: time key {time!r} clashes with a channel name")
    meta = {"inputs": list(maneuver.inputs), "outputs": list(maneuver.outputs), "time": time,
            "units": dict(maneuver.units), "name": maneuver.name,
            "initial_state": dict(maneuver.initial_state)}
    arrays = {time: maneuver.time, **maneuver.inputs, **maneuver.outputs}
    buf = io.BytesIO()
    np.savez(buf, **arrays, **{_NPZ_META: np.array(json.dumps(meta))})
    return write_atomic(path, buf.getvalue())


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _umask()  # read once, at import: setting it is process-wide


def write_atomic(path: str | os.PathLike, data: str | bytes) -> Path:
    """Write ``data`` to ``path`` complete or not at all: a temporary file beside it, then a rename.

    An interrupted or failed write leaves ``path`` as it was and no temporary file.  An
    ``OSError`` (of the same kind) names ``path`` and what is wrong, never the temporary file.
    """
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    except OSError as err:
        raise _write_error(path, err, _folder_problem(path.parent, err)) from None
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o666 & ~_UMASK)  # as open() would create it, not mkstemp's 0600
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(err, OSError):
            why = "it is a directory" if path.is_dir() else (err.strerror or str(err))
            raise _write_error(path, err, why) from None
        raise
    return path


def _folder_problem(folder: Path, err: OSError) -> str:
    if not folder.exists():
        return f"the folder {os.fspath(folder)!r} does not exist"
    if not folder.is_dir():
        return f"{os.fspath(folder)!r} is not a folder"
    return f"cannot create a file in the folder {os.fspath(folder)!r} ({err.strerror or err})"


def _write_error(path: Path, err: OSError, why: str) -> OSError:
    new = type(err)(f"file {os.fspath(path)!r}: cannot write it: {why}")
    new.errno = err.errno  # kept for callers that test it; strerror stays unset so str() is the message
    return new


# -- text files -----------------------------------------------------------------------------
def _read_lines(path, source: str) -> list[str]:
    try:
        with open(os.fspath(path), encoding="utf-8-sig", newline="") as f:
            return f.read().splitlines()
    except (FileNotFoundError, IsADirectoryError) as err:
        raise _missing(err, source) from None
    except UnicodeDecodeError as err:
        raise ValueError(f"{source}: not a text file ({err})") from None


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        s = text.strip()
        if s.lower() in ("", "nan", "na", "n/a"):
            return math.nan
        return float(s.replace("D", "E").replace("d", "e"))  # Fortran exponents


def _parse_table(source: str, rows: list[tuple[int, list[str]]], cols: dict[str, int],
                 ncols: int, reference: str, col_text: Callable[[int], str]) -> dict[str, np.ndarray]:
    """Numbers of the wanted (0-based) columns; rows are (1-based line, fields)."""
    out = {ch: np.empty(len(rows)) for ch in cols}
    for r, (line, fields) in enumerate(rows):
        if len(fields) != ncols:
            wanted = [ch for ch, j in cols.items() if j >= len(fields)]
            raise ValueError(
                f"{source}: line {line} has {len(fields)} columns, expected {ncols} as in {reference}"
                + (f" (channel {wanted[0]!r} is missing there)" if wanted else "")
            )
        for ch, j in cols.items():
            try:
                out[ch][r] = _number(fields[j])
            except ValueError:
                raise ValueError(
                    f"{source}: channel {ch!r} ({col_text(j)}), line {line}: "
                    f"{fields[j].strip()!r} is not a number"
                ) from None
    return out


def _column_index(source: str, ch: str, spec, ncols: int, header: list[str] | None,
                  header_line: int | None = None) -> int:
    """0-based column index of channel ``ch`` from a header name or a 1-based number."""
    if isinstance(spec, bool) or not isinstance(spec, (str, int, np.integer)):
        raise TypeError(f"{source}: columns[{ch!r}] must be a header name or a 1-based column number, "
                        f"got {spec!r}")
    if isinstance(spec, (int, np.integer)):
        if not 1 <= spec <= ncols:
            raise ValueError(f"{source}: channel {ch!r}: column {spec} is out of range; the file has "
                             f"{ncols} columns (column numbers are 1-based)")
        return int(spec) - 1
    if header is None:
        raise ValueError(f"{source}: channel {ch!r}: the file has no header, so its column must be a "
                         f"1-based number, got {spec!r}")
    names = [_split_unit(h)[0] for h in header]
    found = [j for j, (h, n) in enumerate(zip(header, names)) if h.strip() == spec or n == spec]
    if len(found) > 1:  # 'q' and 'q [deg/s]' are both named q
        raise ValueError(f"{source}: channel {ch!r}: the header (line {header_line}) names column {spec!r} "
                         f"{_how_often(len(found))}, as columns {_and(j + 1 for j in found)}; rename one or "
                         "give the channel's column by its 1-based number (columns=)")
    if found:
        return found[0]
    raise ValueError(f"{source}: missing channel {ch!r}: no column {spec!r} in the header {names}")


def _split_unit(header: str) -> tuple[str, str | None]:
    m = _UNIT_HEADER.match(header)
    if m and m.group("name"):
        return m.group("name"), m.group("unit").strip()
    return header.strip(), None


def load_csv(
    path: str | os.PathLike,
    inputs: Sequence[str],
    outputs: Sequence[str],
    time: str | int = "t",
    columns: Columns | None = None,
    units: Mapping[str, str] | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
    name: str | None = None,
    *,
    delimiter: str = ",",
    comment: str = "#",
    initial_state: Mapping[str, float] | None = None,
    scale: Mapping[str, float] | None = None,
    time_tolerance: float = 1e-3,
    derived: Derived | None = None,
) -> Maneuver:
    """A maneuver from a CSV file with a header row.

    Arguments:
        path: the file.  Lines starting with ``comment`` and blank lines are skipped;
            the first other line is the header.  A header cell ``alpha [rad]`` names
            channel ``alpha`` with unit ``rad``.
        inputs, outputs: the channels of the maneuver.
        time: the time channel (a header name, or a 1-based column number).
        columns: channel -> header name or 1-based column number, where the
            channel name is not itself the header.
        units: channel -> unit label (overrides units from the header).
        t_start, t_end: keep the samples with ``t_start <= t <= t_end``.
        name: the maneuver label (default: the file name without extension).
        delimiter: the field separator.
        initial_state, scale, time_tolerance: as for :func:`from_arrays`.
        derived: channel -> function of the loaded columns, as for :func:`from_arrays`;
            the columns are named by the header (without the unit) and by the
            channel names of ``columns``.

    Rows in error messages are 1-based line numbers of the file.
    """
    source = _source(path)
    columns = _column_map(source, columns)
    delimiter = _text_option(source, "delimiter", delimiter, one_char=True)
    comment = _text_option(source, "comment", comment)
    time_name, time_spec = _time_key(time, columns)
    inputs, outputs = _check_names(source, inputs, outputs, time_name)
    lines = _read_lines(path, source)
    body = [(k + 1, ln) for k, ln in enumerate(lines)
            if ln.strip() and not (comment and ln.lstrip().startswith(comment))]
    if not body:
        raise ValueError(f"{source}: empty file (no header row)")
    parsed = list(csv.reader([ln for _, ln in body], delimiter=delimiter))
    (hline, header), rows = (body[0][0], parsed[0]), [(body[k][0], f) for k, f in enumerate(parsed) if k]
    if not rows:
        raise ValueError(f"{source}: no data rows after the header (line {hline})")
    ncols = len(header)
    derived = derived_map(source, derived, inputs, outputs)
    index = lambda c: _column_index(source, c, columns.get(c, c), ncols, header, hline)  # noqa: E731
    cols = {time_name: _column_index(source, time_name, time_spec, ncols, header, hline)}
    cols.update({c: index(c) for c in inputs + outputs if c not in derived})
    header_units = {c: u for c in cols if (u := _split_unit(header[cols[c]])[1])}
    reference, col_text = f"the header (line {hline})", lambda j: f"column {j + 1} {header[j].strip()!r}"
    data = _parse_table(source, rows, cols, ncols, reference, col_text)
    lines_of = [ln for ln, _ in rows]
    t = data.pop(time_name)
    names = [_split_unit(h)[0] for h in header] + list(columns)
    read = lambda c: _parse_table(source, rows, {c: index(c)}, ncols, reference, col_text)[c]  # noqa: E731
    data.update(_derive(source, derived, _Columns(names, read), t.size))
    return _build(source, time_name, t, data, lambda k: f"line {lines_of[k]}", inputs, outputs,
                  {**header_units, **_units(source, units)}, t_start, t_end,
                  Path(path).stem if name is None else name, initial_state, scale, time_tolerance)


def load_ascii(
    path: str | os.PathLike,
    columns: Mapping[str, int],
    inputs: Sequence[str],
    outputs: Sequence[str],
    time: str | int = "t",
    units: Mapping[str, str] | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
    name: str | None = None,
    *,
    comment: str = "#",
    skip_rows: int = 0,
    initial_state: Mapping[str, float] | None = None,
    scale: Mapping[str, float] | None = None,
    time_tolerance: float = 1e-3,
    derived: Derived | None = None,
) -> Maneuver:
    """A maneuver from a whitespace-separated text file without a header.

    Arguments:
        path: the file; every non-blank, non-comment line after ``skip_rows`` lines
            is one sample with the same number of columns.
        columns: channel -> **1-based** column number (column 1 is the first), for
            the time channel and every input and output, e.g. for the HFB-320 record
            ``{"t": 1, "delta_e": 2, "F_e": 4, "V": 5, "alpha": 6, ...}``.
        inputs, outputs: the channels of the maneuver.
        time: the time channel's name in ``columns`` (or its 1-based column number).
        units, t_start, t_end, initial_state, scale, time_tolerance: as for :func:`load_csv`.
        name: the maneuver label (default: the file name without extension).
        derived: channel -> function of the loaded columns, as for :func:`from_arrays`;
            the columns are those named in ``columns`` (a column only a derived
            channel uses is named there too), e.g. ``columns={"da_l": 5, "da_r": 6}``
            with ``derived={"delta_a": lambda c: (c["da_r"] - c["da_l"]) / 2}``.

    Fortran exponents (``1.0D-03``) are read.  Rows in error messages are 1-based
    line numbers of the file.
    """
    source = _source(path)
    if not isinstance(columns, Mapping):
        raise TypeError(f"{source}: columns must map channel names to 1-based column numbers")
    comment = _text_option(source, "comment", comment)
    if isinstance(skip_rows, bool) or not isinstance(skip_rows, (int, np.integer)) or skip_rows < 0:
        raise TypeError(f"{source}: skip_rows must be an integer >= 0, got {skip_rows!r}")
    time_name, time_spec = _time_key(time, columns)
    inputs, outputs = _check_names(source, inputs, outputs, time_name)
    lines = _read_lines(path, source)
    rows = [(k + 1, ln.split()) for k, ln in enumerate(lines)
            if k >= skip_rows and ln.strip() and not (comment and ln.lstrip().startswith(comment))]
    if not rows:
        raise ValueError(f"{source}: no data rows")
    _refuse_delimited(source, [(ln, lines[ln - 1]) for ln, _ in rows[:2]])
    ncols = len(rows[0][1])
    derived = derived_map(source, derived, inputs, outputs)

    def index(c: str) -> int:
        spec = time_spec if c == time_name else columns.get(c)
        if spec is None:
            raise ValueError(f"{source}: missing channel {c!r}: it is not in columns {dict(columns)}")
        if isinstance(spec, str):
            raise TypeError(f"{source}: columns[{c!r}] must be a 1-based column number (the file has no "
                            f"header), got {spec!r}")
        return _column_index(source, c, spec, ncols, None)

    cols = {c: index(c) for c in (time_name,) + inputs + outputs if c not in derived}
    reference, col_text = f"the first data line (line {rows[0][0]})", lambda j: f"column {j + 1}"
    data = _parse_table(source, rows, cols, ncols, reference, col_text)
    lines_of = [ln for ln, _ in rows]
    t = data.pop(time_name)
    read = lambda c: _parse_table(source, rows, {c: index(c)}, ncols, reference, col_text)[c]  # noqa: E731
    data.update(_derive(source, derived, _Columns(list(columns), read), t.size))
    return _build(source, time_name, t, data, lambda k: f"line {lines_of[k]}", inputs, outputs,
                  units, t_start, t_end, Path(path).stem if name is None else name,
                  initial_state, scale, time_tolerance)


_DELIMITERS = {",": "comma", ";": "semicolon"}  # tabs are whitespace: load_ascii reads them


def _refuse_delimited(source: str, first: list[tuple[int, str]]) -> None:
    """A comma/semicolon-separated file (first data lines given) is load_csv's, not load_ascii's."""
    (line, text), later = first[0], first[1:]
    for d, kind in _DELIMITERS.items():
        use = "load_csv" if d == "," else f"load_csv(..., delimiter={d!r})"
        if _numbers_split_at(text, d):
            raise ValueError(f"{source}: line {line} looks {kind}-separated ({text.strip()[:60]!r}), but "
                             f"load_ascii reads columns separated by whitespace: use {use}, after you add a "
                             "header line naming the columns (load_csv reads the first line as the header)")
        if later and _numbers_split_at(later[0][1], d) and text.count(d) == later[0][1].count(d):
            raise ValueError(f"{source}: the file looks {kind}-separated with a header (line {line}: "
                             f"{text.strip()[:60]!r}), but load_ascii reads whitespace-separated columns "
                             f"without a header: use {use}, which reads the header names")


def _numbers_split_at(text: str, d: str) -> bool:
    """Whether ``text`` is 2 or more numbers separated by ``d`` (a decimal comma is not)."""
    parts = text.split(d)
    if len(parts) < 2 or not any(p.strip() for p in parts):
        return False
    try:
        for p in parts:
            _number(p)
    except ValueError:
        return False
    return True


def save_csv(maneuver: Maneuver, path: str | os.PathLike, time: str = "t", delimiter: str = ",") -> Path:
    """Write ``maneuver`` as CSV (header ``name [unit]``, full float precision), atomically.

    :func:`load_csv` reads it back with the same values and units.
    """
    if not isinstance(maneuver, Maneuver):
        raise TypeError(f"save_csv: expected a Maneuver, got {type(maneuver).__name__}")
    if time in maneuver.channels:
        raise ValueError(f"save_csv: time column {time!r} clashes with a channel name")
    names = [time, *maneuver.inputs, *maneuver.outputs]
    units = {time: maneuver.units.get(time, "s"), **maneuver.units}
    header = [f"{n} [{units[n]}]" if units.get(n) else n for n in names]
    cols = [maneuver.time] + [maneuver[c] for c in names[1:]]
    buf = io.StringIO(newline="")
    w = csv.writer(buf, delimiter=delimiter)
    w.writerow(header)
    for k in range(maneuver.n_samples):
        w.writerow([repr(float(c[k])) for c in cols])
    return write_atomic(path, buf.getvalue())
