"""Campaigns: many maneuvers estimated one by one, in batches, resumable, with their table and plots.

``python -m ped_jax campaign CONFIG.toml`` or :func:`run_campaign`.  The
configuration has the ``[model]``, ``[parameters]`` and ``[estimation]`` sections
of ``python -m ped_jax estimate`` (see :mod:`ped_jax._cli._cli`), one ``[data]`` table
with the channel map that every record shares (the estimate config's ``[data]``
keys but ``file`` and ``name``), and a ``[campaign]`` section::

    [data]                       # how to read each record
    inputs = ["de"]
    outputs = ["alpha", "q"]
    time = "t"                   # loader, columns, units, scale, t_start, t_end, ... as for estimate

    [campaign]
    table = "conditions.csv"     # a CSV: column "file" (relative to the table), optional "name",
                                 # and any flight conditions: mach, "alpha [deg]", "altitude [m]", ...
    # records = "flights/*.csv"  # or a glob (or a list of globs), relative to this file, no conditions
    batch_size = 64              # maneuvers per program call (default: the engine's choice)
    dir = "campaign_results"     # output folder (--out overrides)
    plot_against = ["mach", "alpha"]   # condition columns (default: every numeric one)
    error_bars = 2               # the plots' error bars: ± this many CR std
    std = "classical"            # or "corrected" (for coloured residuals) in the plots
    pdf = false                  # a PDF beside each PNG
    plots = true

Each record is estimated on its own (its own initial state and R) with the model,
start values and schedule of the configuration, many at a time by
:func:`ped_jax.estimate_batch` (records grouped by sample count).  The output folder gets

* ``campaign.json``: the configuration's fingerprint (a sha256 of the model,
  parameters, estimation and data sections and of the model as built: its
  parameters and the fingerprint of its equations, so an edited model function
  counts as a different configuration).  A run into a folder made by a different configuration is refused
  (its results would be stale) unless ``force`` / ``--force`` discards them;
* ``results/<record>.json``: each maneuver's :class:`EstimationResult`, written
  atomically as it finishes, and beside it ``results/<record>.sha256``: the sha256
  of the record file it was estimated from (``<sha256>  <file>``, as ``sha256sum``
  writes).  A rerun skips the records whose result matches their file as it is
  now, so an interrupted campaign resumes where it stopped; a record file replaced
  since its result was written (or a result without its hash: an older ped_jax's,
  or a write interrupted between the two) is estimated again, and the run says so
  (``flight_3: record changed since its result; re-estimated``);
* ``campaign.csv`` and ``campaign.md``: one row per record, with its flight
  conditions, status, estimates and CR std (the CSV has the corrected ones too);
* ``campaign_<condition>.png`` (and ``.pdf``): each free parameter against the
  condition, error bars ± ``error_bars`` CR std, failed maneuvers as red × on the
  axis' bottom edge, ones that did not converge as hollow markers.

A record that cannot be loaded or estimated, or whose estimation diverges, is a
row with its status ("error", "diverged") and message; it never stops the
campaign.  A diverged estimation is a finished result like any other; records
that could not be loaded or estimated are tried again on a rerun.  The
fingerprint leaves out the set of records: rows added to the table are estimated
alone on the next run.

Exit status of the command: 0 every maneuver converged, 1 the campaign finished
but some did not, 2 a broken configuration or a refused output folder (one line
naming the key, nothing estimated), 3 a result, table or plot not written (what
is written is kept; rerun to resume), 130 interrupted (the finished results are kept;
rerun to resume).  A second Ctrl-C is ignored while the command and the interpreter wind down.

Records whose results would share a file (``results/<name>.json`` keeps only the letters, digits,
``.``, ``_`` and ``-`` of a name: ``flight 1``, ``flight_1`` and ``flight/1`` all give
``flight_1.json``) are refused before anything is estimated, naming their files.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import threading
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TextIO

from .._cli import _config as cli_config
from .._cli._config import ConfigError
from .._data._maneuver import Maneuver
from .._results._results import EstimationResult
from .._status import Status
from . import _records as cio
from ._config import Plan, Record, load
from ._estimate_batch import estimate_batch


@dataclasses.dataclass(frozen=True)
class CampaignRow:
    """One record of a campaign and how its estimation ended.

    ``status`` is a :class:`Status` value (``"converged"``, ``"max_iterations"``,
    ``"diverged"``, ``"singular"``) or ``"error"``: the record could not be loaded
    or estimated (``message`` says why, ``result`` is None).
    """

    name: str
    file: Path
    conditions: Mapping[str, float | str | None]
    status: str
    message: str
    result: EstimationResult | None = None

    @property
    def failed(self) -> bool:
        """No estimates: diverged in every stage, or not loaded / estimated."""
        return self.status in cio.FAILED


@dataclasses.dataclass(frozen=True)
class CampaignResult:
    """The outcome of :func:`run_campaign`: one row per record, in the configuration's order."""

    out_dir: Path
    rows: tuple[CampaignRow, ...]
    estimated: tuple[str, ...]
    """Records estimated by this run, in the order they finished."""
    resumed: tuple[str, ...]
    """Records whose results an earlier run had written (read back, not estimated again)."""
    files: tuple[Path, ...]
    """The tables and plots written."""
    parameters: tuple[str, ...]
    """The free parameters (the table's and the plots' columns)."""
    units: Mapping[str, str] = dataclasses.field(default_factory=dict)
    """Condition -> unit, from the table's header (``alpha [deg]``)."""
    error_bars: float = 2.0
    std: str = "classical"
    changed: Mapping[str, str] = dataclasses.field(default_factory=dict)
    """Records with a result of an earlier run that was not used, and why: the record file changed since
    (:data:`CHANGED`), or the result has no record hash beside it (:data:`UNHASHED`).  They were
    estimated again (those in ``estimated``) or tried again (the others: not loaded or estimated)."""

    def row(self, name: str) -> CampaignRow:
        for r in self.rows:
            if r.name == name:
                return r
        raise KeyError(f"row: no record named {name!r}")

    @property
    def failed(self) -> tuple[CampaignRow, ...]:
        return tuple(r for r in self.rows if r.failed)

    def plot(self, x: str, path: str | os.PathLike | None = None, *, error_bars: float | None = None,
             std: str | None = None):
        """Each free parameter against condition ``x`` (``"record"``: the record's position).

        Arguments:
            x: a numeric condition column, or ``"record"``.
            path: save the figure there (format from the suffix: .png, .pdf, .svg).
            error_bars: ± this many CR std (default: the campaign's, 2).
            std: ``"classical"`` or ``"corrected"`` CR std (default: the campaign's).

        Returns a :class:`matplotlib.figure.Figure`: estimates with error bars,
        maneuvers that did not converge hollow, failed ones as red × at the bottom.
        """
        from ._plot import plot_campaign

        return plot_campaign(self, x, path, error_bars=self.error_bars if error_bars is None else error_bars,
                             std=self.std if std is None else std)


# -- running ---------------------------------------------------------------------------------------
def run_campaign(
    config: str | os.PathLike | Mapping,
    out_dir: str | os.PathLike | None = None,
    *,
    force: bool = False,
    progress: bool | TextIO = False,
    on_result: Callable[[CampaignRow], None] | None = None,
    base: str | os.PathLike | None = None,
) -> CampaignResult:
    """Estimate every record of a campaign configuration; resume an interrupted one.

    Arguments:
        config: the path of a campaign TOML file (see :mod:`ped_jax._batch._campaign`), or
            the parsed configuration as a mapping of sections.
        out_dir: the output folder (default: ``[campaign] dir``, else
            ``<config name>_campaign``).  Records with a result there are not
            estimated again, unless their file changed since (``CampaignResult.changed``).
        force: discard the results in ``out_dir`` of a campaign made with a
            different configuration (default: refuse, ``ValueError``).
        progress: a progress bar with an ETA on stderr (True) or a text stream; it also names
            the records estimated again because their file changed since their result.
        on_result: called with each record's :class:`CampaignRow` once its result is
            written (an exception raised there stops the campaign; what is written
            stays, and a rerun resumes).
        base: the folder relative paths of a mapping ``config`` start from
            (default: the working directory; a file's are relative to the file).

    Returns a :class:`CampaignResult`; writes the results, ``campaign.csv``,
    ``campaign.md`` and the plots.  A broken configuration raises ``ValueError``
    naming the key, before anything is estimated.
    """
    plan = load(config, base)
    if out_dir is not None:
        key, out = "out_dir", Path(out_dir)
    else:
        key, out = "campaign.dir", Path(cli_config._expand("campaign.dir", plan.campaign.get("dir", plan.default_dir)))
    if on_result is not None and not callable(on_result):
        raise TypeError(f"on_result: expected a callable (row), got {type(on_result).__name__}")
    return _run(plan, out, key, force, cio.default_stream(progress), on_result)


CHANGED = "record changed since its result"
UNHASHED = "its result has no record hash (an older ped_jax's, or its write was interrupted)"


class _Abort(Exception):
    """Stop the campaign: a result could not be written, or the caller's on_result raised."""


def _run(plan: Plan, out: Path, key: str, force: bool, stream: TextIO | None, on_result) -> CampaignResult:
    from .._version import __version__

    cli_config._check_output_dir(key, out, force)
    cio.check_folder(out, key, plan.fingerprint, plan.sections, force)
    hashes = {rec.name: cio.record_hash(rec.file) for rec in plan.records}  # before loading: see deliver
    finished, changed = _finished(plan, out, hashes)
    resumed = [r.name for r in plan.records if r.name in finished]
    errors, pending = {}, []
    for rec in plan.records:
        if rec.name not in finished:
            try:
                pending.append((rec, _load_record(plan, rec)))
            except Exception as err:  # noqa: BLE001  (one bad file never stops a campaign)
                errors[rec.name] = _message(err)
    cio.say(stream, f"campaign: {len(plan.records)} records; {len(resumed)} finished earlier, "
                    f"{len(errors)} not loaded, {len(pending)} to estimate")
    for name, why in changed.items():
        cio.say(stream, f"campaign: {name}: {why}; estimating it again")
    bar = cio.Progress(len(pending), stream)
    bar.step(0)
    lock, estimated, manifest = threading.Lock(), [], []

    def deliver(rec: Record, result: EstimationResult) -> None:
        with lock:
            if rec.name in finished:  # reported twice
                return
            try:
                if result.maneuvers != (rec.name,):
                    raise RuntimeError(f"estimate_batch returned the result of {result.maneuvers} for {rec.name!r}")
                if not manifest:
                    cio.write_manifest(out, plan.fingerprint, plan.sections, __version__)
                    manifest.append(True)
                result.to_json(cio.result_path(out, rec.name))
                if hashes[rec.name] is not None:  # hashed before loading: a file replaced since is seen next time
                    cio.write_record_hash(out, rec.name, hashes[rec.name], rec.file)
            except Exception as err:
                raise _Abort(err) from err
            finished[rec.name] = result
            estimated.append(rec.name)
            bar.step()
            if on_result is not None:
                try:
                    on_result(_row(rec, result, None))
                except Exception as err:
                    raise _Abort(err) from err

    try:
        _estimate(plan, pending, deliver, errors, estimated)
    except _Abort as err:
        raise err.__cause__ from None
    finally:
        bar.close()
    _config_error(plan, pending, errors, estimated, resumed)
    if not manifest:
        cio.write_manifest(out, plan.fingerprint, plan.sections, __version__)
    rows = tuple(_row(r, finished.get(r.name), errors.get(r.name)) for r in plan.records)
    params = tuple(n for n in plan.model.parameter_names if plan.model.parameters[n].free)
    result = CampaignResult(out, rows, tuple(estimated), tuple(resumed), (), params, plan.units,
                            float(plan.campaign.get("error_bars", 2)), plan.campaign.get("std", "classical"),
                            changed)
    files = cio.write_tables(out, rows, params, plan.conditions, plan.units)
    if plan.campaign.get("plots", True):
        files += _plots(result, plan, out)
    return dataclasses.replace(result, files=tuple(files))


def _finished(plan: Plan, out: Path, hashes: Mapping[str, str | None]) -> tuple[dict, dict[str, str]]:
    """The records with a readable result of their own in ``out`` (written by an earlier run) estimated
    from the record file as it is now; and those whose result is not used, with the reason."""
    done, changed = {}, {}
    for rec in plan.records:
        path = cio.result_path(out, rec.name)
        if path.is_file():
            try:
                r = EstimationResult.from_json(path)
            except ValueError:
                continue  # not one of ours after all: estimate again (and overwrite)
            if r.maneuvers != (rec.name,):
                continue
            if hashes[rec.name] is None:
                continue  # the file cannot be read now: loading it says why
            stored = cio.read_record_hash(out, rec.name)
            if stored == hashes[rec.name]:
                done[rec.name] = r
            else:
                changed[rec.name] = UNHASHED if stored is None else CHANGED
    return done, changed


def _load_record(plan: Plan, rec: Record) -> Maneuver:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cli_config._maneuver("data", {**plan.data, "file": str(rec.file), "name": rec.name}, plan.base)


def _estimate(plan: Plan, pending, deliver, errors: dict, estimated: list) -> None:
    """estimate_batch per group of equal sample count; a group that fails is retried one by one."""
    groups: dict[int, list] = {}
    for rec, m in pending:
        groups.setdefault(m.n_samples, []).append((rec, m))
    for members in groups.values():
        recs, ms = [r for r, _ in members], [m for _, m in members]
        try:
            out = estimate_batch(plan.model, ms, **plan.opts, batch_size=plan.batch_size,
                                 on_result=lambda i, r, recs=recs: deliver(recs[i], r))
        except _Abort:
            raise
        except Exception as err:  # noqa: BLE001  (find the member that fails; the others go on)
            if len(members) == 1:
                errors[recs[0].name] = _message(err)
                continue
            for rec, m in members:
                if rec.name in estimated:
                    continue
                try:
                    deliver(rec, estimate_batch(plan.model, [m], **plan.opts)[0])
                except _Abort:
                    raise
                except Exception as err:  # noqa: BLE001
                    errors[rec.name] = _message(err)
            continue
        for rec, r in zip(recs, out):  # any the engine did not report
            if rec.name not in estimated:
                deliver(rec, r)


def _message(err: Exception) -> str:
    """One line: ped_jax's own ValueError / TypeError messages name the field; others get their type."""
    if isinstance(err, (ValueError, TypeError)):
        lines = str(err).strip().splitlines()
        return lines[0] if lines else type(err).__name__
    return cli_config._one_line(err)


def _config_error(plan: Plan, pending, errors: dict, estimated, resumed) -> None:
    """Every estimation failed alike and none ever worked: the configuration, not the records."""
    failed = {errors[rec.name] for rec, _ in pending if rec.name in errors}
    if pending and not estimated and not resumed and len(failed) == 1 and \
            all(rec.name in errors for rec, _ in pending):
        raise ConfigError(f"estimation: {failed.pop()}")


def _row(rec: Record, result: EstimationResult | None, error: str | None) -> CampaignRow:
    if result is None:
        return CampaignRow(rec.name, rec.file, dict(rec.conditions), cio.ERROR, error or "not estimated")
    message = result.message + (f"; {result.fallback}" if result.fallback else "")
    return CampaignRow(rec.name, rec.file, dict(rec.conditions), result.status.value, message, result)


def _plots(result: CampaignResult, plan: Plan, out: Path) -> list[Path]:
    from ._plot import save_plots

    return save_plots(result, plan.campaign["plot_against"], out, pdf=plan.campaign.get("pdf", False))


# -- the command line -------------------------------------------------------------------------------
def run_campaign_config(path: str | os.PathLike, out: str | os.PathLike | None = None, force: bool = False,
                        quiet: bool = False) -> int:
    """``python -m ped_jax campaign``: run the campaign of the TOML file ``path``; the exit status."""
    path, outdir = Path(path), None
    stream = None if quiet else sys.stderr
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            plan = load(path, None)
        for w in caught:
            print(f"warning: {w.message}", file=sys.stderr)
        key, outdir = ("--out", Path(out)) if out is not None else \
            ("campaign.dir", Path(cli_config._expand("campaign.dir", plan.campaign.get("dir", plan.default_dir))))
        result = _run(plan, outdir, key, force, stream, None)
    except ConfigError as err:
        print(f"ped_jax: error in {str(path)!r}: {cli_config._one_line(err)}", file=sys.stderr)
        return cli_config.EXIT_CONFIG
    except KeyboardInterrupt:
        results = None if outdir is None else outdir / cio.RESULTS
        n = len(list(results.glob("*.json"))) if results is not None and results.is_dir() else 0
        kept = "1 result is kept" if n == 1 else f"{n} results are kept"
        print(f"\nped_jax: interrupted; {kept} in {str(results)!r}: run the same command again to resume"
              if n else "\nped_jax: interrupted; nothing written", file=sys.stderr)
        return cli_config.EXIT_INTERRUPTED
    except Exception as err:  # noqa: BLE001  (a write or a plot failed: what is written stays)
        print(f"ped_jax: campaign stopped: {cli_config._one_line(err)}; the results written so far are kept in "
              f"{str(outdir)!r}: rerun to resume", file=sys.stderr)
        return cli_config.EXIT_OUTPUT
    print(summary_line(result))
    for name, why in result.changed.items():
        print(f"  {name}: {why}; " + ("re-estimated" if name in result.estimated else
                                      "not estimated again (see below); its old result is not used"))
    for r in result.rows:
        if r.status != "converged":
            print(f"  {r.name} ({r.status}): {r.message}")
    print("wrote " + ", ".join(str(p) for p in result.files))
    return cli_config.EXIT_OK if all(r.status == "converged" for r in result.rows) else cli_config.EXIT_NOT_CONVERGED


def summary_line(result: CampaignResult) -> str:
    """``campaign: 24 maneuvers: 22 converged, 1 diverged, 1 error (...)``."""
    order = [s.value for s in Status] + [cio.ERROR]
    counts = {s: n for s in order if (n := sum(r.status == s for r in result.rows))}
    text = ", ".join(f"{n} {s.replace('_', ' ')}" for s, n in counts.items())
    return (f"campaign: {len(result.rows)} maneuvers: {text} ({len(result.estimated)} estimated now, "
            f"{len(result.resumed)} finished earlier)")
