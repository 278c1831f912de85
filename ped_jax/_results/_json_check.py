"""Checking a result document against itself, before :meth:`EstimationResult.from_json` reads it.

The checks are the inverse of what :meth:`EstimationResult.to_json` writes, and refuse only
what it can never write (issue 28):

* no number that is not finite: NaN, Infinity or a number too large for a float (``1e999``);
  to_json writes every non-finite number as null;
* ``params`` and ``start`` hold a finite number (never null) for exactly the parameters the
  document's ``free`` and ``fixed`` lists name (``start``: the free ones; a filter error
  estimate's fixed ``R_<output>`` have no value in ``params``), and ``fixed`` none of ``free``;
* the CR bounds (``std``, ``rel_std_pct``, ``std_corrected`` and their per-maneuver forms) are
  numbers >= 0, of free parameters only; from format 2 on, each free parameter is either in
  ``std`` or in ``std_missing``, never both and never neither;
* the arrays have the shapes the names imply: ``residuals`` and ``model_outputs`` one
  (samples, outputs) array per maneuver, ``R``, ``correlation``, ``information``,
  ``covariance_corrected``, the ``history``, the ``residual_diagnostics`` and a filter error
  estimate's ``filter``.

Null stays allowed wherever to_json may write it (a diverged estimate's residuals, an
unavailable filter gain, the history's cost of the equation error method), and keys that are
absent are left to the reader's own "missing key" message.  Keys the checks do not know are
ignored.
"""

from __future__ import annotations

import math
import re
from numbers import Real

import numpy as np

_FORMAT_1 = "ped_jax.EstimationResult/1"
_NO_BOUND = "to_json leaves out a CR bound that is not available (std_missing says why)"
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


class _Contradiction(Exception):
    def __init__(self, path: str, what: str):
        super().__init__(path, what)
        self.path, self.what = path, what


def check_document(d: dict, where: str) -> None:
    """Raise one ValueError naming ``where``, the field and what is wrong, if ``d`` contradicts itself."""
    try:
        _check(d)
    except _Contradiction as c:
        raise ValueError(f"from_json: {where} contradicts itself at {c.path}: {c.what}") from None


def _key(path: str, key) -> str:
    key = str(key)
    return f"{path}.{key}" if _NAME.match(key) else f"{path}[{key!r}]"


def _check(d: dict) -> None:
    _finite_numbers(d)
    old = d.get("format") == _FORMAT_1
    free = _names(d, "free")
    fixed = _names(d, "fixed")
    maneuver_free = _names(d, "maneuver_free")
    outputs = _names(d, "outputs", empty=False)
    maneuvers = _names(d, "maneuvers", empty=False, unique=False)
    if free is not None and fixed is not None:
        both = [k for k, n in enumerate(fixed) if n in free]
        if both:
            raise _Contradiction(f"fixed[{both[0]}]", f"{fixed[both[0]]!r} is in free too; to_json writes "
                                 "each parameter as either free or fixed")
    has_filter = d.get("filter") is not None
    if free is not None:
        R_fixed = {f"R_{o}" for o in outputs or ()} if has_filter else set()  # FEM: R is not in params
        _parameters(d, "params", free, fixed, R_fixed)
        _parameters(d, "start", free, None, set())
        _bounds(d, free, maneuver_free, old)
    _maneuver_parameters(d, maneuvers, maneuver_free, old)
    if maneuvers is not None and outputs is not None:
        _arrays(d, len(maneuvers), outputs)
        if free is not None and maneuver_free is not None:
            n = len(free) + len(maneuver_free)
            for key in ("correlation", "information", "covariance_corrected"):
                if d.get(key) is not None:
                    _array(d[key], key, (n, n), f"({n}, {n}): one row and column per free parameter")
        _diagnostics(d.get("residual_diagnostics"), outputs)
        if has_filter:
            _filter(d["filter"], len(maneuvers), outputs)
    if free is not None:
        _history(d.get("history"), free, maneuver_free)


# -- numbers ----------------------------------------------------------------------------------------
def _finite_numbers(d: dict) -> None:
    """No NaN, Infinity or overflowing number anywhere (to_json writes them as null)."""
    where = _not_finite(d)
    if where is None:
        return
    *keys, v = where
    path = _path(keys)
    if isinstance(v, int):
        raise _Contradiction(path, "an integer too large for a float is not a finite number; to_json never "
                             "writes one")
    what = "NaN" if math.isnan(v) else f"{'-' * (v < 0)}Infinity (or a number too large for a float, 1e999)"
    raise _Contradiction(path, f"{what} is not a finite number; to_json writes a number that is not available "
                         "as null")


def _not_finite(v) -> list | None:
    """[key, ..., the number] of the first number in ``v`` that is not finite, None if there is none."""
    if isinstance(v, list):
        if v and _all_finite(v):
            return None
        for k, x in enumerate(v):
            found = _not_finite(x)
            if found is not None:
                return [k] + found
    elif isinstance(v, dict):
        for k, x in v.items():
            found = _not_finite(x)
            if found is not None:
                return [k] + found
    elif isinstance(v, float):
        return None if math.isfinite(v) else [v]
    elif isinstance(v, int) and not isinstance(v, bool):
        try:
            float(v)
        except OverflowError:
            return [v]
    return None


def _all_finite(v: list) -> bool:
    """Quickly, for arrays: every entry a finite number (False: look entry by entry)."""
    try:
        return bool(np.isfinite(np.asarray(v, dtype=np.float64)).all())
    except (TypeError, ValueError, OverflowError):
        return False


def _path(keys) -> str:
    path = str(keys[0])
    for k in keys[1:]:
        path = f"{path}[{k}]" if isinstance(k, int) else _key(path, k)
    return path


def _number(v) -> bool:
    return isinstance(v, Real) and not isinstance(v, bool)


def _kind(v) -> str:
    return {type(None): "null", bool: "a boolean", str: "a string", list: "a list", dict: "an object"}.get(
        type(v), "a number")


# -- names ------------------------------------------------------------------------------------------
def _names(d: dict, key: str, *, empty: bool = True, unique: bool = True) -> list[str] | None:
    """The list of names ``d[key]`` (None when absent: the reader says it is missing)."""
    if key not in d:
        return None
    v = d[key]
    if not isinstance(v, list):
        raise _Contradiction(key, f"{_kind(v)}, expected a list of names")
    for k, n in enumerate(v):
        if not isinstance(n, str):
            raise _Contradiction(f"{key}[{k}]", f"{_kind(n)}, expected a name")
        if unique and n in v[:k]:
            raise _Contradiction(f"{key}[{k}]", f"{n!r} repeats {key}[{v.index(n)}]")
    if not empty and not v:
        raise _Contradiction(key, "the list is empty; to_json writes at least one")
    return v


def _object(d: dict, key: str, path: str | None = None) -> dict | None:
    if key not in d:
        return None
    v = d[key]
    if not isinstance(v, dict):
        raise _Contradiction(path or key, f"{_kind(v)}, expected an object")
    return v


def _values(m: dict, path: str, *, null: str | None, signed: bool, what: str = "") -> None:
    """Each value of ``m`` a number (``signed``: or negative); null only where ``null`` is None, else
    ``null`` says what to_json writes instead."""
    for n, v in m.items():
        if v is None and null is None:
            continue
        if v is None:
            raise _Contradiction(_key(path, n), f"the value is null; {null}")
        if not _number(v):
            raise _Contradiction(_key(path, n), f"{_kind(v)}, expected a number")
        if v < 0 and not signed:
            raise _Contradiction(_key(path, n), f"the value {v!r} is negative; {what} is >= 0")


# -- parameters -------------------------------------------------------------------------------------
def _parameters(d: dict, key: str, free: list[str], fixed: list[str] | None, exempt: set[str]) -> None:
    """``d[key]`` holds a finite value for each free (and fixed) parameter, and no other."""
    m = _object(d, key)
    if m is None:
        return
    names = free + (fixed or [])
    for n in names:
        if n not in m and n not in exempt:
            which = "free" if n in free else "fixed"
            raise _Contradiction(_key(key, n), f"missing; {n!r} is a {which} parameter of the document, "
                                 f"and to_json writes a {key} value for each")
    for n in m:
        if n not in names:
            also = "neither free nor fixed" if fixed is not None else "not a free parameter"
            raise _Contradiction(_key(key, n), f"{n!r} is {also} in the document (free: "
                                 f"{', '.join(free)}" + (f"; fixed: {', '.join(fixed)}" if fixed else "") + ")")
    _values(m, key, null="to_json writes every parameter's value as a finite number", signed=True)


def _bounds(d: dict, free: list[str], maneuver_free: list[str] | None, old: bool) -> None:
    """The CR bounds of the free parameters: numbers >= 0, each given or named in std_missing."""
    kept = {}
    for key in ("std", "rel_std_pct", "std_corrected"):
        m = _object(d, key)
        if m is None:
            continue
        for n in m:
            if n not in free:
                raise _Contradiction(_key(key, n), f"{n!r} is not a free parameter of the document "
                                     f"(free: {', '.join(free)})")
        _values(m, key, null=None if old else _NO_BOUND, signed=False, what="a CR standard deviation")
        kept[key] = m
    if old or "std" not in kept:  # format 1 wrote every bound, null where not available
        return
    missing = _object(d, "std_missing")
    if missing is not None:
        _given_or_missing(d, kept["std"], missing, free, maneuver_free or [])
    extra = [n for n in kept.get("rel_std_pct", ()) if n not in kept["std"]]
    if extra:
        raise _Contradiction(_key("rel_std_pct", extra[0]), f"{extra[0]!r} has a relative CR std but no "
                             "std; to_json writes a relative std only with its std")


def _given_or_missing(d: dict, std: dict, missing: dict, free: list[str], maneuver_free: list[str]) -> None:
    """Each free parameter (per-maneuver ones qualified) has its std given, or std_missing names it."""
    paths = {n: _key("std", n) for n in free}
    for q in maneuver_free:
        n, m = q[:-1].split("[", 1) if q.endswith("]") and "[" in q else (q, "?")
        paths[q] = _key(_key("maneuver_std", m), n)
    for n in missing:
        if n not in paths:
            raise _Contradiction(_key("std_missing", n), f"{n!r} is not a free parameter of the document")
    given = set(std)
    m_std = d.get("maneuver_std")
    if isinstance(m_std, dict):
        given |= {f"{n}[{m}]" for m, v in m_std.items() if isinstance(v, dict) for n in v}
    for n, path in paths.items():
        if n in given and n in missing:
            raise _Contradiction(_key("std_missing", n), f"{n!r} has a CR std, yet std_missing names it; "
                                 "to_json writes each free parameter's std or the reason it has none")
        if n not in given and n not in missing:
            raise _Contradiction(path, f"missing, and std_missing does not name {n!r}; to_json writes each "
                                 "free parameter's std or the reason it has none")


def _maneuver_parameters(d: dict, maneuvers: list[str] | None, maneuver_free: list[str] | None,
                         old: bool) -> None:
    """Per maneuver, its initial states and biases: finite values, bounds >= 0 of free ones only."""
    vals = _object(d, "maneuver_params")
    if vals is None or maneuvers is None:
        return
    for m, v in vals.items():
        if m not in maneuvers:
            raise _Contradiction(_key("maneuver_params", m), f"{m!r} is not one of the document's maneuvers "
                                 f"({', '.join(map(repr, maneuvers))})")
        if not isinstance(v, dict):
            raise _Contradiction(_key("maneuver_params", m), f"{_kind(v)}, expected an object")
        _values(v, _key("maneuver_params", m), signed=True,
                null="to_json writes every per-maneuver parameter's value as a finite number")
    for m in maneuvers:
        if m not in vals:
            raise _Contradiction(_key("maneuver_params", m), f"missing; to_json writes an entry for each "
                                 f"maneuver, {m!r} included")
    qualified = {f"{n}[{m}]" for m, v in vals.items() for n in v}
    for k, q in enumerate(maneuver_free or []):
        if q not in qualified:
            raise _Contradiction(f"maneuver_free[{k}]", f"{q!r} is no maneuver's parameter in maneuver_params")
    free_q = set(maneuver_free or [])
    for key in ("maneuver_std", "maneuver_std_corrected"):
        per = _object(d, key)
        for m, v in (per or {}).items():
            path = _key(key, m)
            if m not in vals:
                raise _Contradiction(path, f"{m!r} is not one of the document's maneuvers")
            if not isinstance(v, dict):
                raise _Contradiction(path, f"{_kind(v)}, expected an object")
            for n in v:
                if maneuver_free is not None and f"{n}[{m}]" not in free_q:
                    raise _Contradiction(_key(path, n), f"'{n}[{m}]' is not in maneuver_free")
            _values(v, path, null=None if old else _NO_BOUND, signed=False, what="a CR standard deviation")


# -- arrays -----------------------------------------------------------------------------------------
def _shape(v, path: str, ndim: int) -> tuple[int, ...]:
    """The shape of ``v``, nested lists ``ndim`` deep, rectangular, of numbers or null (read as NaN)."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        a = None
    if a is not None and a.ndim == ndim:
        return a.shape
    return _nested_shape(v, path, ndim)


def _nested_shape(v, path: str, ndim: int) -> tuple[int, ...]:
    """:func:`_shape` entry by entry, to say where the lists are not an array."""
    if ndim == 0:
        if isinstance(v, (list, dict)) or not _reads_as_number(v):
            raise _Contradiction(path, f"{_kind(v)}, expected a number or null")
        return ()
    if not isinstance(v, list):
        raise _Contradiction(path, f"{_kind(v)}, expected a list ({ndim}-dimensional array)")
    inner = [_nested_shape(x, f"{path}[{k}]", ndim - 1) for k, x in enumerate(v)]
    for k, s in enumerate(inner):
        if s != inner[0]:
            raise _Contradiction(f"{path}[{k}]", f"shape {_text(s)}, but {path}[0] has shape {_text(inner[0])}")
    return (len(v),) + (inner[0] if inner else (0,) * (ndim - 1))


def _reads_as_number(v) -> bool:
    try:
        np.float64(v)
    except (TypeError, ValueError, OverflowError):
        return False
    return True


def _entries(n: int) -> str:
    return f"{n} entr{'y' if n == 1 else 'ies'}"


def _text(shape: tuple[int, ...]) -> str:
    return "(" + ", ".join(map(str, shape)) + ("," if len(shape) == 1 else "") + ")"


def _array(v, path: str, expected: tuple[int, ...], what: str) -> None:
    shape = _shape(v, path, len(expected))
    if shape != expected:
        raise _Contradiction(path, f"shape {_text(shape)}, expected {what}")


def _arrays(d: dict, nm: int, outputs: list[str]) -> None:
    """Residuals and model outputs: one (samples, outputs) array per maneuver; R: (ny, ny) or per maneuver."""
    ny = len(outputs)
    columns = f"one column per output ({', '.join(outputs)})"
    shapes = None
    for key in ("residuals", "model_outputs"):
        if key not in d:
            continue
        v = d[key]
        if not isinstance(v, list):
            raise _Contradiction(key, f"{_kind(v)}, expected one array per maneuver")
        if len(v) != nm:
            raise _Contradiction(key, f"{len(v)} arrays for {nm} maneuver(s); to_json writes one per maneuver")
        found = [_shape(e, f"{key}[{k}]", 2) for k, e in enumerate(v)]
        for k, s in enumerate(found):
            if s[0] == 0 or s[1] != ny:
                raise _Contradiction(f"{key}[{k}]", f"shape {_text(s)}, expected (samples, {ny}): one row per "
                                     f"sample, {columns}")
            if shapes is not None and s != shapes[k]:
                raise _Contradiction(f"{key}[{k}]", f"shape {_text(s)}, but residuals[{k}] has shape "
                                     f"{_text(shapes[k])}")
        shapes = found if shapes is None else shapes
    if "R" in d:
        R = d["R"]
        depth = 3 if isinstance(R, list) and R and isinstance(R[0], list) and R[0] and isinstance(R[0][0], list) \
            else 2
        expected = (ny, ny) if depth == 2 else (nm, ny, ny)
        _array(R, "R", expected, f"({ny}, {ny}) or ({nm}, {ny}, {ny}) per maneuver: {columns}")


def _history(h, free: list[str], maneuver_free: list[str] | None = None) -> None:
    """One entry per accepted iteration in every list, a row of values for each free parameter
    (``maneuver_params``, which older documents lack: of free per-maneuver parameters only)."""
    if not isinstance(h, dict):
        return
    lengths = {}
    for key in ("iteration", "stage", "coupling", "cost", "det_R", "step_norm", "outcome", "rejected"):
        if key in h:
            if not isinstance(h[key], list):
                raise _Contradiction(f"history.{key}", f"{_kind(h[key])}, expected a list")
            lengths[key] = len(h[key])
    _step_codes(h)
    params = h.get("params")
    if isinstance(params, dict):
        for n in free:
            if n not in params:
                raise _Contradiction(_key("history.params", n), f"missing; {n!r} is a free parameter, and "
                                     "to_json writes its value at each iteration")
        for n, v in params.items():
            if n not in free:
                raise _Contradiction(_key("history.params", n), f"{n!r} is not a free parameter of the document")
            if not isinstance(v, list):
                raise _Contradiction(_key("history.params", n), f"{_kind(v)}, expected a list")
            lengths[_key("params", n)] = len(v)
    per_maneuver = h.get("maneuver_params")
    if isinstance(per_maneuver, dict) and maneuver_free is not None:
        for n, v in per_maneuver.items():
            if n not in maneuver_free:
                raise _Contradiction(_key("history.maneuver_params", n),
                                     f"{n!r} is not a free per-maneuver parameter of the document")
            if not isinstance(v, list):
                raise _Contradiction(_key("history.maneuver_params", n), f"{_kind(v)}, expected a list")
            lengths[_key("maneuver_params", n)] = len(v)
    if len(set(lengths.values())) > 1:
        first = next(iter(lengths))
        bad = next(k for k, n in lengths.items() if n != lengths[first])
        raise _Contradiction(f"history.{bad}", f"{_entries(lengths[bad])}, but history.{first} has "
                             f"{_entries(lengths[first])}; to_json writes one per iteration in each")


def _step_codes(h: dict) -> None:
    """``outcome``: one of the step codes (0 start, 1 cost fell, 2 cost rose); ``rejected``: counts >= 0."""
    for key, ok, what in (("outcome", lambda v: v in (0, 1, 2), "0 (start), 1 (cost fell) or 2 (cost rose)"),
                          ("rejected", lambda v: v >= 0, "a count of rejected trial steps, >= 0")):
        for k, v in enumerate(h.get(key) or []):
            if isinstance(v, bool) or not isinstance(v, int) or not ok(v):
                raise _Contradiction(f"history.{key}[{k}]", f"{v!r}, expected {what}")


def _diagnostics(r, outputs: list[str]) -> None:
    """The residuals' whiteness: of the document's outputs, (max_lag + 1, ny) autocorrelations."""
    if not isinstance(r, dict):
        return
    if r.get("outputs", outputs) != outputs:
        raise _Contradiction("residual_diagnostics.outputs", f"{r['outputs']!r}, but the document's outputs "
                             f"are {outputs!r}")
    for key in ("lag1", "outside", "white"):
        v = r.get(key)
        if isinstance(v, dict) and set(v) != set(outputs):
            raise _Contradiction(f"residual_diagnostics.{key}", f"entries for {sorted(v)!r}, expected one per "
                                 f"output {outputs!r}")
    lag = r.get("max_lag")
    if "autocorrelation" in r and isinstance(lag, int) and not isinstance(lag, bool):
        _array(r["autocorrelation"], "residual_diagnostics.autocorrelation", (lag + 1, len(outputs)),
               f"({lag + 1}, {len(outputs)}): lags 0 to max_lag, one column per output")


def _filter(f, nm: int, outputs: list[str]) -> None:
    """A filter error estimate's filter: per maneuver K (nx, ny), P (nx, nx), G (ny, ny) and three checks."""
    if not isinstance(f, dict):
        raise _Contradiction("filter", f"{_kind(f)}, expected an object or null")
    states = _names(f, "states", empty=False)
    if states is None:
        return
    for k, s in enumerate(_names(f, "process_noise") or []):
        if s not in states:
            raise _Contradiction(f"filter.process_noise[{k}]", f"{s!r} is not one of filter.states {states!r}")
    nx, ny = len(states), len(outputs)
    if "F" in f:
        _array(f["F"], "filter.F", (nx, nx), f"({nx}, {nx}): one row and column per state")
    for key, shape, what in (("gain", (nx, ny), "states by outputs"), ("prediction_covariance", (nx, nx), "states"),
                             ("innovation_covariance", (ny, ny), "outputs")):
        if key not in f:
            continue
        v = f[key]
        if not isinstance(v, list) or len(v) != nm:
            n = len(v) if isinstance(v, list) else _kind(v)
            raise _Contradiction(f"filter.{key}", f"{_entries(n) if isinstance(n, int) else n}, expected one "
                                 f"{_text(shape)} array per maneuver ({nm})")
        for k, a in enumerate(v):
            _array(a, f"filter.{key}[{k}]", shape, f"{_text(shape)} ({what})")
    for key in ("riccati_error", "spectral_radius", "kc_max"):
        if key in f:
            v = f[key]
            n = _shape(v, f"filter.{key}", 1)[0]
            if n != nm:
                raise _Contradiction(f"filter.{key}", f"{_entries(n)}, expected one per maneuver ({nm})")
