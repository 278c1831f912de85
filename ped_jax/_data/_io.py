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

The loaders live by format, each in its module: ``_arrays`` (:func:`from_arrays`,
:func:`from_dataframe`), ``_text`` (CSV and ASCII), ``_npz`` and ``_mat``; ``_channels``
checks what any of them loaded and makes the :class:`~ped_jax.Maneuver`, ``_files`` reads
a file's first bytes and writes files atomically.  This module gives their names in one
place, for ``ped_jax/__init__`` and the other families.
"""

from ._arrays import from_arrays, from_dataframe
from ._files import read_head, write_atomic  # noqa: F401  (results, batches and the CLI write with it)
from ._npz import load_npz, save_npz
from ._text import _split_unit, load_ascii, load_csv, save_csv  # noqa: F401  (campaigns read header units)

__all__ = ["from_arrays", "from_dataframe", "load_ascii", "load_csv", "load_npz", "save_csv", "save_npz"]
