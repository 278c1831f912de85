"""Estimation results: the estimates, CR bounds and how they were reached (:mod:`._history`), JSON."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._data._io import write_atomic
from .._status import Status
from ._filter_info import FilterInfo
from ._history import History, StageRecord
from ._json_check import check_document
from ._legacy import renamed
from ._residuals import ResidualDiagnostics
from ._summary import missing_std, summary_text

if TYPE_CHECKING:
    from .._model._model import Model
    from ._modal import Modes

CORRELATION_FLAG = 0.9


@dataclasses.dataclass(frozen=True)
class EstimationResult:
    """The outcome of :func:`ped_jax.estimate`.

    ``params`` holds every model parameter (free ones estimated, fixed ones as
    given); ``std`` and ``rel_std_pct`` the Cramér-Rao standard deviations of the
    free ones.  Per-maneuver initial states and biases are kept apart, in
    ``maneuver_params[maneuver][name]``, ``maneuver_start[maneuver][name]``,
    ``maneuver_std[maneuver][name]`` and ``maneuver_std_corrected[maneuver][name]``.
    ``correlation`` covers every free parameter, in the order of
    ``correlation_names`` (the model's, then the qualified per-maneuver ones).
    ``R`` is (n_outputs, n_outputs), or (n_maneuvers, n_outputs, n_outputs) when
    estimated per maneuver.

    ``std`` are the classical bounds (white residuals); ``std_corrected`` the
    bounds corrected for the residuals' measured colour (Morelli & Klein), which
    are the ones to report when ``residual_diagnostics`` finds coloured residuals.
    A parameter on a bound (``on_bounds``) or unidentifiable gets no bound; it is
    named in ``cr_removed``, and the other parameters' bounds are those with it
    held at its value.
    """

    model: str
    free: tuple[str, ...]
    fixed: tuple[str, ...]
    params: dict[str, float]
    start: dict[str, float]
    std: dict[str, float]
    rel_std_pct: dict[str, float]
    maneuver_free: tuple[str, ...]
    maneuver_params: dict[str, dict[str, float]]
    maneuver_std: dict[str, dict[str, float]]
    correlation: np.ndarray
    information: np.ndarray
    R: np.ndarray
    outputs: tuple[str, ...]
    maneuvers: tuple[str, ...]
    residuals: tuple[np.ndarray, ...]
    model_outputs: tuple[np.ndarray, ...]
    iterations: int
    history: History
    stages: tuple[StageRecord, ...]
    coupling: str
    status: Status
    message: str
    fallback: str | None = None
    divergence: dict | None = None
    std_corrected: dict[str, float] = dataclasses.field(default_factory=dict)
    """Cramér-Rao std corrected for coloured residuals (Morelli & Klein's sandwich), free model parameters."""
    maneuver_std_corrected: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)
    on_bounds: dict[str, str] = dataclasses.field(default_factory=dict)
    """Free parameters whose estimate ended on a bound -> which ("lower bound -1.5")."""
    cr_removed: dict[str, str] = dataclasses.field(default_factory=dict)
    """Free parameters left out of the CR bounds -> why; the others' bounds are conditional on them."""
    residual_diagnostics: ResidualDiagnostics | None = None
    """Residual autocorrelation and whiteness per output (None in results read from older JSON)."""
    modes: Modes | None = None
    """Modal characteristics kept with the result (read from JSON written with ``to_json(modes=...)``)."""
    filter: FilterInfo | None = None
    """The Kalman filter of a filter error estimate (:func:`ped_jax.estimate_fem`); None for output error."""
    covariance_corrected: np.ndarray | None = None
    """The coloured-residual covariance whose diagonal ``std_corrected`` is, in ``correlation_names`` order
    (NaN rows and columns for the parameters in ``cr_removed``); None where not computed."""
    maneuver_start: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)
    """The start values of the per-maneuver parameters, as ``maneuver_params`` (empty in results read from
    JSON written before they were kept)."""

    @property
    def converged(self) -> bool:
        return self.status is Status.CONVERGED

    @property
    def final_stage(self) -> int:
        """Index of the stage the estimates come from (-1: none; every stage diverged)."""
        kept = [k for k, s in enumerate(self.stages) if s.status not in ("diverged", "skipped")]
        return kept[-1] if kept else -1

    @property
    def cost(self) -> float:
        """The ML cost at the returned estimates (a diverged later trial is in the history only)."""
        rows = np.flatnonzero(self.history.stage == self.final_stage)
        if rows.size == 0:
            rows = np.arange(len(self.history))
        return float(self.history.cost[rows[-1]]) if rows.size else math.nan

    @property
    def det_R(self) -> float:
        """det R (per maneuver: the product of the det R_m)."""
        return float(np.prod(np.linalg.det(self.R))) if np.all(np.isfinite(self.R)) else math.nan

    @property
    def correlation_names(self) -> tuple[str, ...]:
        return self.free + self.maneuver_free

    @property
    def estimates(self) -> dict[str, float]:
        """The free parameters only."""
        return {n: self.params[n] for n in self.free}

    @property
    def high_correlations(self) -> list[tuple[str, str, float]]:
        """Pairs of free parameters with |correlation| above 0.9."""
        names, out = self.correlation_names, []
        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                rho = float(self.correlation[i, j])
                if abs(rho) > CORRELATION_FLAG:
                    out.append((names[i], names[j], rho))
        return out

    def covariance(self) -> np.ndarray:
        """The classical Cramér-Rao covariance of the free parameters, in ``correlation_names`` order.

        Computed as ``std`` is: the inverse of the information matrix restricted to the
        parameters that have a CR bound; the rows and columns of the others (see
        ``cr_removed``) are NaN, and the bounds are conditional on them held at their
        values.  So ``sqrt(diag)`` is ``std`` and ``cov / outer(std, std)`` is
        ``correlation``.

        Returns:
            (n, n) array, n = ``len(correlation_names)``; all NaN without CR bounds.
        """
        names = self.correlation_names
        out = np.full((len(names), len(names)), np.nan)
        missing = missing_std(self)
        keep = np.array([i for i, n in enumerate(names) if n not in missing], dtype=int)
        if keep.size and np.all(np.isfinite(self.information[np.ix_(keep, keep)])):
            from ._residuals import covariance

            out[np.ix_(keep, keep)] = covariance(self.information[np.ix_(keep, keep)])
        return out

    # -- reporting -----------------------------------------------------------------
    def summary(self, *, reference: Mapping[str, float] | None = None, modes: Model | Modes | None = None) -> str:
        """A table a flight-test engineer can read; "n/a" where a number is not available, and why.

        Arguments:
            reference: optional reference or true values by parameter name (per-maneuver
                ones plain for every maneuver or qualified, ``"x0_q[m1]"``): columns
                with the reference and the estimate's offset from it, in % of
                |reference| and in classical CR std.
            modes: optional modal characteristics to append: the model (a
                :class:`LinearModel`, linearised at the estimates) or what
                :func:`ped_jax.modes` returned.  Default: those kept with the result.

        Returns:
            The summary text.
        """
        return summary_text(self, reference, modes)

    def _modes(self, modes) -> Modes | None:
        """``modes`` as a :class:`Modes` (a model is linearised at the estimates), else the kept ones."""
        if modes is None:
            return self.modes
        from .._model._model import Model
        from ._modal import Modes
        from ._modal import modes as compute

        if isinstance(modes, Modes):
            return modes
        if isinstance(modes, Model):
            return compute(modes, self)
        raise TypeError(f"modes: expected the model or ped_jax.modes(...), got {type(modes).__name__}")

    def __str__(self) -> str:
        return self.summary()

    # -- JSON ----------------------------------------------------------------------
    def to_dict(self, *, modes: Model | Modes | None = None) -> dict:
        """The result as plain data (see :meth:`to_json` for numbers that are not available).

        ``modes`` as in :meth:`summary`: with it (or modes kept with the result) the
        data has a ``"modes"`` entry, :meth:`ped_jax.Modes.to_dict`.
        """
        found = self._modes(modes)
        missing = missing_std(self)
        finite = lambda m: {k: v for k, v in m.items() if math.isfinite(v)}  # noqa: E731
        no_bounds = len(missing) == len(self.correlation_names)
        return {
            "format": FORMAT,
            "model": self.model, "free": list(self.free), "fixed": list(self.fixed),
            "params": self.params, "start": self.start, "std": finite(self.std),
            "rel_std_pct": finite(self.rel_std_pct), "std_missing": missing,
            "maneuver_free": list(self.maneuver_free),
            "maneuver_params": self.maneuver_params, "maneuver_start": self.maneuver_start,
            "maneuver_std": {m: finite(v) for m, v in self.maneuver_std.items()},
            "correlation": None if no_bounds else self.correlation.tolist(),
            "information": self.information.tolist() if np.all(np.isfinite(self.information)) else None,
            "R": self.R.tolist(), "outputs": list(self.outputs), "maneuvers": list(self.maneuvers),
            "residuals": [r.tolist() for r in self.residuals],
            "model_outputs": [y.tolist() for y in self.model_outputs],
            "iterations": self.iterations,
            "history": self.history.to_dict(),
            "stages": [dataclasses.asdict(s) for s in self.stages],
            "coupling": self.coupling, "status": self.status.value, "message": self.message,
            "fallback": self.fallback, "divergence": self.divergence,
            "std_corrected": finite(self.std_corrected),
            "maneuver_std_corrected": {m: finite(v) for m, v in self.maneuver_std_corrected.items()},
            "on_bounds": self.on_bounds, "cr_removed": self.cr_removed,
            "residual_diagnostics": None if self.residual_diagnostics is None else self.residual_diagnostics.to_dict(),
            "filter": None if self.filter is None else self.filter.to_dict(),
            "covariance_corrected": None if self.covariance_corrected is None else self.covariance_corrected.tolist(),
        } | ({} if found is None else {"modes": found.to_dict()})

    def to_json(self, path: str | Path | None = None, *, modes: Model | Modes | None = None) -> str:
        """The result as JSON text; written to ``path`` if given (atomically: complete or not at all).

        ``modes`` as in :meth:`summary` adds the modal characteristics (``"modes"``);
        :meth:`from_json` keeps them with the result it reads.

        Numbers that are not available are not written as NaN: ``std``,
        ``rel_std_pct``, ``maneuver_std``, ``std_corrected`` and
        ``maneuver_std_corrected`` hold the available CR bounds only, and
        ``std_missing`` maps each free parameter without one (per-maneuver ones
        qualified, ``x0_q[m1]``) to the reason (the same for both kinds of bound).
        ``correlation`` is null when no CR
        bound is available (a diverged estimation), else null only in the rows and
        columns of the parameters in ``std_missing``; ``information`` is null when it
        is not available.  ``filter`` is the :class:`FilterInfo` of a filter error
        estimate (:meth:`FilterInfo.to_dict`), null for the output error method.  Any
        other non-finite number is written as null.
        """
        text = json.dumps(_nulls(self.to_dict(modes=modes)), indent=1)
        if path is not None:
            write_atomic(path, text)
        return text

    @classmethod
    def from_json(cls, source: str | Path) -> EstimationResult:
        """Read a result written by :meth:`to_json` (JSON text or a file path).

        A file or text that is not such a result raises one ``ValueError`` naming
        it and what is wrong (truncated, not JSON, not text, a missing key).  A document
        written before a state's bias was named ``dot_bias_<state>`` is read with the new
        names (:mod:`ped_jax._results._legacy`).
        """
        text, where = _json_text(source)
        try:
            d = json.loads(text)
        except json.JSONDecodeError as err:
            what = "truncated" if _json_prefix(text) else "not valid JSON"
            raise ValueError(f"from_json: {where} is {what} (line {err.lineno}, column {err.colno}: "
                             f"{err.msg})") from None
        except ValueError as err:  # e.g. an integer of more digits than Python converts
            raise ValueError(f"from_json: {where} is not a ped_jax EstimationResult document ({err})") from None
        if not isinstance(d, dict) or d.get("format") not in _FORMATS:
            raise ValueError(f"from_json: {where} is not a ped_jax EstimationResult document "
                             f"(expected \"format\": \"{FORMAT}\")")
        d = renamed(d)  # a state's bias was bias_<state>_dot before issue 27
        check_document(d, where)
        try:
            return cls._from_dict(d)
        except KeyError as err:
            raise ValueError(f"from_json: {where} is incomplete: missing key {err}") from None
        except (TypeError, ValueError, AttributeError, IndexError) as err:
            raise ValueError(f"from_json: {where} is malformed: {type(err).__name__}: {err}") from None

    @classmethod
    def _from_dict(cls, d: dict) -> EstimationResult:
        arr = lambda v: np.array(v, dtype=np.float64)  # noqa: E731  (None -> nan)
        fl = lambda m: {k: (math.nan if v is None else float(v)) for k, v in m.items()}  # noqa: E731
        free, maneuver_free = tuple(d["free"]), tuple(d["maneuver_free"])
        n_all = len(free) + len(maneuver_free)
        std, rel, m_std = fl(d["std"]), fl(d["rel_std_pct"]), {m: fl(v) for m, v in d["maneuver_std"].items()}
        maneuver_params = {m: fl(v) for m, v in d["maneuver_params"].items()}
        if d["format"] != _FORMATS[0]:  # format 1 wrote null; 2 and 3 leave missing bounds out
            std, rel = ({n: s.get(n, math.nan) for n in free} for s in (std, rel))
            qualified = set(maneuver_free)
            m_std = {m: {n: m_std.get(m, {}).get(n, math.nan) for n in vals if f"{n}[{m}]" in qualified}
                     for m, vals in maneuver_params.items()}
        corr = np.full((n_all, n_all), np.nan) if d["correlation"] is None else arr(d["correlation"])
        if d["correlation"] is None:
            np.fill_diagonal(corr, 1.0)
        info = np.full((n_all, n_all), np.nan) if d["information"] is None else arr(d["information"])
        return cls(
            model=d["model"], free=free, fixed=tuple(d["fixed"]),
            params=fl(d["params"]), start=fl(d["start"]), std=std,
            rel_std_pct=rel, maneuver_free=maneuver_free,
            maneuver_params=maneuver_params, maneuver_std=m_std,
            correlation=corr.reshape((n_all, n_all)), information=info.reshape((n_all, n_all)),
            R=arr(d["R"]), outputs=tuple(d["outputs"]), maneuvers=tuple(d["maneuvers"]),
            residuals=tuple(arr(r) for r in d["residuals"]),
            model_outputs=tuple(arr(y) for y in d["model_outputs"]),
            iterations=int(d["iterations"]),
            history=History.from_dict(d["history"]),
            stages=tuple(StageRecord(**{**s, "groups": tuple(tuple(g) for g in s["groups"])}) for s in d["stages"]),
            coupling=d["coupling"], status=Status(d["status"]), message=d["message"],
            fallback=d["fallback"], divergence=d["divergence"],
            **_corrections(d, free, maneuver_params, maneuver_free),
            modes=_read_modes(d.get("modes")),
            filter=None if d.get("filter") is None else FilterInfo.from_dict(d["filter"]),
            covariance_corrected=None if d.get("covariance_corrected") is None
            else arr(d["covariance_corrected"]).reshape((n_all, n_all)),
            maneuver_start={m: fl(v) for m, v in d.get("maneuver_start", {}).items()},
        )


FORMAT = "ped_jax.EstimationResult/3"
_FORMATS = ("ped_jax.EstimationResult/1", "ped_jax.EstimationResult/2", FORMAT)


def _corrections(d: dict, free, maneuver_params, maneuver_free) -> dict:
    """The fields format 3 added (format 1 and 2 documents: none available)."""
    fl = lambda m: {k: (math.nan if v is None else float(v)) for k, v in m.items()}  # noqa: E731
    sc, msc = fl(d.get("std_corrected", {})), d.get("maneuver_std_corrected", {})
    qualified = set(maneuver_free)
    diag = d.get("residual_diagnostics")
    return {
        "std_corrected": {n: sc.get(n, math.nan) for n in free},
        "maneuver_std_corrected": {
            m: {n: float(msc.get(m, {}).get(n, math.nan)) for n in vals if f"{n}[{m}]" in qualified}
            for m, vals in maneuver_params.items()},
        "on_bounds": dict(d.get("on_bounds", {})), "cr_removed": dict(d.get("cr_removed", {})),
        "residual_diagnostics": None if diag is None else ResidualDiagnostics.from_dict(diag),
    }


def _read_modes(d) -> Modes | None:
    if d is None:
        return None
    from ._modal import Modes

    return Modes.from_dict(d)


def _json_text(source) -> tuple[str, str]:
    """(the JSON text, how to name it in messages) from JSON text or a file path."""
    if isinstance(source, str) and (source.lstrip().startswith(("{", "[")) or "\n" in source):
        return source, "the JSON text"
    if not isinstance(source, (str, os.PathLike)):
        raise TypeError(f"from_json: expected JSON text or a file path, got {type(source).__name__}")
    path = Path(source)
    where = f"file {str(path)!r}"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        if isinstance(source, str) and not source.strip().endswith(".json") and os.sep not in source:
            raise ValueError(f"from_json: {source[:60]!r} is neither JSON text (it does not start with "
                             "'{') nor an existing file") from None
        raise FileNotFoundError(f"from_json: {where} not found") from None
    except IsADirectoryError:
        raise ValueError(f"from_json: {where} is a folder, not a result file") from None
    except OSError as err:
        raise ValueError(f"from_json: cannot read {where}: {err.strerror or err}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"from_json: {where} is not a text file (binary data at byte {err.start}); "
                         "expected the JSON that to_json writes") from None
    if "\x00" in text:
        raise ValueError(f"from_json: {where} is not a text file (it holds NUL bytes); "
                         "expected the JSON that to_json writes")
    return text, where


# Tokens of the JSON that json.loads reads (NaN and Infinity too), whole and cut off: a
# string up to a partial escape ("\u12"), a number such as "-", "1." or "1.5e+", a literal.
_JSON_SPACE = re.compile(r"[ \t\n\r]*")
_JSON_CHARS = r'(?:[^"\\\x00-\x1f]|\\["\\/bfnrt]|\\u[0-9a-fA-F]{4})*'
_JSON_LITERALS = ("true", "false", "null", "NaN", "Infinity", "-Infinity")
_JSON_NUMBER = r"-?(?:0|[1-9][0-9]*)(?:\.[0-9]+)?(?:[eE][-+]?[0-9]+)?"
_JSON_NUMBER_CUT = r"-?(?:(?:0|[1-9][0-9]*)(?:\.[0-9]*|(?:\.[0-9]+)?[eE][-+]?[0-9]*)?)?"
_JSON_LITERAL_CUT = "|".join(re.escape(lit[:k]) for lit in _JSON_LITERALS for k in range(1, len(lit)))
_JSON_TOKEN = re.compile(rf'(?P<string>"{_JSON_CHARS}")|(?P<punct>[\[\]{{}}:,])'
                         rf'|(?P<scalar>{"|".join(_JSON_LITERALS)}|{_JSON_NUMBER})')
_JSON_CUT = re.compile(rf'(?:(?P<string>"{_JSON_CHARS}(?:\\(?:u[0-9a-fA-F]{{0,3}})?)?)'
                       rf"|(?P<scalar>{_JSON_NUMBER_CUT}|{_JSON_LITERAL_CUT}))\Z")
_JSON_VALUE = frozenset({"string", "scalar", "{", "["})


def _json_prefix(text: str) -> bool:
    """Whether ``text`` is the beginning of some JSON document: cut off, not wrong before its end.

    A scan of the grammar: the nesting stack and the set of tokens that may come
    next.  The last token may be cut anywhere, so each token is first tried as one
    cut off at the end of the text (matched whole, the number in ``[1.5e`` ends at ``1.5``).
    """
    stack: list[str] = []
    expect, i = _JSON_VALUE, 0
    while True:
        i = _JSON_SPACE.match(text, i).end()
        if i == len(text):
            return True
        cut = _JSON_CUT.match(text, i)
        if cut:
            return cut.lastgroup in expect or (cut.lastgroup == "string" and "key" in expect)
        token = _JSON_TOKEN.match(text, i)
        if token is None:
            return False
        kind = token.group() if token.lastgroup == "punct" else token.lastgroup
        kind = "key" if kind == "string" and "key" in expect else kind
        if kind not in expect:
            return False
        expect, i = _json_next(stack, kind), token.end()


def _json_next(stack: list[str], kind: str) -> frozenset[str]:
    """The tokens that may follow one of ``kind`` (``stack``: the open ``{`` and ``[``, updated)."""
    if kind in ("{", "["):
        stack.append(kind)
        return frozenset({"key", "}"}) if kind == "{" else _JSON_VALUE | {"]"}
    if kind == "key":
        return frozenset({":"})
    if kind == ":":
        return _JSON_VALUE
    if kind == ",":
        return frozenset({"key"}) if stack[-1] == "{" else _JSON_VALUE
    if kind in ("}", "]"):
        stack.pop()
    # a value is complete: what its container lets follow (nothing at the top level)
    return frozenset({",", "}" if stack[-1] == "{" else "]"}) if stack else frozenset()


def _nulls(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _nulls(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nulls(v) for v in obj]
    return obj
