"""Models: named states, inputs, outputs and parameters around pure JAX functions."""

from __future__ import annotations

import copy
import math
import threading
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._data._maneuver import real_number
from .._types import InputVector, Params, StateVector
from ._fingerprint import fields_except, fingerprint
from ._rows import decoupled_rows


class Parameter(eqx.Module):
    """A named model parameter: a start value, free or fixed, with optional bounds."""

    value: float = eqx.field(static=True)
    free: bool = eqx.field(default=True, static=True)
    bounds: tuple[float, float] = eqx.field(default=(-math.inf, math.inf), static=True)

    def __init__(self, value: float, free: bool = True, bounds: tuple[float, float] = (-math.inf, math.inf)):
        self.value = real_number("parameter value", value)
        if not isinstance(free, (bool, np.bool_)):
            raise TypeError(f"parameter free: expected True or False, got {free!r}")
        self.free = bool(free)
        self.bounds = _bounds(bounds)

    def __check_init__(self):
        if not self.bounds[0] < self.value < self.bounds[1]:
            raise ValueError(f"parameter value {self.value} is not inside its bounds {self.bounds}")


def _bounds(bounds) -> tuple[float, float]:
    if isinstance(bounds, (str, bytes)) or not isinstance(bounds, Sequence) or len(bounds) != 2:
        raise ValueError(f"parameter bounds: expected (lower, upper), got {bounds!r}")
    lo, hi = (real_number(f"parameter bounds: the {what} bound", v, finite=False)
              for what, v in zip(("lower", "upper"), bounds))
    if not lo < hi:  # also refuses NaN
        raise ValueError(f"parameter bounds {(lo, hi)} need lower < upper")
    return lo, hi


def _as_parameter(name: str, spec) -> Parameter:
    try:
        if isinstance(spec, Parameter):
            return spec
        if isinstance(spec, (tuple, list)) and len(spec) == 2 and isinstance(spec[1], (tuple, list)):
            return Parameter(spec[0], True, spec[1])
        return Parameter(spec)
    except (TypeError, ValueError) as err:
        raise type(err)(f"parameters[{name!r}]: {err}") from None


def _names(field: str, names, allow_empty: bool = False) -> tuple[str, ...]:
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise TypeError(f"{field}: expected a sequence of names, got {type(names).__name__}")
    names = tuple(names)
    if not all(isinstance(n, str) and n for n in names):
        raise TypeError(f"{field}: every name must be a non-empty string, got {list(names)}")
    if not names and not allow_empty:
        raise ValueError(f"{field}: at least one name is needed")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"{field}: duplicate names {dup}")
    return names


class Model(eqx.Module):
    """A nonlinear model ``x' = state_fn(x, u, p)``, ``y = output_fn(x, u, p)``.

    ``x`` and ``u`` are 1-D arrays in the order of ``states`` and ``inputs``; ``p``
    maps parameter names to scalars.  Both functions must be pure JAX.

    Arguments:
        states, inputs, outputs: the names, in order.
        state_fn, output_fn: the model equations.
        parameters: name -> start value, or a :class:`Parameter` (free/fixed, bounds).
        measured_states: state -> the maneuver output channel that measures it, used
            for the initial state and for equation decoupling.  By default a state is
            measured by the channel of the same name, where the maneuver has one.
        state_limits: state -> |x| above which the simulation counts as diverged.
        name: a label for reports.
        key: optional, any hashable value that identifies the model *equations*: two
            models with equal keys (and names of states, inputs, outputs and
            parameters) share compiled programs.  By default the key is a
            fingerprint of ``state_fn`` and ``output_fn`` -- their code and every
            value they close over or read -- so a model rebuilt identically compiles
            once per process.  Give a key when the fingerprint cannot see a change
            (e.g. functions that read mutable state) or to skip the fingerprinting.
    """

    states: tuple[str, ...] = eqx.field(static=True)
    inputs: tuple[str, ...] = eqx.field(static=True)
    outputs: tuple[str, ...] = eqx.field(static=True)
    state_fn: Callable = eqx.field(static=True)
    output_fn: Callable = eqx.field(static=True)
    parameters: dict[str, Parameter] = eqx.field(static=True)
    measured_states: dict[str, str] = eqx.field(static=True)
    state_limits: dict[str, float] = eqx.field(static=True)
    name: str = eqx.field(static=True)
    key: Any = eqx.field(static=True, default=None)

    def __init__(
        self,
        states: Sequence[str],
        inputs: Sequence[str],
        outputs: Sequence[str],
        state_fn: Callable[[StateVector, InputVector, Params], Any],
        output_fn: Callable[[StateVector, InputVector, Params], Any],
        parameters: Mapping[str, float | Parameter],
        measured_states: Mapping[str, str] | None = None,
        state_limits: Mapping[str, float] | None = None,
        name: str = "model",
        key: Any = None,
    ):
        self.states = _names("states", states)
        self.inputs = _names("inputs", inputs, allow_empty=True)
        self.outputs = _names("outputs", outputs)
        if not callable(state_fn):
            raise TypeError("state_fn: must be callable state_fn(x, u, p) -> xdot")
        if not callable(output_fn):
            raise TypeError("output_fn: must be callable output_fn(x, u, p) -> y")
        self.state_fn = state_fn
        self.output_fn = output_fn
        if not isinstance(parameters, Mapping):
            raise TypeError("parameters: expected a mapping name -> value or Parameter")
        _names("parameters", list(parameters), allow_empty=True)
        self.parameters = {k: _as_parameter(k, v) for k, v in parameters.items()}
        ms = _by_state("measured_states", measured_states, self.states)
        for s, ch in ms.items():
            if not isinstance(ch, str):
                raise TypeError(f"measured_states[{s!r}]: channel name must be a string")
        self.measured_states = ms
        lim = {}
        for s, v in _by_state("state_limits", state_limits, self.states).items():
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise TypeError(f"state_limits[{s!r}]: expected a number, got {v!r}")
            if not float(v) > 0:
                raise ValueError(f"state_limits[{s!r}]: must be > 0, got {v}")
            lim[s] = float(v)
        self.state_limits = lim
        self.name = str(name)
        if key is not None:
            try:
                hash(key)
            except TypeError:
                raise TypeError(f"key: must be hashable, got {type(key).__name__}") from None
        self.key = key
        self._check_shapes()

    # -- structure -----------------------------------------------------------------
    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(self.parameters)

    @property
    def structure_key(self) -> Hashable:
        """What determines the compiled programs of this model: never its ``id``.

        The names, and the user's ``key`` or else the fingerprint of the model's
        equations (:mod:`ped_jax._model._fingerprint`).  Parameter values, bounds, limits,
        the measured-state map and the label are data, not structure.
        """
        names = (type(self).__qualname__, self.states, self.inputs, self.outputs, self.parameter_names)
        return names + (("key", self.key) if self.key is not None else ("fingerprint", fingerprint(self)),)

    def __ped_jax_fingerprint__(self):
        # Structure only: what the hook omits enters the programs as data.
        return fields_except(self, "parameters", "measured_states", "state_limits", "name", "key")

    def default_params(self) -> dict[str, float]:
        return {k: p.value for k, p in self.parameters.items()}

    def with_parameters(self, parameters: Mapping[str, float | Parameter]) -> Model:
        """A copy with some parameters replaced: start value, or a :class:`Parameter`."""
        params = dict(self.parameters)
        for k, v in parameters.items():
            if k not in params:
                raise ValueError(f"parameters: {k!r} is not a parameter of model {self.name!r}")
            params[k] = _as_parameter(k, v)
        new = copy.copy(self)
        object.__setattr__(new, "parameters", params)  # frozen module: only this field changes
        return new

    def measurement_channel(self, state: str) -> str:
        """The maneuver channel that measures ``state`` (by default, its own name)."""
        return self.measured_states.get(state, state)

    # KO as data costs this model nothing extra, so it needs no coupled shortcut.
    cheap_coupling = False

    def derivative(self, x, y, u, p, KO=None):
        """x' = f(KO∘x + KOI∘y, u, p): row i of f at state i's own mixed vector.

        ``KO`` is the (n_states, n_states) 0/1 array of the coupling (data, not
        structure: one compiled program serves every coupling); None is coupled.
        Row i of KO says which integrated states state i's equation sees; the
        others are the measured ones (KOI = 1 - KO).  Row i evaluates only the
        equations behind its own value (:mod:`ped_jax._model._rows`): for a model written
        row by row this costs about one evaluation of f, in program and in time.
        """
        if KO is None:
            return self.state_fn(x, u, p)
        return decoupled_rows(self.state_fn, x, y, u, p, KO)

    def _check_shapes(self) -> None:
        nx, nu, ny = len(self.states), len(self.inputs), len(self.outputs)
        # A model rebuilt with the same equations and names passed this check before: its two
        # traces (1.0 of the HFB-320 model's 2.1 ms construction, measured) are skipped.  Keyed by the
        # functions' fingerprint, never the user's key: the key does not vouch for the shapes.
        seen = (fingerprint((self.state_fn, self.output_fn)), self.states, self.inputs, self.outputs,
                tuple(self.parameters))
        if seen in _SHAPES_CHECKED:
            return
        x = jax.ShapeDtypeStruct((nx,), jnp.float64)
        u = jax.ShapeDtypeStruct((nu,), jnp.float64)
        p = {k: jax.ShapeDtypeStruct((), jnp.float64) for k in self.parameters}
        for field, fn, n in (("state_fn", self.state_fn, nx), ("output_fn", self.output_fn, ny)):
            what = "states" if field == "state_fn" else "outputs"
            out = _trace(field, fn, x, u, p)
            if not isinstance(out, jax.ShapeDtypeStruct):
                kind = "None" if out is None else type(out).__name__
                raise TypeError(f"{field}: must return a JAX array of shape ({n},) for the {n} {what}, "
                                f"got {kind} (use jnp.stack or jnp.array)")
            if out.shape != (n,):
                raise ValueError(
                    f"{field}: returns shape {out.shape}, expected ({n},) for the {n} {what}"
                )
            if jnp.issubdtype(out.dtype, jnp.complexfloating):
                raise TypeError(f"{field}: returns complex values ({out.dtype}); the model must be real")
        with _SHAPES_LOCK:  # the demo builds models in two threads
            _SHAPES_CHECKED[seen] = None
            while len(_SHAPES_CHECKED) > _SHAPES_CHECKED_MAX:
                del _SHAPES_CHECKED[next(iter(_SHAPES_CHECKED))]


# Structures whose shapes passed Model._check_shapes, oldest first (bounded: a fingerprint
# that fell back to identity keeps its objects alive).
_SHAPES_CHECKED: dict = {}
_SHAPES_CHECKED_MAX = 256
_SHAPES_LOCK = threading.Lock()


class _ModelFunctionError(ValueError):
    """An error already worded for the user, raised while a model function is traced."""


def _by_state(field: str, mapping, states) -> dict:
    if mapping is None:
        return {}
    if not isinstance(mapping, Mapping):
        raise TypeError(f"{field}: expected a mapping state name -> value, got {type(mapping).__name__}")
    for s in mapping:
        if s not in states:
            raise ValueError(f"{field}: unknown state {s!r}; states are {list(states)}")
    return dict(mapping)


def _trace(field: str, fn, x, u, p):
    """The output shape of ``fn(x, u, p)``; errors in the user's function say which one and why."""
    try:
        return jax.eval_shape(fn, x, u, p)
    except _ModelFunctionError as err:
        raise ValueError(str(err)) from None
    except KeyError as err:
        raise ValueError(f"{field}: uses parameter {err} which is not in parameters") from None
    except jax.errors.TracerArrayConversionError:
        raise TypeError(f"{field}: must be pure JAX: it converts a traced value to a NumPy array "
                        "(use jax.numpy, not numpy, on x, u and p)") from None
    except jax.errors.ConcretizationTypeError:
        raise TypeError(f"{field}: must be traceable by JAX: it needs a concrete value of a traced x, u "
                        "or p (a Python if/while/bool()/int() on it?); use jnp.where or jax.lax.cond") from None
    except Exception as err:  # noqa: BLE001  (user code: say where it failed)
        msg = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise ValueError(
            f"{field}: failed when called as {field}(x, u, p) with x of shape {x.shape}, u of shape "
            f"{u.shape} and p the parameters {list(p)}: {type(err).__name__}: {msg}"
        ) from None


_Entry = float | int | str


def _matrix_fn(field: str, spec, shape: tuple[int, int], params: Sequence[str]):
    """A function p -> matrix, from a callable or nested entries (numbers / names)."""
    if spec is None:
        return None
    size = f"{shape[0]}x{shape[1]}"
    if callable(spec):
        return _matrix_call(field, spec, shape)
    rows = _rows(field, spec, size)
    if len(rows) != shape[0] or any(len(r) != shape[1] for r in rows):
        raise ValueError(f"{field}: expected a {size} matrix of numbers or names")
    for i, r in enumerate(rows):
        for j, e in enumerate(r):
            if isinstance(e, str):
                if (e[1:] if e.startswith("-") else e) not in params:
                    raise ValueError(f"{field}: entry {e!r} is not a parameter name")
            else:
                r[j] = real_number(f"{field}[{i}][{j}]", e)

    def build(p):
        def val(e):
            if isinstance(e, str):
                return -p[e[1:]] if e.startswith("-") else p[e]
            return jnp.float64(e)

        return jnp.stack([jnp.stack([jnp.asarray(val(e), jnp.float64) for e in r]) for r in rows])

    return build


def _rows(field: str, spec, size: str) -> list[list]:
    def iterable(v):
        return not isinstance(v, (str, bytes)) and isinstance(v, Iterable)

    if not iterable(spec) or not all(iterable(r) for r in spec):
        raise TypeError(f"{field}: expected a {size} matrix (nested lists of numbers or parameter names) "
                        f"or a callable p -> matrix, got {spec!r}")
    return [list(r) for r in spec]


def _matrix_call(field: str, spec, shape: tuple[int, int]):
    def call(p):
        out = spec(p)
        try:
            m = jnp.asarray(out)
        except (TypeError, ValueError):
            m = None
        if m is None or jnp.iscomplexobj(m):
            got = type(out).__name__ if m is None else "complex values"
            raise _ModelFunctionError(f"{field}: the callable must return a real {shape[0]}x{shape[1]} "
                                      f"array, got {got}")
        if m.size != shape[0] * shape[1]:
            raise _ModelFunctionError(f"{field}: the callable returns shape {m.shape} ({m.size} entries), "
                                      f"expected a {shape[0]}x{shape[1]} matrix")
        return m.astype(jnp.float64).reshape(shape)

    return call


class LinearModel(Model):
    """The paper's linear model ``x' = F(p)x + G(p)u``, ``y = H(p)x + D(p)u``.

    ``F, G, H, D`` are callables ``p -> matrix`` or nested lists whose entries are
    numbers or parameter names (``"-Mq"`` for a negated parameter).  ``H`` defaults
    to picking the states named in ``outputs``; ``D`` defaults to zero.  With
    decoupling the state matrix becomes F∘KO and F∘KOI acts on the measurements.
    """

    F: Callable = eqx.field(static=True)
    G: Callable | None = eqx.field(static=True)
    H: Callable = eqx.field(static=True)
    D: Callable | None = eqx.field(static=True)

    def __init__(
        self,
        states: Sequence[str],
        inputs: Sequence[str],
        outputs: Sequence[str],
        parameters: Mapping[str, float | Parameter],
        F,
        G=None,
        H=None,
        D=None,
        measured_states: Mapping[str, str] | None = None,
        state_limits: Mapping[str, float] | None = None,
        name: str = "linear model",
        key: Any = None,
    ):
        states = _names("states", states)
        inputs = _names("inputs", inputs, allow_empty=True)
        outputs = _names("outputs", outputs)
        if not isinstance(parameters, Mapping):
            raise TypeError("parameters: expected a mapping name -> value or Parameter")
        names = tuple(parameters)
        nx, nu, ny = len(states), len(inputs), len(outputs)
        self.F = _matrix_fn("F", F, (nx, nx), names)
        self.G = _matrix_fn("G", G, (nx, nu), names) if nu else None
        if H is None:
            unknown = [o for o in outputs if o not in states]
            if unknown:
                raise ValueError(f"H: outputs {unknown} are not states, so H must be given")
            sel = np.zeros((ny, nx))
            for k, o in enumerate(outputs):
                sel[k, states.index(o)] = 1.0
            self.H = lambda p: jnp.asarray(sel)
        else:
            self.H = _matrix_fn("H", H, (ny, nx), names)
        self.D = _matrix_fn("D", D, (ny, nu), names) if (D is not None and nu) else None

        F_, G_, H_, D_ = self.F, self.G, self.H, self.D  # closures over these, not self

        def state_fn(x, u, p):
            xdot = F_(p) @ x
            return xdot + G_(p) @ u if G_ is not None else xdot

        def output_fn(x, u, p):
            y = H_(p) @ x
            return y + D_(p) @ u if D_ is not None else y

        super().__init__(
            states, inputs, outputs, state_fn, output_fn, parameters,
            measured_states, state_limits, name, key,
        )

    def matrices(self, params: Mapping[str, float] | None = None):
        """(F, G, H, D) as numpy arrays at ``params`` (default: the start values)."""
        p = {**self.default_params(), **dict(params or {})}
        p = {k: jnp.float64(v) for k, v in p.items()}
        nx, nu, ny = len(self.states), len(self.inputs), len(self.outputs)
        G = self.G(p) if self.G is not None else jnp.zeros((nx, nu))
        D = self.D(p) if self.D is not None else jnp.zeros((ny, nu))
        return tuple(np.asarray(m) for m in (self.F(p), G, self.H(p), D))

    cheap_coupling = True

    def derivative(self, x, y, u, p, KO=None):
        """F∘KO x + F∘KOI y + G u (the paper's Eq. 3)."""
        if KO is None:
            return self.state_fn(x, u, p)
        F = self.F(p)
        xdot = (F * KO) @ x + (F * (1.0 - KO)) @ y
        return xdot + self.G(p) @ u if self.G is not None else xdot
