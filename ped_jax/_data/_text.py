"""Text files: :func:`load_csv` (delimited, under a header row), :func:`load_ascii`
(whitespace-separated, no header) and :func:`save_csv`.  Rows in errors are the 1-based
line numbers of the file, counting header, comment and blank lines, as an editor shows them."""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ._channels import _and, _build, _check_names, _column_map, _how_often, _units
from ._derived import Columns as _Columns
from ._derived import Derived, derived_map
from ._derived import compute as _derive
from ._files import _missing, _source, write_atomic
from ._maneuver import Maneuver

__all__ = ["load_ascii", "load_csv", "save_csv"]

_UNIT_HEADER = re.compile(r"^\s*(?P<name>.*?)\s*\[(?P<unit>[^\]]*)\]\s*$")

Columns = Mapping[str, "str | int"]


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
