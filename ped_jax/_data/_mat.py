"""Loading MATLAB ``.mat`` files into :class:`ped_jax.Maneuver`.

Versions 4 to 7 are read with SciPy's ``scipy.io.loadmat`` (SciPy comes with JAX);
version 7.3 files are HDF5 and are read with h5py where it is installed
(``pip install 'ped_jax[mat]'``).  A channel is a variable (a row or column vector), or
one column of a matrix variable, ``("Z", 4)``: column 4 (1-based, as in
:func:`ped_jax.load_ascii`) of ``Z``, e.g. the reference toolbox's ``Z``/``Uinp``/``t``
layout.  Rows in errors are 0-based samples.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ._channels import _build, _check_names, _sample_row, _units
from ._derived import Columns, Derived, compute, derived_map
from ._files import _source, read_head
from ._maneuver import Maneuver

__all__ = ["load_mat"]

_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def load_mat(
    path: str | os.PathLike,
    inputs: Sequence[str],
    outputs: Sequence[str],
    time: str = "t",
    *,
    columns: Mapping[str, str | tuple[str, int]] | None = None,
    units: Mapping[str, str] | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
    name: str | None = None,
    initial_state: Mapping[str, float] | None = None,
    scale: Mapping[str, float] | None = None,
    time_tolerance: float = 1e-3,
    derived: Derived | None = None,
) -> Maneuver:
    """A maneuver from a MATLAB ``.mat`` file.

    Arguments:
        path: the file (MATLAB versions 4 to 7 through ``scipy.io.loadmat``; version
            7.3, which is HDF5, through h5py: ``pip install 'ped_jax[mat]'``).
        inputs, outputs: the channels of the maneuver.
        time: the time channel: a variable name, or a channel of ``columns``.
        columns: channel -> where it is in the file, where the channel name is not
            itself a vector variable: a variable name (a row or column vector), or
            ``(variable, column)`` for one column of a matrix, the column **1-based**
            as in :func:`load_ascii`; e.g. for the toolbox layout ``Z`` (N x outputs),
            ``Uinp`` (N x inputs), ``t`` (N x 1):
            ``{"p": ("Z", 4), "delta_a": ("Uinp", 1)}``.
        units, t_start, t_end, initial_state, scale, time_tolerance: as for :func:`load_csv`.
        name: the maneuver label (default: the file name without extension).
        derived: channel -> function of the loaded columns, as for :func:`from_arrays`;
            the columns are the vector variables and the channels of ``columns``.

    Rows in error messages are 0-based sample indices.  A variable that is missing
    (the error lists those there), not numeric, not a vector or of another length
    than the time raises ``ValueError`` naming the file, the channel and the variable.
    """
    source = _source(path)
    columns = _mat_columns(source, columns)
    if not isinstance(time, str) or not time:
        raise TypeError(f"{source}: time must be a variable name or a channel of columns, got {time!r}")
    inputs, outputs = _check_names(source, inputs, outputs, time)
    derived = derived_map(source, derived, inputs, outputs)
    units = _units(source, units)
    variables = _read_variables(path, source)

    def get(ch: str) -> np.ndarray:
        return _channel(source, ch, columns.get(ch, ch), variables)

    t = get(time)
    chans = {}
    for c in inputs + outputs:
        if c in derived:
            continue
        a = get(c)
        if a.shape != t.shape:
            raise ValueError(f"{source}: channel {c!r} ({_where(columns.get(c, c))}) has {a.size} samples, "
                             f"the time {time!r} ({_where(columns.get(time, time))}) has {t.size}")
        chans[c] = a
    chans.update(compute(source, derived, Columns(list(variables) + list(columns), get), t.size))
    return _build(source, time, t, chans, _sample_row, inputs, outputs, units, t_start, t_end,
                  Path(path).stem if name is None else name, initial_state, scale, time_tolerance)


def _mat_columns(source: str, columns) -> dict[str, tuple[str, int | None]]:
    """channel -> (variable, 1-based column or None for a vector)."""
    if columns is None:
        return {}
    if not isinstance(columns, Mapping):
        raise TypeError(f"{source}: columns must map channel names to a variable name or (variable, "
                        f"1-based column), got {columns!r}")
    out = {}
    for ch, spec in columns.items():
        if isinstance(spec, str) and spec:
            out[ch] = (spec, None)
            continue
        ok = (isinstance(spec, (tuple, list)) and len(spec) == 2 and isinstance(spec[0], str) and spec[0]
              and isinstance(spec[1], (int, np.integer)) and not isinstance(spec[1], (bool, np.bool_)))
        if not ok:
            raise TypeError(f"{source}: columns[{ch!r}] must be a variable name or (variable, 1-based column), "
                            f"e.g. ('Z', 4), got {spec!r}")
        if spec[1] < 1:
            raise ValueError(f"{source}: columns[{ch!r}]: column {spec[1]} of {spec[0]!r}: column numbers "
                             "are 1-based")
        out[ch] = (spec[0], int(spec[1]))
    return out


def _where(spec) -> str:
    var, col = (spec, None) if isinstance(spec, str) else spec
    return f"variable {var!r}" if col is None else f"column {col} of variable {var!r}"


def _channel(source: str, ch: str, spec, variables: Mapping[str, np.ndarray]) -> np.ndarray:
    """The (N,) float64 values of channel ``ch`` (``spec``: a variable, or (variable, column))."""
    var, col = (spec, None) if isinstance(spec, str) else spec
    if var not in variables:
        there = ", ".join(f"{k} {_shape(v)}" for k, v in variables.items()) or "none"
        raise ValueError(f"{source}: channel {ch!r}: no variable {var!r}; the variables are: {there}")
    a = variables[var]
    if a.dtype.kind not in "biuf":
        raise ValueError(f"{source}: channel {ch!r}: variable {var!r} is not numeric ({_kind(a)})")
    if col is None:
        if a.ndim > 2 or (a.ndim == 2 and min(a.shape) != 1) or a.size == 0:
            hint = (f"; select a column with columns={{{ch!r}: ({var!r}, 1)}} (1-based)"
                    if a.ndim == 2 and a.size else "")
            raise ValueError(f"{source}: channel {ch!r}: variable {var!r} has shape {_shape(a)}, "
                             f"expected a row or column vector{hint}")
        return np.asarray(a, dtype=np.float64).reshape(-1)
    if a.ndim != 2:
        raise ValueError(f"{source}: channel {ch!r}: variable {var!r} has shape {_shape(a)}, expected a "
                         f"matrix (samples x columns) to take column {col} from")
    if col > a.shape[1]:
        raise ValueError(f"{source}: channel {ch!r}: column {col} is out of range; variable {var!r} has "
                         f"{a.shape[1]} columns (column numbers are 1-based)")
    return np.asarray(a[:, col - 1], dtype=np.float64)


def _shape(a: np.ndarray) -> str:
    return "x".join(str(k) for k in a.shape) if a.ndim else "scalar"


def _kind(a: np.ndarray) -> str:
    if a.dtype.kind == "c":
        return "complex numbers"
    if a.dtype.kind in "US":
        return "text"
    if a.dtype.names:
        return "a struct"
    return "a cell array or objects" if a.dtype.kind == "O" else f"{a.dtype} values"


def _read_variables(path, source: str) -> dict[str, np.ndarray]:
    """The file's variables by name (MATLAB's own ``__header__`` entries left out)."""
    head = read_head(path, source, 1024)
    if not head:
        raise ValueError(f"{source}: is empty, not a MATLAB .mat file")
    if head[512:520] == _HDF5_SIGNATURE or head[:8] == _HDF5_SIGNATURE:
        return _read_hdf5(path, source)
    from scipy.io import loadmat

    try:
        data = loadmat(os.fspath(path), squeeze_me=False, mat_dtype=False)
    except NotImplementedError:  # a v7.3 header without the HDF5 signature where we look
        return _read_hdf5(path, source)
    except Exception as err:  # SciPy raises several kinds for a file that is not a .mat
        raise ValueError(f"{source}: not a readable MATLAB .mat file ({type(err).__name__}: {err})") from None
    return {k: np.asarray(v) for k, v in data.items() if not k.startswith("__")}


def _read_hdf5(path, source: str) -> dict[str, np.ndarray]:
    """The datasets of a v7.3 (HDF5) .mat file, transposed to MATLAB's row x column order."""
    try:
        import h5py
    except ImportError:
        raise ImportError(f"{source} is a MATLAB v7.3 (HDF5) .mat file: reading it needs h5py, which is not "
                          "installed; install it with pip install 'ped_jax[mat]' (or pip install h5py), or "
                          "save the file in MATLAB with save(..., '-v7')") from None
    out = {}
    try:
        with h5py.File(os.fspath(path), "r") as f:
            for key, item in f.items():
                if key.startswith("#") or not isinstance(item, h5py.Dataset):
                    continue  # MATLAB's #refs# group, structs (groups)
                a = np.asarray(item[()])
                cls = item.attrs.get("MATLAB_class", b"double")
                cls = cls.decode() if isinstance(cls, bytes) else str(cls)
                out[key] = np.array(["".join(map(chr, a.ravel()))]) if cls == "char" else a.T
    except OSError as err:
        raise ValueError(f"{source}: not a readable MATLAB v7.3 (HDF5) file ({err})") from None
    return out
