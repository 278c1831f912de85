"""A configuration file's parts: the checks of its keys, the model and the data it names.

The shared ground of ``ped_jax estimate CONFIG.toml`` (:mod:`ped_jax._cli._cli`) and of
campaigns (:mod:`ped_jax._batch`): :class:`ConfigError` (the message starts with the
offending key), the type and unknown-key checks, ``${VAR}`` expansion, paths relative
to the file, the ``[model]`` function (loaded fresh from its source every time) with
its ``[parameters]``, one ``[[data]]`` table as a :class:`Maneuver`, and the exit codes.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import inspect
import logging
import math
import os
import re
import sys
import tomllib
from collections.abc import Mapping
from pathlib import Path

from .._data import _io
from .._data._maneuver import Maneuver
from .._model._model import Model, Parameter

logger = logging.getLogger("ped_jax")

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_CONFIG, EXIT_OUTPUT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
RESULT_FILES = ("result.json", "summary.txt")  # an earlier run's: refused unless --force
SECTIONS = {"model", "data", "parameters", "estimation", "output"}
LOADERS = ("csv", "ascii", "npz")
_DATA_KEYS = {
    "file": str, "loader": str, "time": (str, int), "inputs": list, "outputs": list,
    "columns": dict, "units": dict, "t_start": (int, float), "t_end": (int, float),
    "name": str, "initial_state": dict, "scale": dict, "delimiter": str, "skip_rows": int,
    "time_tolerance": (int, float), "comment": str,
}
_LOADER_ONLY = {"delimiter": ("csv",), "skip_rows": ("ascii",), "comment": ("csv", "ascii")}
_OUTPUT_KEYS = {"dir": str, "plots": bool, "compare_start": bool, "reference": dict,
                "degrees": (bool, list), "formats": list}
PLOT_FORMATS = ("png", "pdf", "svg")
_ENV = re.compile(r"\$\{(?P<name>[A-Za-z_][A-Za-z0-9_]*)(?::-(?P<default>[^}]*))?\}")


class ConfigError(ValueError):
    """A configuration problem; the message starts with the offending key."""


def _type_name(types) -> str:
    types = types if isinstance(types, tuple) else (types,)
    names = {bool: "true/false", str: "a string", int: "an integer", float: "a number",
             list: "an array", dict: "a table"}
    return " or ".join(dict.fromkeys(names.get(t, t.__name__) for t in types))


def _check_type(key: str, value, types):
    types_t = types if isinstance(types, tuple) else (types,)
    if isinstance(value, bool) and bool not in types_t:
        raise ConfigError(f"{key}: expected {_type_name(types)}, got {value!r}")
    if not isinstance(value, types_t):
        raise ConfigError(f"{key}: expected {_type_name(types)}, got {value!r}")
    return value


def _unknown(key: str, table: Mapping, allowed) -> None:
    extra = [k for k in table if k not in allowed]
    if extra:
        raise ConfigError(f"{key}.{extra[0]}: unknown key; allowed keys are {sorted(allowed)}")


def _expand(key: str, text: str) -> str:
    def sub(m):
        val = os.environ.get(m.group("name"))
        if val:
            return val
        if m.group("default") is not None:
            return m.group("default")
        raise ConfigError(f"{key}: environment variable {m.group('name')} is not set "
                          f"(in {text!r}; ${{NAME:-default}} gives a default)")

    return os.path.expanduser(_ENV.sub(sub, text))


def _path(key: str, text: str, base: Path) -> Path:
    p = Path(_expand(key, text))
    return p if p.is_absolute() else base / p


class _FreshSource(importlib.machinery.SourceFileLoader):
    """A model file's loader that compiles its source every time, never its cached bytecode:
    that is valid by the file's modification time (1 s resolution) and size, so a file edited
    within the second to the same size (a coefficient 1.0 -> 0.9) ran its old code."""

    def get_code(self, fullname):
        return self.source_to_code(self.get_data(self.path), self.path)


def _load_function(key: str, spec: str, base: Path):
    if ":" not in spec:
        raise ConfigError(f"{key}: expected 'module:function' or 'file.py:function', got {spec!r}")
    mod_name, _, fn_name = spec.rpartition(":")
    mod_name, fn_name = mod_name.strip(), fn_name.strip()
    if not mod_name or not fn_name:
        raise ConfigError(f"{key}: expected 'module:function' or 'file.py:function', got {spec!r}")
    candidate = _path(key, mod_name, base)
    is_file = mod_name.endswith(".py") or "/" in mod_name or os.sep in mod_name
    if not is_file and not candidate.with_suffix(".py").exists():
        try:
            module = importlib.import_module(mod_name)
        except ImportError as err:
            raise ConfigError(f"{key}: cannot import module {mod_name!r}: {err}") from None
    else:
        path = candidate if candidate.suffix == ".py" else candidate.with_suffix(".py")
        if not path.is_file():
            raise ConfigError(f"{key}: model file {str(path)!r} not found")
        name = f"ped_jax_config_model_{abs(hash(str(path.resolve())))}"
        spec_ = importlib.util.spec_from_file_location(name, path, loader=_FreshSource(name, str(path)))
        module = importlib.util.module_from_spec(spec_)
        sys.modules[name] = module
        try:
            spec_.loader.exec_module(module)
        except Exception as err:  # noqa: BLE001  (user code: report, do not crash)
            sys.modules.pop(name, None)
            raise ConfigError(f"{key}: importing {str(path)!r} failed: {type(err).__name__}: {err}") from None
    fn = getattr(module, fn_name, None)
    if not callable(fn):
        raise ConfigError(f"{key}: module {mod_name!r} has no function {fn_name!r}")
    return fn


def _model(cfg: Mapping, base: Path) -> Model:
    table = _check_type("model", cfg.get("model"), dict) if "model" in cfg else None
    if table is None:
        raise ConfigError("model: missing section [model] with function = 'module:function'")
    _unknown("model", table, {"function", "options"})
    if "function" not in table:
        raise ConfigError("model.function: missing; expected 'module:function' returning a ped_jax.Model")
    spec = _check_type("model.function", table["function"], str)
    options = _check_type("model.options", table.get("options", {}), dict)
    fn = _load_function("model.function", spec, base)
    try:
        inspect.signature(fn).bind(**options)
    except TypeError as err:
        raise ConfigError(f"model.options: {spec} does not accept these options: {err}") from None
    except ValueError:
        pass  # no signature to check (a builtin): the call tells
    try:
        model = fn(**options)
    except Exception as err:  # noqa: BLE001  (user code: report, do not crash)
        raise ConfigError(f"model.function: {spec} failed: {_one_line(err)}") from None
    if not isinstance(model, Model):
        raise ConfigError(f"model.function: {spec} returned {type(model).__name__}, not a ped_jax.Model")
    return model


def _with_parameters(model: Model, table: Mapping) -> Model:
    """A copy of ``model`` with start values, free/fixed flags and bounds from ``table``."""
    params = dict(model.parameters)
    for name, spec in table.items():
        key = f"parameters.{name}"
        if name not in params:
            hint = (f" (the start value of the process noise F_{name[2:]} goes in estimation.process_noise = "
                    f"{{ {name[2:]} = ... }})" if name.startswith("F_") and name[2:] in model.states else "")
            raise ConfigError(f"{key}: not a parameter of model {model.name!r}; parameters are {list(params)}{hint}")
        old = params[name]
        value, free, bounds = old.value, old.free, old.bounds
        if isinstance(spec, dict):
            _unknown(key, spec, {"start", "fixed", "bounds"})
            if "start" in spec:
                value = float(_check_type(f"{key}.start", spec["start"], (int, float)))
            if "fixed" in spec:
                free = not _check_type(f"{key}.fixed", spec["fixed"], bool)
            if "bounds" in spec:
                b = _check_type(f"{key}.bounds", spec["bounds"], list)
                if len(b) != 2:
                    raise ConfigError(f"{key}.bounds: expected [lower, upper], got {b!r}")
                lo, hi = (_bound(f"{key}.bounds", v, d) for v, d in zip(b, (-math.inf, math.inf)))
                bounds = (lo, hi)
        else:
            value = float(_check_type(key, spec, (int, float)))
        try:
            params[name] = Parameter(value, free, bounds)
        except ValueError as err:
            raise ConfigError(f"{key}: {err}") from None
    return model.with_parameters(params)


def _bound(key: str, v, default: float) -> float:
    if isinstance(v, str) and v.strip().lower() in ("inf", "+inf", "-inf", "none", ""):
        return default
    return float(_check_type(key, v, (int, float)))


def _data_tables(cfg: Mapping) -> list[tuple[str, dict]]:
    if "data" not in cfg:
        raise ConfigError("data: missing section [data] (or [[data]] per maneuver) naming the file and channels")
    data = cfg["data"]
    if isinstance(data, dict):
        return [("data", data)]
    if isinstance(data, list) and data and all(isinstance(d, dict) for d in data):
        return [(f"data[{k}]", d) for k, d in enumerate(data)]
    raise ConfigError("data: expected a table [data] or an array of tables [[data]]")


def _maneuver(key: str, table: dict, base: Path) -> Maneuver:
    _unknown(key, table, _DATA_KEYS)
    for k, types in _DATA_KEYS.items():
        if k in table:
            _check_type(f"{key}.{k}", table[k], types)
    for k in ("file", "inputs", "outputs"):
        if k not in table:
            raise ConfigError(f"{key}.{k}: missing")
    path = _path(f"{key}.file", table["file"], base)
    loader = table.get("loader")
    if loader is None:
        loader = {".csv": "csv", ".npz": "npz"}.get(path.suffix.lower(), "ascii")
    if loader not in LOADERS:
        raise ConfigError(f"{key}.loader: {loader!r} is not one of {list(LOADERS)}")
    for k, allowed in _LOADER_ONLY.items():
        if k in table and loader not in allowed:
            raise ConfigError(f"{key}.{k}: only for the {' / '.join(allowed)} loader, not {loader!r}")
    if not path.is_file():
        raise ConfigError(f"{key}.file: {str(path)!r} not found")
    for k in ("inputs", "outputs"):
        if not all(isinstance(c, str) for c in table[k]):
            raise ConfigError(f"{key}.{k}: expected an array of channel names, got {table[k]!r}")
    common = {k: table[k] for k in ("units", "t_start", "t_end", "name", "initial_state", "scale",
                                    "time_tolerance") if k in table}
    try:
        if loader == "csv":
            m = _io.load_csv(path, table["inputs"], table["outputs"], time=table.get("time", "t"),
                             columns=table.get("columns"),
                             **{k: table[k] for k in ("delimiter", "comment") if k in table}, **common)
        elif loader == "ascii":
            if "columns" not in table:
                raise ConfigError(f"{key}.columns: missing; the ascii loader needs channel -> 1-based column")
            m = _io.load_ascii(path, table["columns"], table["inputs"], table["outputs"],
                               time=table.get("time", "t"),
                               **{k: table[k] for k in ("skip_rows", "comment") if k in table}, **common)
        else:
            m = _io.load_npz(path, table["inputs"], table["outputs"], time=table.get("time", "time"),
                             columns=table.get("columns"), **common)
    except ConfigError:
        raise
    except (ValueError, TypeError, FileNotFoundError) as err:
        raise ConfigError(f"{key}: {err}") from None
    return m


def read_text(key: str, path: Path) -> str:
    """A UTF-8 text file named by config key ``key``; a ConfigError naming it if unreadable."""
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{key}: file {str(path)!r} not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{key}: cannot read {str(path)!r}: {err}") from None


def load_config(path: str | os.PathLike) -> dict:
    """The parsed TOML (its keys are checked by :func:`prepare_config`)."""
    path = Path(path)
    text = read_text("config", path)
    try:
        cfg = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config: {str(path)!r} is not valid TOML: {err}") from None
    return cfg


def _one_line(err: BaseException) -> str:
    """The first line of an error's message; an error not ours with its type."""
    lines = str(err).strip().splitlines()
    text = lines[0] if lines else ""
    if isinstance(err, ConfigError):
        return text
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _check_output_dir(key: str, outdir: Path, force: bool = False) -> None:
    """Refuse, before estimating, an output folder that cannot be written or holds an earlier result."""
    where = str(outdir)
    if outdir.exists():
        if not outdir.is_dir():
            raise ConfigError(f"{key}: {where!r} is a file, not a folder")
        if not os.access(outdir, os.W_OK | os.X_OK):
            raise ConfigError(f"{key}: folder {where!r} is not writable")
        earlier = [n for n in RESULT_FILES if (outdir / n).exists()]
        if earlier and not force:
            raise ConfigError(f"{key}: folder {where!r} already holds {earlier[0]} of an earlier run; "
                              "pass --force to overwrite it, or choose another folder")
        return
    parent = outdir.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(f"{key}: cannot create folder {where!r}: {str(parent)!r} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{key}: cannot create folder {where!r}: {str(parent)!r} is not writable")
