"""The files of a campaign: the folder's fingerprint, the per-maneuver results, the progress bar, the tables."""

from __future__ import annotations

import csv
import datetime
import hashlib
import io
import json
import math
import re
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TextIO

from .._cli._config import ConfigError
from .._data import _io
from .._status import Status

MANIFEST = "campaign.json"  # the configuration's fingerprint: a resumed run must match it
RESULTS = "results"  # one EstimationResult JSON per maneuver
TABLE_CSV, TABLE_MD = "campaign.csv", "campaign.md"
FORMAT = "ped_jax.campaign/1"
SECTION_NAMES = ("model", "parameters", "estimation", "data")  # the TOML sections fingerprinted
FAILED = ("diverged", "error")  # no estimates: marked apart in the table and the plots
ERROR = "error"  # the record could not be loaded or estimated (no EstimationResult)
_CONVERGED = Status.CONVERGED.message  # left out of the Markdown table: it would be on most rows


class StaleCampaignError(ConfigError):
    """The output folder holds a campaign made with a different configuration."""


# -- fingerprint and folder -------------------------------------------------------------------
def fingerprint(sections: Mapping) -> str:
    """sha256 of the canonical JSON of what determines the estimates."""
    text = json.dumps(sections, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def result_path(out_dir: Path, name: str) -> Path:
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "record"
    return out_dir / RESULTS / f"{safe}.json"


# -- what each result was estimated from --------------------------------------------------------
RECORD_HASH = ".sha256"  # results/<record>.sha256 beside results/<record>.json: "<sha256>  <file>"


def record_hash(path: Path) -> str | None:
    """sha256 of a record file's bytes; None if it cannot be read."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError:
        return None
    return h.hexdigest()


def hash_path(out_dir: Path, name: str) -> Path:
    return result_path(out_dir, name).with_suffix(RECORD_HASH)


def write_record_hash(out_dir: Path, name: str, digest: str, file: Path) -> None:
    """After the result: a result without its record's hash beside it is estimated again."""
    _io.write_atomic(hash_path(out_dir, name), f"{digest}  {file}\n")


def read_record_hash(out_dir: Path, name: str) -> str | None:
    """The hash of the record a result was estimated from; None if there is none (an older
    ped_jax's result, or a write interrupted between the result and its hash)."""
    try:
        text = hash_path(out_dir, name).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    digest = text.split(maxsplit=1)[0] if text.strip() else ""
    return digest if re.fullmatch(r"[0-9a-f]{64}", digest) else None


def check_folder(out_dir: Path, key: str, fp: str, sections: Mapping, force: bool) -> None:
    """Refuse a folder made by another configuration; with ``force``, discard its results."""
    manifest = out_dir / MANIFEST
    if not manifest.exists():
        if (out_dir / RESULTS).is_dir() and any((out_dir / RESULTS).glob("*.json")) and not force:
            raise StaleCampaignError(
                f"{key}: folder {str(out_dir)!r} holds results/ but no {MANIFEST}: its configuration is "
                "unknown; pass --force (force=True) to discard those results, or choose another folder")
        _discard(out_dir, force)
        return
    try:
        earlier = json.loads(manifest.read_text(encoding="utf-8"))
        old_fp, old_sections = earlier["fingerprint"], earlier.get("sections", {})
    except (OSError, ValueError, KeyError, TypeError) as err:
        old_fp, old_sections, why = None, {}, f"its {MANIFEST} cannot be read ({type(err).__name__})"
    else:
        now = json.loads(json.dumps(sections, default=str))  # as the manifest holds them
        changed = [f"[{s}]" if s in SECTION_NAMES else f"the {s}" for s in now if old_sections.get(s) != now[s]]
        why = f"{', '.join(changed) or 'the fingerprint'} differ{'s' if len(changed) < 2 else ''}"
    if old_fp == fp:
        return
    if not force:
        raise StaleCampaignError(
            f"{key}: folder {str(out_dir)!r} holds a campaign made with a different configuration ({why}); "
            "its results would be stale: pass --force (force=True) to discard them, or choose another folder")
    _discard(out_dir, True)


def _discard(out_dir: Path, force: bool) -> None:
    if not force:
        return
    for pattern in ("*.json", "*" + RECORD_HASH):
        for p in (out_dir / RESULTS).glob(pattern):
            p.unlink()
    (out_dir / MANIFEST).unlink(missing_ok=True)


def write_manifest(out_dir: Path, fp: str, sections: Mapping, version: str) -> None:
    doc = {"format": FORMAT, "fingerprint": fp, "sections": sections, "ped_jax": version,
           "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")}
    (out_dir / RESULTS).mkdir(parents=True, exist_ok=True)
    _io.write_atomic(out_dir / MANIFEST, json.dumps(doc, indent=1, default=str) + "\n")


# -- progress ---------------------------------------------------------------------------------
def _clock(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class Progress:
    """A text progress bar with an ETA: redrawn in place on a terminal, a line per 10 % elsewhere."""

    WIDTH = 30

    def __init__(self, total: int, stream: TextIO | None):
        self.total, self.stream, self.done = total, stream, 0
        self.t0 = time.monotonic()
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self._shown = -1

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(frac * self.WIDTH) + "-" * (self.WIDTH - int(frac * self.WIDTH))
        elapsed = time.monotonic() - self.t0
        eta = _clock(elapsed / self.done * (self.total - self.done)) if self.done else "--"
        return (f"campaign [{bar}] {self.done}/{self.total} {100 * frac:3.0f} %  "
                f"elapsed {_clock(elapsed)}  ETA {eta}")

    def step(self, n: int = 1) -> None:
        self.done += n
        if self.stream is None:
            return
        tenth = int(10 * self.done / max(self.total, 1))
        if self.tty:
            self.stream.write("\r" + self.line())
        elif tenth != self._shown:
            self.stream.write(self.line() + "\n")
        self._shown = tenth
        self.stream.flush()

    def close(self) -> None:
        if self.stream is not None and self.tty and self._shown >= 0:
            self.stream.write("\n")
            self.stream.flush()


def say(stream: TextIO | None, text: str) -> None:
    if stream is not None:
        print(text, file=stream, flush=True)


# -- tables -------------------------------------------------------------------------------------
def _num(v) -> str:
    return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else repr(float(v))


def _cell(v, fmt: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return format(v, fmt) if isinstance(v, (int, float)) else str(v).replace("|", "\\|")


def _estimate_columns(row, params: Sequence[str]) -> list[tuple[float | None, float | None, float | None]]:
    r = row.result
    if r is None or row.status == "diverged":  # every stage diverged: the "estimates" are the start values
        return [(None, None, None)] * len(params)
    return [(r.params.get(p), r.std.get(p), r.std_corrected.get(p)) if p in r.free else (None,) * 3
            for p in params]


def _condition_header(name: str, units: Mapping[str, str]) -> str:
    return f"{name} [{units[name]}]" if units.get(name) else name


def write_tables(out_dir: Path, rows: Sequence, params: Sequence[str], conditions: Sequence[str],
                 units: Mapping[str, str]) -> list[Path]:
    """campaign.csv (full precision, classical and corrected CR std) and campaign.md, atomically."""
    heads = [_condition_header(c, units) for c in conditions]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["name", "file", *heads, "status", "iterations", "coupling",
                *[f"{p}{s}" for p in params for s in ("", "_std", "_std_corrected")], "message"])
    for row in rows:
        r = row.result
        est = [_num(v) for trio in _estimate_columns(row, params) for v in trio]
        w.writerow([row.name, str(row.file), *[_text(row.conditions.get(c)) for c in conditions],
                    row.status, "" if r is None else r.iterations, "" if r is None else r.coupling,
                    *est, row.message])
    lines = ["| record | " + " | ".join([*heads, "status"] + [f"{p} | CR std {p}" for p in params])
             + " | message |"]
    lines.append("|" + "---|" * (2 + len(heads) + 2 * len(params) + 1))
    for row in rows:
        est = [f"{_cell(v, '.6g')} | {_cell(s, '.3g')}" for v, s, _ in _estimate_columns(row, params)]
        cells = [_cell(row.name, ""), *[_cell(row.conditions.get(c), "g") for c in conditions],
                 row.status, *est, "" if row.message == _CONVERGED else _cell(row.message, "")]
        lines.append("| " + " | ".join(cells) + " |")
    note = ("\nCR std: classical Cramér-Rao standard deviations; campaign.csv has the corrected ones "
            "(coloured residuals) too. Failed maneuvers (diverged, error) have no estimates.\n")
    paths = [out_dir / TABLE_CSV, out_dir / TABLE_MD]
    _io.write_atomic(paths[0], buf.getvalue())
    _io.write_atomic(paths[1], "\n".join(lines) + "\n" + note)
    return paths


def _text(v) -> str:
    if v is None:
        return ""
    return _num(v) if isinstance(v, float) else str(v)


def default_stream(progress) -> TextIO | None:
    """``progress``: True (stderr), False/None (silent) or a text stream."""
    if progress is True:
        return sys.stderr
    if progress is False or progress is None:
        return None
    if not callable(getattr(progress, "write", None)):
        raise TypeError(f"progress: expected True, False or a text stream, got {type(progress).__name__}")
    return progress
