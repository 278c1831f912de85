"""Models: named states, inputs, outputs and parameters around pure JAX functions."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._types import InputVector, Params, StateVector


class Parameter(eqx.Module):
    """A named model parameter: a start value, free or fixed, with optional bounds."""

    value: float = eqx.field(static=True)
    free: bool = eqx.field(default=True, static=True)
    bounds: tuple[float, float] = eqx.field(default=(-math.inf, math.inf), static=True)

    def __check_init__(self):
        lo, hi = self.bounds
        if not math.isfinite(self.value):
            raise ValueError(f"parameter value {self.value!r} is not finite")
        if not lo < hi:
            raise ValueError(f"parameter bounds {self.bounds} need lower < upper")
        if not lo < self.value < hi:
            raise ValueError(f"parameter value {self.value} is not inside its bounds {self.bounds}")


def _as_parameter(name: str, spec) -> Parameter:
    try:
        if isinstance(spec, Parameter):
            return spec
        if isinstance(spec, (tuple, list)) and len(spec) == 2 and isinstance(spec[1], (tuple, list)):
            return Parameter(float(spec[0]), True, (float(spec[1][0]), float(spec[1][1])))
        return Parameter(float(spec))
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
        ms = dict(measured_states or {})
        for s, ch in ms.items():
            if s not in self.states:
                raise ValueError(f"measured_states: unknown state {s!r}; states are {list(self.states)}")
            if not isinstance(ch, str):
                raise TypeError(f"measured_states[{s!r}]: channel name must be a string")
        self.measured_states = ms
        lim = {}
        for s, v in dict(state_limits or {}).items():
            if s not in self.states:
                raise ValueError(f"state_limits: unknown state {s!r}; states are {list(self.states)}")
            if not float(v) > 0:
                raise ValueError(f"state_limits[{s!r}]: must be > 0, got {v}")
            lim[s] = float(v)
        self.state_limits = lim
        self.name = str(name)
        self._check_shapes()

    # -- structure -----------------------------------------------------------------
    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(self.parameters)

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

    def derivative(self, x, y, u, p, masks: np.ndarray | None):
        """x' = f(KO∘x + KOI∘y, u, p), evaluated once per coupling group.

        ``masks`` is the (n_groups, n_states) group membership (None: coupled).
        """
        if masks is None or masks.shape[0] == 1:
            return self.state_fn(x, u, p)
        m = jnp.asarray(masks)
        mixed = jnp.where(m > 0, x, y)
        rows = jax.vmap(lambda xm: jnp.asarray(self.state_fn(xm, u, p)))(mixed)
        return jnp.sum(m * rows, axis=0)

    def _check_shapes(self) -> None:
        nx, nu, ny = len(self.states), len(self.inputs), len(self.outputs)
        x = jax.ShapeDtypeStruct((nx,), jnp.float64)
        u = jax.ShapeDtypeStruct((nu,), jnp.float64)
        p = {k: jax.ShapeDtypeStruct((), jnp.float64) for k in self.parameters}
        for field, fn, n in (("state_fn", self.state_fn, nx), ("output_fn", self.output_fn, ny)):
            try:
                out = jax.eval_shape(lambda x, u, p: jnp.asarray(fn(x, u, p)), x, u, p)
            except KeyError as err:
                raise ValueError(f"{field}: uses parameter {err} which is not in parameters") from None
            if out.shape != (n,):
                what = "states" if field == "state_fn" else "outputs"
                raise ValueError(
                    f"{field}: returns shape {out.shape}, expected ({n},) for the {n} {what}"
                )


_Entry = float | int | str


def _matrix_fn(field: str, spec, shape: tuple[int, int], params: Sequence[str]):
    """A function p -> matrix, from a callable or nested entries (numbers / names)."""
    if spec is None:
        return None
    if callable(spec):
        return lambda p: jnp.asarray(spec(p), dtype=jnp.float64).reshape(shape)
    rows = [list(r) for r in spec]
    if len(rows) != shape[0] or any(len(r) != shape[1] for r in rows):
        raise ValueError(f"{field}: expected a {shape[0]}x{shape[1]} matrix of numbers or names")
    for r in rows:
        for e in r:
            if isinstance(e, str) and e.lstrip("-") not in params:
                raise ValueError(f"{field}: entry {e!r} is not a parameter name")

    def build(p):
        def val(e):
            if isinstance(e, str):
                return -p[e[1:]] if e.startswith("-") else p[e]
            return jnp.float64(e)

        return jnp.stack([jnp.stack([jnp.asarray(val(e), jnp.float64) for e in r]) for r in rows])

    return build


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
    ):
        states = _names("states", states)
        inputs = _names("inputs", inputs, allow_empty=True)
        outputs = _names("outputs", outputs)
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

        def state_fn(x, u, p):
            xdot = self.F(p) @ x
            return xdot + self.G(p) @ u if self.G is not None else xdot

        def output_fn(x, u, p):
            y = self.H(p) @ x
            return y + self.D(p) @ u if self.D is not None else y

        super().__init__(
            states, inputs, outputs, state_fn, output_fn, parameters,
            measured_states, state_limits, name,
        )

    def matrices(self, params: Mapping[str, float] | None = None):
        """(F, G, H, D) as numpy arrays at ``params`` (default: the start values)."""
        p = {**self.default_params(), **dict(params or {})}
        p = {k: jnp.float64(v) for k, v in p.items()}
        nx, nu, ny = len(self.states), len(self.inputs), len(self.outputs)
        G = self.G(p) if self.G is not None else jnp.zeros((nx, nu))
        D = self.D(p) if self.D is not None else jnp.zeros((ny, nu))
        return tuple(np.asarray(m) for m in (self.F(p), G, self.H(p), D))

    def derivative(self, x, y, u, p, masks: np.ndarray | None):
        """F∘KO x + F∘KOI y + G u (the paper's Eq. 3)."""
        if masks is None or masks.shape[0] == 1:
            return self.state_fn(x, u, p)
        KO = jnp.asarray(masks.T @ masks)
        F = self.F(p)
        xdot = (F * KO) @ x + (F * (1.0 - KO)) @ y
        return xdot + self.G(p) @ u if self.G is not None else xdot
