"""Per-maneuver parameters: initial states and biases, free or fixed.

Each maneuver has its own ``x0_<state>`` (initial state), ``bias_<output>``
(added to an output: a sensor offset) and ``dot_bias_<state>`` (added to a state's
equation, the derivative: a trim error).  Their qualified names are ``name[maneuver]``.

The three kinds differ in their first letters (``x0_``, ``bias_``, ``dot_bias_``), so
no two per-maneuver parameters can have one name, whatever the states and outputs are
called: a channel name may be any string, so a scheme that puts the distinction after
the channel's name cannot promise that.  Before, a state's bias was ``bias_<state>_dot``,
and output ``q_dot``'s bias and state ``q``'s were both ``bias_q_dot``; a start or fixed
value given by the old name is refused with the new one (:func:`_check_old_names`), and
:meth:`ped_jax.EstimationResult.from_json` renames them in documents written before.  A
model parameter named like a per-maneuver one is refused (:func:`_check_clashes`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from .._data._maneuver import Maneuver, real_number
from .._model._model import Model
from ._problem import ManeuverData


def qualified(name: str, maneuver: str) -> str:
    return f"{name}[{maneuver}]"


def state_bias_name(state: str) -> str:
    """The per-maneuver bias of ``state``'s equation: ``dot_bias_<state>`` (see the module's docstring)."""
    return f"dot_bias_{state}"


def old_state_bias(name: str, states: Sequence[str]) -> str | None:
    """The state whose equation's bias ``name`` (plain or qualified) named before, ``bias_<state>_dot``;
    None if it is no such name."""
    base = name.split("[", 1)[0] if name.endswith("]") else name
    if base.startswith("bias_") and base.endswith("_dot") and base[5:-4] in states:
        return base[5:-4]
    return None


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where each maneuver's parameters sit in the free-parameter vector."""

    free: tuple[str, ...]  # qualified names, in theta order after the model's
    start: np.ndarray
    scale: np.ndarray
    values: dict[str, dict[str, float]]  # maneuver -> unqualified name -> start value
    names: tuple[str, ...]  # every unqualified per-maneuver parameter name


def _spec(field: str, spec, allowed: Sequence[str], what: str) -> dict[str, float | None]:
    if spec is None:
        return {}
    if isinstance(spec, str):
        spec = [spec]
    items = spec.items() if isinstance(spec, Mapping) else ((k, None) for k in spec)
    out = {}
    for k, v in items:
        if k not in allowed:
            raise ValueError(f"{field}: {k!r} is not {what}; they are {list(allowed)}")
        out[k] = None if v is None else real_number(f"{field}[{k!r}]", v)
    return out


def layout(
    model: Model,
    maneuvers: Sequence[Maneuver],
    data: list[ManeuverData],
    offset: int,
    initial_states=None,
    output_biases=None,
    state_biases=None,
    start: Mapping[str, float] | None = None,
    fixed: Sequence[str] = (),
) -> tuple[Layout, list[ManeuverData], set[str]]:
    """Place the per-maneuver parameters; returns the layout, updated data, used names.

    ``start`` and ``fixed`` may name a per-maneuver parameter unqualified (every
    maneuver) or qualified (one maneuver).
    """
    x0s = _spec("initial_states", initial_states, model.states, "a state")
    obs = _spec("output_biases", output_biases, model.outputs, "an output")
    sbs = _spec("state_biases", state_biases, model.states, "a state")
    start = dict(start or {})
    fixed = set(fixed)
    created = ([(f"x0_{s}", "initial_states", s) for s in x0s] + [(f"bias_{o}", "output_biases", o) for o in obs]
               + [(state_bias_name(s), "state_biases", s) for s in sbs])
    _check_clashes(model, created)
    _check_old_names(model, sbs, obs, start, fixed)
    names = [n for n, _, _ in created]
    if names:
        dup = sorted({m.name for m in maneuvers if [n.name for n in maneuvers].count(m.name) > 1})
        if dup:
            raise ValueError(f"maneuvers: names must be unique for per-maneuver parameters, {dup} repeat")
    used: set[str] = set()
    free, st, sc, values, out = [], [], [], {}, []
    nx, ny = len(model.states), len(model.outputs)
    for m, d in zip(maneuvers, data):
        x0, x0_idx = np.array(d.x0), np.full(nx, -1)
        ob, ob_idx = np.zeros(ny), np.full(ny, -1)
        sb, sb_idx = np.zeros(nx), np.full(nx, -1)
        vals = {}
        Z, Y = np.asarray(d.Z), np.asarray(d.Y)
        T = float(d.h) * max(Z.shape[0] - 1, 1)
        entries = (
            [(f"x0_{s}", x0, x0_idx, model.states.index(s), x0[model.states.index(s)] if v is None else v,
              _rms(Y[:, model.states.index(s)])) for s, v in x0s.items()]
            + [(f"bias_{o}", ob, ob_idx, model.outputs.index(o), 0.0 if v is None else v,
                _rms(Z[:, model.outputs.index(o)])) for o, v in obs.items()]
            + [(state_bias_name(s), sb, sb_idx, model.states.index(s), 0.0 if v is None else v,
                _rms(Y[:, model.states.index(s)]) / T) for s, v in sbs.items()]
        )
        for name, base, idx, i, default, scale in entries:
            q = qualified(name, m.name)
            value = start.get(q, start.get(name, default))
            used |= {q, name} & (set(start) | fixed)
            vals[name] = float(value)
            if q in fixed or name in fixed:
                base[i] = value
            else:
                idx[i] = offset + len(free)
                free.append(q)
                st.append(value)
                sc.append(scale)
        values[m.name] = vals
        if not entries:  # nothing per maneuver: the data stand as they are
            out.append(d)
            continue
        out.append(dataclasses.replace(
            d, x0=x0, x0_idx=x0_idx, out_bias=ob, out_bias_idx=ob_idx, state_bias=sb, state_bias_idx=sb_idx,
        ))
    lay = Layout(tuple(free), np.array(st, dtype=np.float64), np.array(sc, dtype=np.float64),
                 values, tuple(names))
    return lay, out, used


def _check_clashes(model: Model, created) -> None:
    """A model parameter named like a per-maneuver one would make start/fixed ambiguous.  (Two
    per-maneuver ones cannot share a name: their prefixes differ, see the module's docstring.)"""
    for name, field, target in created:
        if name in model.parameters:
            raise ValueError(
                f"{field}: {target!r} creates the per-maneuver parameter {name!r}, but model "
                f"{model.name!r} has a parameter {name!r} too; rename the model parameter"
            )


def _check_old_names(model: Model, sbs, obs, start, fixed) -> None:
    """A start or fixed name of a state bias as it was named before (``bias_q_dot``) says its new name,
    unless it names an output's bias (output ``q_dot``) or a model parameter."""
    for field, keys in (("start", start), ("fixed", fixed)):
        for key in keys:
            base = key.split("[", 1)[0] if key.endswith("]") else key
            state = old_state_bias(key, model.states)
            if state is None or base in model.parameters or base[5:] in obs:
                continue
            new = state_bias_name(state) + key[len(base):]
            hint = "" if state in sbs else f" (with state_biases=[{state!r}])"
            raise ValueError(f"{field}: {key!r} is the old name of the bias of state {state!r}'s equation; "
                             f"it is now {new!r}{hint}")


def _rms(v: np.ndarray) -> float:
    return max(float(np.sqrt(np.mean(v * v))), 1e-6)
