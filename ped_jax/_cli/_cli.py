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

import logging
import os
import shutil
import sys
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path

from .._data import _io
from .._data._maneuver import Maneuver
from .._fem._estimate import estimate_fem
from .._model._model import Model
from .._oem._estimate import _log_iterations, estimate
from ._config import (
    _OUTPUT_KEYS,
    EXIT_CONFIG,
    EXIT_INTERRUPTED,
    EXIT_NOT_CONVERGED,
    EXIT_OK,
    EXIT_OUTPUT,
    PLOT_FORMATS,
    SECTIONS,
    ConfigError,
    _check_output_dir,
    _check_type,
    _data_tables,
    _expand,
    _maneuver,
    _model,
    _one_line,
    _unknown,
    _with_parameters,
    load_config,
)
from ._estimation import FILTER_ERROR, estimation_options

logger = logging.getLogger("ped_jax")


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
    from .._results import _plot_style

    if not all(isinstance(n, str) for n in names):
        raise ConfigError(f"output.degrees: expected true/false or an array of channel names, got {names!r}")
    for m in maneuvers:
        try:
            _plot_style.display(names, dict(m.units), list(dict.fromkeys([*model.outputs, *m.channels])))
        except (ValueError, TypeError) as err:
            text = str(err).strip().splitlines()[0].removeprefix("degrees: ")
            raise ConfigError(f"output.degrees: maneuver {m.name!r}: {text}") from None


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
    from .. import plot
    from .._oem._simulate import simulate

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
