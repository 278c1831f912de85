"""``python -m ped_jax estimate CONFIG.toml``: an estimation described by a TOML file.

The configuration (all sections but ``[model]`` and ``[data]`` optional)::

    [model]
    function = "ped_jax.models.hfb320:model"  # "module:function", or "file.py:function"
    options = {}                              # keyword arguments for the function

    [[data]]                     # one [[data]] table per maneuver ([data] for one)
    file = "${PED_JAX_HFB320}"   # ${VAR} and ${VAR:-default} are expanded
    loader = "ascii"             # "csv", "ascii" or "npz" (default: from the extension)
    time = "t"
    inputs = ["delta_e", "F_e"]
    outputs = ["V", "alpha", "theta", "q", "qdot", "a_x", "a_z"]
    columns = { t = 1, delta_e = 2 }   # channel -> 1-based column number or header name
    units = { t = "s", alpha = "rad" }
    t_start = 0.0                # optional time slice [s]
    t_end = 60.0
    name = "hfb320_1_10"
    initial_state = { V = 106.023 }     # optional known initial states
    scale = { alpha = 0.0174533 }       # optional factors applied on loading
    # csv: delimiter = ",";  ascii: skip_rows = 0;  all: time_tolerance = 1e-3

    [parameters]                 # start values, free/fixed, bounds (default: the model's)
    CD0 = 0.1                                   # a start value
    Cmq = { start = -25.0, bounds = [-100.0, 0.0] }
    CmV = { fixed = true }                      # held at its (start) value

    [estimation]                 # any keyword of ped_jax.estimate
    schedule = [["decoupled", 4], ["coupled", 20]]  # or "coupled"; [coupling, iterations]
    method = "gauss-newton"      # or "levenberg-marquardt"
    covariance = "diagonal"      # R options: "diagonal" / "full"; R_per_maneuver = false
    max_iterations = 20

    # or the filter error method (ped_jax.estimate_fem): its keywords only, no schedule
    # estimator = "filter-error"       # default "output-error"
    # process_noise = ["q"]            # or { q = 0.01 } (start values of F); default: every state
    # method, max_iterations, rtol, integrator as above

    [output]
    dir = "results"              # relative to the working directory (--out overrides)
    plots = true
    compare_start = true         # overlay the start-value simulation in compare_*.png
    reference = { CD0 = 0.12 }   # optional reference values for the convergence plot
    degrees = true               # rad and rad/s channels plotted in deg and deg/s; or ["alpha", "q"]
    formats = ["png", "pdf"]     # plot files: "png" (raster), "pdf", "svg" (vector); default ["png"]

Paths of data files and model files are relative to the configuration file.
It writes ``result.json``, ``summary.txt`` and the plots (in each of ``formats``)
into the output folder, each file atomically (complete or not at all).  The folder is checked
before the estimation: one that is a file or cannot be written is an error, and
so is one that holds ``result.json`` or ``summary.txt`` of an earlier run, unless
``--force`` is given (then they are overwritten).

Exit status: 0 converged, 1 estimated but not converged (files still written),
2 a broken configuration, unreadable data or an unusable output folder (one line
naming the key on stderr, no traceback, nothing estimated), 3 estimated but some
output could not be written (the result is then saved to a temporary file whose
path is printed, or printed itself), 130 interrupted (Ctrl-C) during the
estimation (nothing written).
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
import shutil
import sys
import tempfile
import tomllib
import warnings
from collections.abc import Mapping
from pathlib import Path

from . import _io
from ._estimate import _log_iterations, estimate
from ._fem import estimate_fem
from ._maneuver import Maneuver
from ._model import Model, Parameter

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


# -- small helpers ------------------------------------------------------------------------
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


# -- the model ------------------------------------------------------------------------------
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


# -- the data -------------------------------------------------------------------------------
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


# -- estimation options ---------------------------------------------------------------------
def _estimation(cfg: Mapping) -> dict:
    """The keywords of :func:`estimate` from ``[estimation]``; the filter error method is refused (campaigns)."""
    from ._cli_estimation import FILTER_ERROR, estimation_options

    estimator, opts = estimation_options(cfg)
    if estimator == FILTER_ERROR:
        raise ConfigError(f"estimation.estimator: \"{FILTER_ERROR}\" is for `ped_jax estimate` only; "
                          "a campaign estimates by the output error method")
    return opts


# -- running ---------------------------------------------------------------------------------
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


def prepare(path: str | os.PathLike):
    """(model, maneuvers, estimate keyword arguments, output options) from a config file.

    With ``estimator = "filter-error"`` the keyword arguments are those of
    :func:`~ped_jax.estimate_fem`, plus ``"estimator": "filter-error"``.
    """
    path = Path(path)
    return prepare_config(load_config(path), path.resolve().parent)


def prepare_config(cfg: Mapping, base: Path):
    """:func:`prepare` on a parsed config; ``base`` is the folder relative paths start from.

    Every key is checked (a :class:`ConfigError` names it); nothing is estimated.
    """
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"config: expected a table of sections, got {type(cfg).__name__}")
    _unknown("config", cfg, SECTIONS)
    model = _model(cfg, base)
    params = _check_type("parameters", cfg.get("parameters", {}), dict)
    model = _with_parameters(model, params)
    maneuvers = []
    for key, table in _data_tables(cfg):
        maneuvers.append(_maneuver(key, table, base))
        logger.info("loaded %r", maneuvers[-1])
    from ._cli_estimation import FILTER_ERROR, estimation_options

    estimator, opts = estimation_options(cfg, model)
    noise = ()
    if estimator == FILTER_ERROR:
        opts["estimator"] = estimator
        noise = tuple(f"F_{s}" for s in opts.get("process_noise", model.states))
    return model, maneuvers, opts, _output(cfg, model, maneuvers, noise)


def _output(cfg: Mapping, model: Model, maneuvers: list[Maneuver], extra: tuple[str, ...] = ()) -> dict:
    """The checked ``[output]`` table (plot options refused here, not after the estimation)."""
    out = _check_type("output", cfg.get("output", {}), dict)
    _unknown("output", out, _OUTPUT_KEYS)
    for k, types in _OUTPUT_KEYS.items():
        if k in out:
            _check_type(f"output.{k}", out[k], types)
    for n, v in out.get("reference", {}).items():
        if n not in model.parameters and n not in extra:
            raise ConfigError(f"output.reference.{n}: not a parameter of model {model.name!r}")
        _check_type(f"output.reference.{n}", v, (int, float))
    if "formats" in out:
        fmts = out["formats"]
        if not fmts:
            raise ConfigError(f"output.formats: expected one or more of {list(PLOT_FORMATS)}, got []")
        for f in fmts:
            if not (isinstance(f, str) and f.lower() in PLOT_FORMATS):
                raise ConfigError(f"output.formats: {f!r} is not one of {list(PLOT_FORMATS)}")
    if isinstance(out.get("degrees"), list):
        _check_degrees(out["degrees"], model, maneuvers)
    return out


def _check_degrees(names: list, model: Model, maneuvers: list[Maneuver]) -> None:
    """Named channels must be plotted and in radians, in every maneuver (as the plots will demand)."""
    from . import _plot_style

    if not all(isinstance(n, str) for n in names):
        raise ConfigError(f"output.degrees: expected true/false or an array of channel names, got {names!r}")
    for m in maneuvers:
        try:
            _plot_style.display(names, dict(m.units), list(dict.fromkeys([*model.outputs, *m.channels])))
        except (ValueError, TypeError) as err:
            text = str(err).strip().splitlines()[0].removeprefix("degrees: ")
            raise ConfigError(f"output.degrees: maneuver {m.name!r}: {text}") from None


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


def run_config(path: str | os.PathLike, out: str | os.PathLike | None = None, force: bool = False) -> int:
    """Run the estimation described by the TOML file ``path``; write the results.

    ``out`` overrides ``[output] dir``; ``force`` overwrites the result of an
    earlier run there (else refused).  Returns the exit status (see the module
    documentation): 0 converged, 1 not converged (the files are still written),
    2 configuration, data or output folder error (reported on stderr, naming the
    key), 3 estimated but not all output written, 130 interrupted.
    """
    path = Path(path)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            model, maneuvers, opts, outcfg = prepare(path)
        for w in caught:
            print(f"warning: {w.message}", file=sys.stderr)
        if out is not None:
            key, outdir = "--out", Path(out)
        else:
            key, outdir = "output.dir", Path(_expand("output.dir", outcfg.get("dir", f"{path.stem}_results")))
        _check_output_dir(key, outdir, force)
        logger.info("model %r: %d parameters (%d free), %d maneuver(s)", model.name, len(model.parameters),
                    sum(p.free for p in model.parameters.values()), len(maneuvers))
        opts = dict(opts)
        fn = estimate_fem if opts.pop("estimator", None) == "filter-error" else estimate
        try:
            result = fn(model, maneuvers, **opts)
        except (ValueError, TypeError) as err:
            raise ConfigError(f"estimation: {err}") from None
        if fn is estimate_fem and logger.isEnabledFor(logging.INFO):  # estimate logs its own progress
            _log_iterations(result)
            logger.info("%s after %d iterations (filter error method)", result.status.value, result.iterations)
    except ConfigError as err:
        print(f"ped_jax: error in {str(path)!r}: {_one_line(err)}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        print("ped_jax: interrupted; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED

    status = EXIT_OK if result.converged else EXIT_NOT_CONVERGED
    text = result.summary()
    print(text)
    written = _write_results(result, text, outdir)
    if written is None:
        return EXIT_OUTPUT
    if outcfg.get("plots", True):
        try:
            written += _plots(result, model, maneuvers, opts, outcfg, outdir)
        except Exception as err:  # noqa: BLE001  (the estimation is kept whatever the plots do)
            print(f"ped_jax: plots not written ({_one_line(err)}); "
                  f"{', '.join(str(p) for p in written)} are", file=sys.stderr)
            status = EXIT_OUTPUT
    print("\nwrote " + ", ".join(str(p) for p in written))
    return status


def _write_results(result, text: str, outdir: Path) -> list[Path] | None:
    """result.json, then summary.txt, each atomically; on failure the result is kept elsewhere (None)."""
    json_text = result.to_json()
    files = [(outdir / "result.json", json_text), (outdir / "summary.txt", text + "\n")]
    try:
        outdir.mkdir(parents=True, exist_ok=True)
        for p, t in files:
            _io.write_atomic(p, t)
    except OSError as err:
        _rescue(json_text, outdir, err)
        return None
    return [p for p, _ in files]


def _rescue(json_text: str, outdir: Path, err: OSError) -> None:
    """Keep a finished estimation that could not be written into ``outdir``."""
    problem = f"ped_jax: cannot write into {str(outdir)!r} ({err.strerror or err})"
    try:
        fd, tmp = tempfile.mkstemp(prefix="ped_jax_result_", suffix=".json")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(json_text)
    except OSError:
        print(f"{problem}, nor into a temporary file; the result JSON follows on stdout", file=sys.stderr)
        print(json_text)
        return
    print(f"{problem}; the result is saved in {tmp}", file=sys.stderr)


def _plots(result, model, maneuvers, opts, outcfg, outdir: Path) -> list[Path]:
    """The plots, drawn in a temporary folder and moved in: no half-written file under its name."""
    from . import plot
    from ._simulate import simulate

    extra = None
    if outcfg.get("compare_start", True):
        start = {n: p.value for n, p in model.parameters.items()}
        sims = simulate(model, maneuvers, params=start, coupling="coupled",
                        integrator=opts.get("integrator", "rk4"))
        extra = {"start values": s for s in (sims if isinstance(sims, list) else [sims])}
        if len(maneuvers) > 1:  # one Simulation per maneuver, each under its own key
            extra = {f"start values [{s.maneuver}]": s for s in sims}
    tmp = Path(tempfile.mkdtemp(dir=outdir, prefix=".plots."))
    try:
        drawn = plot.report(result, maneuvers, tmp, reference=outcfg.get("reference"), extra=extra,
                            degrees=outcfg.get("degrees", False),
                            formats=tuple(f.lower() for f in outcfg.get("formats", ["png"])))
        moved = []
        for f in drawn:
            moved.append(outdir / Path(f).relative_to(tmp))
            os.replace(f, moved[-1])
        return moved
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _one_line(err: BaseException) -> str:
    """The first line of an error's message; an error not ours with its type."""
    lines = str(err).strip().splitlines()
    text = lines[0] if lines else ""
    if isinstance(err, ConfigError):
        return text
    return f"{type(err).__name__}: {text}" if text else type(err).__name__
