"""NumPy ``.npz`` files: :func:`load_npz` and :func:`save_npz` (the archive carries the
maneuver's channels, units and name).  Rows in errors are 0-based samples."""

from __future__ import annotations

import codecs
import io
import json
import os
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ._channels import _build, _check_names, _column_map, _sample_row, _units
from ._derived import Columns as _Columns
from ._derived import Derived, derived_map
from ._derived import compute as _derive
from ._files import _source, read_head, write_atomic
from ._maneuver import Maneuver

__all__ = ["load_npz", "save_npz"]

_NPZ_META = "__ped_jax__"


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


_ZIP_SIGNATURES = (b"PK\x03\x04", b"PK\x05\x06")  # what np.load opens as an .npz archive
_NPY_MAGIC = b"\x93NUMPY"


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
