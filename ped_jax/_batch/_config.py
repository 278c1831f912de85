"""A campaign's configuration, checked: the model, the shared channel map, the records and their conditions.

See :mod:`ped_jax._batch._campaign` for the file's layout.  Every problem raises a
:class:`ped_jax._cli._config.ConfigError` (a ``ValueError``) naming the key.
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import inspect
import math
import os
from collections.abc import Mapping
from pathlib import Path

from .._cli import _config as cli_config
from .._cli._config import ConfigError
from .._cli._estimation import output_error_options
from .._data._io import _split_unit
from .._model._model import Model
from . import _records as cio
from ._estimate_batch import estimate_batch

SECTIONS = {"model", "parameters", "estimation", "data", "campaign"}
_CAMPAIGN_KEYS = {
    "records": (str, list), "table": str, "batch_size": int, "dir": str, "plots": bool,
    "plot_against": list, "error_bars": (int, float), "std": str, "pdf": bool,
}
STD_KINDS = ("classical", "corrected")
RECORD = "record"  # plot against the record's position when there are no conditions


@dataclasses.dataclass(frozen=True)
class Record:
    """A record of the campaign: its name (results/<name>.json), data file and flight conditions."""

    name: str
    file: Path
    conditions: dict
    line: int | None = None
    """Its line in the conditions table (None: found by ``records``)."""
    named: bool = False
    """Named in the table's name column (else after its file)."""


@dataclasses.dataclass(frozen=True)
class Plan:
    """A checked campaign configuration."""

    model: Model
    data: dict
    base: Path
    opts: dict
    records: tuple[Record, ...]
    conditions: tuple[str, ...]
    units: dict
    campaign: dict
    sections: dict
    fingerprint: str
    default_dir: str

    @property
    def batch_size(self) -> int | None:
        return self.campaign.get("batch_size")


# -- configuration ----------------------------------------------------------------------------------
def plan(cfg: Mapping, base: Path, default_dir: str) -> Plan:
    """The checked configuration ``cfg``; relative paths start from ``base``.  Nothing is loaded but the table."""
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"config: expected a table of sections, got {type(cfg).__name__}")
    cli_config._unknown("config", cfg, SECTIONS)
    if "campaign" not in cfg:
        raise ConfigError("campaign: missing section [campaign] with records = 'glob' or table = 'file.csv'")
    camp = dict(cli_config._check_type("campaign", cfg["campaign"], dict))
    _check_campaign(camp)
    model = cli_config._model(cfg, base)
    model = cli_config._with_parameters(model, cli_config._check_type("parameters", cfg.get("parameters", {}), dict))
    data = _data_table(cfg)
    opts = _options(cfg)
    records, conditions, units = _records(camp, base)
    _check_plot_against(camp, records, conditions)
    kind, key = model.structure_key[-1]  # the user's key, or the fingerprint of the model's equations
    built = {"states": model.states, "inputs": model.inputs, "outputs": model.outputs,
             "parameters": {n: [p.value, p.free, *p.bounds] for n, p in model.parameters.items()},
             "equations": None if getattr(key, "pins", ()) else f"{kind} {key}"}  # pins: an id, not stable
    sections = {k: cfg.get(k, {}) for k in ("model", "parameters", "estimation", "data")}
    sections["model as built"] = built
    return Plan(model, data, base, opts, records, conditions, units, dict(camp), sections,
                 cio.fingerprint(sections), default_dir)


def _check_campaign(camp: dict) -> None:
    cli_config._unknown("campaign", camp, _CAMPAIGN_KEYS)
    for k, types in _CAMPAIGN_KEYS.items():
        if k in camp:
            cli_config._check_type(f"campaign.{k}", camp[k], types)
    if ("records" in camp) == ("table" in camp):
        raise ConfigError("campaign.records: give either records = 'glob' or table = 'file.csv' (not both)"
                          if "records" in camp else
                          "campaign.records: missing; give records = 'glob' or table = 'file.csv'")
    if camp.get("batch_size", 1) < 1:
        raise ConfigError(f"campaign.batch_size: must be >= 1, got {camp['batch_size']}")
    eb = camp.get("error_bars", 2)
    if not (math.isfinite(eb) and eb > 0):
        raise ConfigError(f"campaign.error_bars: must be a number > 0 (CR std), got {eb!r}")
    if camp.get("std", "classical") not in STD_KINDS:
        raise ConfigError(f"campaign.std: {camp['std']!r} is not one of {list(STD_KINDS)}")


def _data_table(cfg: Mapping) -> dict:
    if "data" not in cfg:
        raise ConfigError("data: missing section [data] with the channels every record holds (inputs, outputs)")
    data = cli_config._check_type("data", cfg["data"], dict)
    for k in ("file", "name"):
        if k in data:
            raise ConfigError(f"data.{k}: a campaign takes its files and names from [campaign] records or table")
    cli_config._unknown("data", data, set(cli_config._DATA_KEYS) - {"file", "name"})
    for k, types in cli_config._DATA_KEYS.items():
        if k in data:
            cli_config._check_type(f"data.{k}", data[k], types)
    for k in ("inputs", "outputs"):
        if k not in data:
            raise ConfigError(f"data.{k}: missing")
    loader = data.get("loader")
    if loader is not None and loader not in cli_config.LOADERS:
        raise ConfigError(f"data.loader: {loader!r} is not one of {list(cli_config.LOADERS)}")
    for k, allowed in cli_config._LOADER_ONLY.items():
        if k in data and loader is not None and loader not in allowed:
            raise ConfigError(f"data.{k}: only for the {' / '.join(allowed)} loader, not {loader!r}")
    return dict(data)


def _options(cfg: Mapping) -> dict:
    opts = output_error_options(cfg)
    if opts.pop("R_per_maneuver", False):
        raise ConfigError("estimation.R_per_maneuver: a campaign estimates each maneuver on its own, "
                          "with its own R already; remove the key")
    allowed = set(inspect.signature(estimate_batch).parameters) - {"batch_size", "on_result"}
    for k in opts:
        if k not in allowed:
            raise ConfigError(f"estimation.{k}: not available for a campaign (estimate_batch)")
    return opts


def _records(camp: dict, base: Path) -> tuple[tuple[Record, ...], tuple[str, ...], dict]:
    if "records" in camp:
        patterns = camp["records"] if isinstance(camp["records"], list) else [camp["records"]]
        files: dict[Path, None] = {}
        for k, pat in enumerate(patterns):
            key = "campaign.records" + (f"[{k}]" if isinstance(camp["records"], list) else "")
            cli_config._check_type(key, pat, str)
            found = sorted(glob.glob(str(cli_config._path(key, pat, base)), recursive=True))
            if not found:
                raise ConfigError(f"{key}: no file matches {pat!r} (relative to {str(base)!r})")
            files.update((Path(f), None) for f in found if Path(f).is_file())
        records, conditions, units = tuple(Record(p.stem, p, {}) for p in files), (), {}
    else:
        table = cli_config._path("campaign.table", camp["table"], base)
        records, conditions, units = _read_table("campaign.table", table)
        base = table.parent  # the files as the table gives them
    _check_result_files(records, "records" in camp, base)
    return records, conditions, units


def _join(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _shown(path: Path, base: Path) -> str:
    try:
        return str(path.relative_to(base))
    except ValueError:
        return str(path)


_KEPT = ("a result file's name keeps only the letters, digits, '.', '_' and '-' of the record's name")
_AFTER_FILE = "a record is named after its file, without folder and suffix"


def _check_result_files(records, globbed: bool, base: Path) -> None:
    """Records whose results would share a file (results/<name>.json, the name reduced to what a
    file name keeps) are refused, naming their files (relative to ``base``) and how to tell them apart."""
    groups: dict[str, list[Record]] = {}
    for r in records:
        groups.setdefault(cio.result_path(Path("."), r.name).name, []).append(r)
    for result_file, rs in groups.items():
        if len(rs) < 2:
            continue
        target = f"{cio.RESULTS}/{result_file}"
        if globbed:
            raise ConfigError(
                f"campaign.records: files {_join([repr(_shown(r.file, base)) for r in rs])} give records named "
                f"{_join([repr(r.name) for r in rs])}, which would write the same result file {target} "
                f"({_AFTER_FILE}, and {_KEPT}): rename the files so that their names differ in those characters, "
                "or list them in a table (campaign.table = 'file.csv') with a name column and give each its "
                "own name there")
        listing = _join([f"{r.name!r} ({_shown(r.file, base)}, line {r.line})" for r in rs])
        unnamed = "" if all(r.named for r in rs) else "; without a name cell, a record is named after its file"
        column = "the table's name column" if any(r.named for r in rs) else "a name column of the table"
        raise ConfigError(f"campaign.table: records {listing} would write the same result file {target} "
                          f"({_KEPT}{unnamed}): give each a name in {column} that differs from the others "
                          "in those characters")


def _read_table(key: str, path: Path) -> tuple[tuple[Record, ...], tuple[str, ...], dict]:
    """The records of a conditions table: column file, optional name, the rest flight conditions."""
    text = cli_config.read_text(key, path)
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) < 2:
        raise ConfigError(f"{key}: {str(path)!r} needs a header row and at least one record")
    rows = list(csv.reader([ln for _, ln in lines]))
    names, units = [], {}
    for cell in rows[0]:
        name, unit = _split_unit(cell)
        names.append(name)
        if unit:
            units[name] = unit
    if "file" not in names:
        raise ConfigError(f"{key}: {str(path)!r} has no column 'file' (header: {names})")
    if len(set(names)) != len(names):
        raise ConfigError(f"{key}: {str(path)!r} repeats a column name (header: {names})")
    conditions = tuple(n for n in names if n not in ("file", "name"))
    records = []
    for (line, _), cells in zip(lines[1:], rows[1:]):
        if len(cells) != len(names):
            raise ConfigError(f"{key}: {str(path)!r} line {line}: {len(cells)} cells, the header has {len(names)}")
        row = dict(zip(names, (c.strip() for c in cells)))
        if not row["file"]:
            raise ConfigError(f"{key}: {str(path)!r} line {line}: no file")
        file = cli_config._path(f"{key} line {line}", row["file"], path.parent)
        name = row.get("name") or Path(row["file"]).stem
        records.append(Record(name, file, {c: _value(row[c]) for c in conditions}, line, bool(row.get("name"))))
    return tuple(records), conditions, {c: u for c, u in units.items() if c in conditions}


def _value(text: str) -> float | str | None:
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        return text


def _check_plot_against(camp: dict, records, conditions) -> None:
    numeric = [c for c in conditions if all(not isinstance(r.conditions[c], str) for r in records)]
    against = camp.get("plot_against", numeric or [RECORD])
    for k, x in enumerate(against):
        key = f"campaign.plot_against[{k}]"
        cli_config._check_type(key, x, str)
        if x == RECORD:
            continue
        if x not in conditions:
            raise ConfigError(f"{key}: {x!r} is not a condition column; they are {list(conditions)} "
                              f"(or {RECORD!r}: the record's position)")
        if x not in numeric:
            bad = next(r for r in records if isinstance(r.conditions[x], str))
            raise ConfigError(f"{key}: condition {x!r} is not numeric ({bad.conditions[x]!r} for {bad.name!r})")
    camp["plot_against"] = list(against)


def load(config, base) -> Plan:
    """:func:`plan` of a TOML file's path (paths relative to the file) or of a mapping (relative to ``base``)."""
    if isinstance(config, Mapping):
        return plan(config, Path(base or os.getcwd()).resolve(), "campaign_results")
    if not isinstance(config, (str, os.PathLike)):
        raise TypeError(f"config: expected a path or a mapping of sections, got {type(config).__name__}")
    path = Path(config)
    return plan(cli_config.load_config(path), path.resolve().parent, f"{path.stem}_campaign")
