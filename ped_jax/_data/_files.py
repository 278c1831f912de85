"""Files under the loaders and writers: a data file's name in messages, its first bytes, atomic writes."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def _source(path) -> str:
    return f"file {os.fspath(path)!r}"


def _missing(err: OSError, source: str) -> Exception | None:
    """The error to raise for a data file that is not there or is a folder (None: another)."""
    if isinstance(err, FileNotFoundError):
        return FileNotFoundError(f"{source}: not found")
    if isinstance(err, IsADirectoryError):
        return ValueError(f"{source}: is a directory, not a data file")
    return None


def read_head(path, source: str, size: int) -> bytes:
    """The first ``size`` bytes of a data file, to tell what it is; a missing, folder or unreadable
    file is an error naming it."""
    try:
        with open(os.fspath(path), "rb") as f:
            return f.read(size)
    except OSError as err:
        raise _missing(err, source) or ValueError(f"{source}: cannot be read ({err.strerror or err})") from None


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
