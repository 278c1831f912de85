"""The checks of :func:`ped_jax.inputs.design`'s arguments, each error naming its field."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from .._data._maneuver import real_number
from .._model._model import Model
from ._family import Multisines, Steps
from ._information import CRITERIA
from ._run import Request


def _positive(field: str, value) -> float:
    x = real_number(field, value)
    if not x > 0:
        raise ValueError(f"{field}: must be > 0, got {x:g}")
    return x


def needed(field: str, value, why: str) -> float:
    if value is None:
        raise ValueError(f"{field}: {why}")
    return _positive(field, value)


def design_inputs(model, inputs, closed_loop) -> tuple[str, ...]:
    """The designed inputs' names: model inputs, or with a closed loop the loop's own."""
    if not isinstance(model, Model):
        raise TypeError(f"model: expected a ped_jax.Model, got {type(model).__name__}")
    if closed_loop is not None:
        if not callable(closed_loop):
            raise TypeError("closed_loop: expected a function closed_loop(v, p) -> (U, X)")
        if inputs is None or isinstance(inputs, str) or not len(inputs):
            raise ValueError("inputs: with closed_loop, name the loop's inputs, e.g. inputs=('stick',)")
        return check_names("inputs", [str(n) for n in inputs], None, "input")
    names = tuple(model.inputs) if inputs is None else inputs
    if isinstance(names, str) or not len(names):
        raise ValueError(f"inputs: expected a sequence of model input names, got {inputs!r}")
    return check_names("inputs", names, model.inputs, "input")


def timing(dt, duration, t_start, period) -> tuple[np.ndarray, float, float]:
    """The samples 0, dt, ... duration, the input's start and its period T."""
    h, total = _positive("dt", dt), _positive("duration", duration)
    t = np.arange(math.floor(total / h + 1e-9) + 1) * h
    if t.size < 3:
        raise ValueError(f"duration: {total:g} s holds fewer than 3 samples of dt = {h:g} s")
    t0 = real_number("t_start", t_start)
    if t0 < 0:
        raise ValueError(f"t_start: must be >= 0, got {t0:g}")
    T = total - 2 * t0 if period is None else _positive("period", period)
    if T <= 0 or t0 + T > t[-1] + 1e-9 * total:
        raise ValueError(f"period: the input (from t_start = {t0:g} s for {T:g} s) does not fit in the "
                         f"record of {t[-1]:g} s")
    return t, t0, T


def family(name: str, n: int, peak, f_min, f_max, step, T: float, dt: float, t0: float, deal: Callable):
    """The family's structure and the band's upper frequency (for the comparison multisine).

    ``deal`` is :func:`ped_jax.inputs._multisine_args`: the harmonics of the band, dealt to the
    inputs in turn, as the comparison multisine gets them."""
    m = len(peak)
    if name == "multisine":
        f_hi = needed("f_max", f_max, "the multisine family needs its band's upper frequency")
        _, _, _, _, k0, N, harmonics = deal(m, list(peak), f_min, f_hi, T, dt, t0)
        return Multisines(n, k0, N, tuple(tuple(int(x) for x in k) for k in harmonics)), f_hi
    if name == "steps":
        width = needed("step", step, "the steps family needs its switching time")
        per = round(width / dt)
        if per < 1 or abs(per * dt - width) > 1e-6 * width:
            raise ValueError(f"step: must be a whole number of samples dt = {dt:g} s, got {width / dt:.6g}")
        n_steps = int(math.floor(T / width + 1e-9))
        if n_steps < 1:
            raise ValueError(f"step: {width:g} s is longer than the input's period {T:g} s")
        f_hi = min(0.5 / width, 0.49 / dt) if f_max is None else _positive("f_max", f_max)
        return Steps(n, round(t0 / dt), per, n_steps, m), f_hi
    raise ValueError(f"family: {name!r} is not 'multisine' or 'steps'")


def per_input(field: str, value, names) -> np.ndarray:
    """One positive value per input: from one value, a sequence or a mapping by name."""
    if isinstance(value, Mapping):
        missing = [n for n in names if n not in value]
        extra = [n for n in value if n not in names]
        if missing or extra:
            raise ValueError(f"{field}: expected one value for each of {list(names)}; missing {missing}, "
                             f"unknown {extra}")
        vals = [value[n] for n in names]
    elif np.ndim(value) == 0:
        vals = [value] * len(names)
    else:
        vals = list(value)
        if len(vals) != len(names):
            raise ValueError(f"{field}: expected one value or {len(names)} (one per input), got {len(vals)}")
    return np.array([_positive(f"{field}[{n!r}]", v) for n, v in zip(names, vals)])


def check_names(field: str, names, allowed, what: str) -> tuple[str, ...]:
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise TypeError(f"{field}: expected a sequence of {what} names, got {names!r}")
    bad = [] if allowed is None else [n for n in names if n not in allowed]
    if bad:
        raise ValueError(f"{field}: {bad} are not {what}s of the model; they are {list(allowed)}")
    if len(set(names)) != len(names):
        raise ValueError(f"{field}: duplicate names in {list(names)}")
    return tuple(names)


def positive_map(field: str, mapping, allowed, what: str) -> dict[str, float]:
    if mapping is None:
        return {}
    if not isinstance(mapping, Mapping):
        raise TypeError(f"{field}: expected a mapping {what} -> value, got {type(mapping).__name__}")
    check_names(field, list(mapping), allowed, what)
    return {k: _positive(f"{field}[{k!r}]", v) for k, v in mapping.items()}


def values(field: str, mapping, allowed) -> dict[str, float]:
    if mapping is None:
        return {}
    if not isinstance(mapping, Mapping):
        raise TypeError(f"{field}: expected a mapping name -> value, got {type(mapping).__name__}")
    bad = [k for k in mapping if k not in allowed]
    if bad:
        raise ValueError(f"{field}: {bad} are not among {list(allowed)}")
    return {k: real_number(f"{field}[{k!r}]", v) for k, v in mapping.items()}


def count(field: str, value) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{field}: expected a whole number >= 1, got {value!r}")
    return int(value)


def request(model: Model, parameters, *, noise, t, family, names, peak, rms, excursions, criterion, targets,
            weights, coupling, closed_loop, initial_state, base_inputs, integrator, starts, seed, max_steps,
            t_start, period, comparisons) -> Request:
    """The checked :class:`Request` of a design."""
    free = tuple(n for n, p in model.parameters.items() if p.free) if parameters is None else parameters
    free = check_names("parameters", free, model.parameter_names, "parameter")
    if not free:
        raise ValueError("parameters: no parameter to design for (the model has no free one)")
    noise = positive_map("noise", noise, model.outputs, "output")
    missing = [o for o in model.outputs if o not in noise]
    if missing:
        raise ValueError(f"noise: no std for the outputs {missing}; give one for every model output")
    targets = free if targets is None else check_names("targets", targets, free, "estimated parameter")
    if criterion not in CRITERIA:
        raise ValueError(f"criterion: {criterion!r} is not one of {list(CRITERIA)}")
    values_now = model.default_params()
    if criterion in ("worst", "A"):
        zero = [n for n in targets if values_now[n] == 0.0]
        if zero:
            raise ValueError(f"targets: {zero} have the prior value 0, so no relative CR bound; leave them "
                             "out of targets (or use criterion='D')")
    return Request(
        model=model, parameters=free, noise=noise, t=t, family=family, input_names=names, peak=peak,
        rms=None if rms is None else per_input("rms", rms, names),
        excursions=positive_map("excursions", excursions, model.states, "state"), criterion=criterion,
        targets=targets, weights=positive_map("weights", weights, free, "estimated parameter"),
        coupling=coupling, closed_loop=closed_loop, initial_state=values("initial_state", initial_state, model.states),
        base_inputs=values("base_inputs", base_inputs, model.inputs), integrator=integrator,
        starts=count("starts", starts), seed=count("seed", seed) if seed else 0, max_steps=count("max_steps", max_steps),
        t_start=t_start, period=period, comparisons=comparisons)
