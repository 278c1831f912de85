"""The loaders' and writers' names in one module (they are in ``_text`` for now)."""

from ._text import (  # noqa: F401
    _build,
    _check_names,
    _sample_row,
    _source,
    _split_unit,
    _units,
    from_arrays,
    from_dataframe,
    load_ascii,
    load_csv,
    load_npz,
    read_head,
    save_csv,
    save_npz,
    write_atomic,
)

__all__ = ["from_arrays", "from_dataframe", "load_ascii", "load_csv", "load_npz", "save_csv", "save_npz"]
