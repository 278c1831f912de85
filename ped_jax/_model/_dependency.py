"""Which parameters, states and inputs can reach which state equations: read off the program.

``state_fn`` is traced once to a jaxpr (``jax.make_jaxpr``, abstract float64 arguments)
and the sets of *sources* (state j, input j, parameter k) are pushed forward through its
equations, one set per array element.  No point is probed, so a parameter whose effect
vanishes almost everywhere (``k * max(x - 10, 0)``) is still found.

Every variable carries an :class:`_Info`: a boolean ``deps`` array of its shape plus a
trailing sources axis, a ``zero`` mask of the elements that are exactly 0 whatever the
sources (so that ``F @ x`` with a constant 0 in F does not depend on that state), and the
concrete ``value`` when it is computed from constants alone (indices, constant matrices).

The analysis is *conservative*: it may report a dependency that does not exist, never
miss one.  A primitive without an exact rule makes each of its outputs depend on
everything that its inputs depend on.  One convention: a product with an exact constant
zero depends on neither factor (as for derivatives; ``0 * inf`` is ignored).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jc


@dataclasses.dataclass(frozen=True, eq=False)
class Dependencies:
    """Which sources can affect which state equations (read-only boolean numpy arrays).

    Row i is the equation of ``xdot[i]``.
    """

    params: np.ndarray
    """(n_states, n_parameters): parameter k can affect ``xdot[i]``."""
    states: np.ndarray
    """(n_states, n_states): ``x[j]`` can affect ``xdot[i]``."""
    inputs: np.ndarray
    """(n_states, n_inputs): ``u[j]`` can affect ``xdot[i]``."""


def state_dependencies(
    state_fn: Callable, n_states: int, n_inputs: int, parameter_names: Sequence[str]
) -> Dependencies:
    """The dependency structure of ``xdot = state_fn(x, u, p)``, from its jaxpr.

    Arguments:
        state_fn: ``state_fn(x, u, p) -> xdot``, pure JAX; ``x`` and ``u`` float64 1-D
            arrays, ``p`` a dict name -> float64 scalar.
        n_states: the length of ``x`` (and of ``xdot``).
        n_inputs: the length of ``u`` (may be 0).
        parameter_names: the keys of ``p``, in the order of the ``params`` columns.

    Returns:
        A :class:`Dependencies`.  Conservative: an entry may be True although the
        source has no effect, never False where it has one.

    Raises:
        ValueError: ``state_fn`` does not return ``n_states`` values.
    """
    names = tuple(parameter_names)
    nx, nu, n_p = int(n_states), int(n_inputs), len(names)

    def flat(x, u, *values):
        return jnp.asarray(state_fn(x, u, dict(zip(names, values))))

    f64 = jnp.float64
    closed = jax.make_jaxpr(flat)(
        jax.ShapeDtypeStruct((nx,), f64),
        jax.ShapeDtypeStruct((nu,), f64),
        *(jax.ShapeDtypeStruct((), f64) for _ in names),
    )
    shape = tuple(closed.out_avals[0].shape)
    if shape != (nx,):
        raise ValueError(f"state_fn: returns shape {shape}, expected ({nx},) for the {nx} states")
    n = nx + nu + n_p  # the sources: states, then inputs, then parameters
    eye = np.eye(n, dtype=bool)
    args = [_info(eye[:nx], np.zeros(nx, bool)), _info(eye[nx:nx + nu], np.zeros(nu, bool))]
    args += [_info(eye[nx + nu + k], np.zeros((), bool)) for k in range(n_p)]
    with jax.ensure_compile_time_eval():  # the rules run primitives eagerly, even under a trace
        (out,) = _analyse(closed.jaxpr, closed.consts, args, n)

    def part(lo, hi):
        a = np.array(out.deps[:, lo:hi], dtype=bool)
        a.setflags(write=False)
        return a

    return Dependencies(params=part(nx + nu, n), states=part(0, nx), inputs=part(nx, nx + nu))


# -- the abstract values --------------------------------------------------------------
class _Info(NamedTuple):
    deps: np.ndarray  # bool, shape + (n_sources,)
    zero: np.ndarray  # bool, shape: exactly 0 whatever the sources
    value: np.ndarray | None  # the concrete value, when computed from constants alone


def _info(deps, zero, value=None) -> _Info:
    zero = np.asarray(zero, dtype=bool)
    return _Info(np.asarray(deps, dtype=bool) & ~zero[..., None], zero, value)


def _constant(value, n: int, shape=()) -> _Info:
    try:
        value = np.asarray(value)
        zero = value == 0 if value.dtype.kind in "biufc" else np.zeros(value.shape, bool)
    except Exception:  # not a plain array (a PRNG key, a token): no value, no sources
        return _full(shape, np.zeros(n, bool))
    return _Info(np.zeros(value.shape + (n,), bool), np.asarray(zero, bool), value)


def _full(shape, row: np.ndarray) -> _Info:
    shape = tuple(shape)
    return _Info(np.broadcast_to(row, shape + row.shape), np.zeros(shape, bool), None)


def _union(infos: Sequence[_Info], n: int) -> np.ndarray:
    """(n,) bool: every source of any element of ``infos``."""
    row = np.zeros(n, bool)
    for i in infos:
        row = row | i.deps.reshape(-1, n).any(axis=0)
    return row


def _shape(var) -> tuple[int, ...]:
    return tuple(getattr(var.aval, "shape", ()))


# -- the driver -----------------------------------------------------------------------
def _analyse(jaxpr, consts, args: Sequence[_Info], n: int) -> list[_Info]:
    """Push ``args`` (one per invar) through ``jaxpr``; one :class:`_Info` per outvar."""
    env = {}

    def read(v):
        return _constant(v.val, n, _shape(v)) if isinstance(v, jc.Literal) else env[v]

    for v, c in zip(jaxpr.constvars, consts):
        env[v] = _constant(c, n, _shape(v))
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    for eqn in jaxpr.eqns:
        outs = _equation(eqn, [read(v) for v in eqn.invars], n)
        for v, o in zip(eqn.outvars, outs):
            if not isinstance(v, jc.DropVar):
                env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _equation(eqn, ins: list[_Info], n: int) -> list[_Info]:
    if not eqn.effects and all(i.value is not None for i in ins):
        folded = _fold(eqn, ins, n)
        if folded is not None:
            return folded
    rule = _RULES.get(eqn.primitive.name)
    outs = rule(eqn, ins, n) if rule is not None else None
    if outs is None:  # no exact rule applies: everything reaches everything
        row = _union(ins, n)
        outs = [_full(_shape(v), row) for v in eqn.outvars]
    return outs


def _bind(eqn, args, params) -> list:
    bind_params = eqn.primitive.get_bind_params(params)
    subfuns, bind_params = bind_params if isinstance(bind_params, tuple) else ((), bind_params)
    out = eqn.primitive.bind(*subfuns, *args, **bind_params)
    return list(out) if eqn.primitive.multiple_results else [out]


def _fold(eqn, ins, n) -> list[_Info] | None:
    """Constant folding: run the equation on the values (None where that fails)."""
    try:
        outs = _bind(eqn, [i.value for i in ins], eqn.params)
        return [_constant(np.asarray(o), n) for o in outs]
    except Exception:
        return None


# -- element-wise ---------------------------------------------------------------------
_UNARY = (
    "neg abs sign floor ceil round is_finite exp exp2 log log1p expm1 tanh logistic sin cos "
    "tan asin acos atan sinh cosh asinh acosh atanh sqrt rsqrt cbrt integer_pow square erf "
    "erfc erf_inv lgamma digamma not real imag conj convert_element_type reduce_precision "
    "copy copy_p population_count clz bessel_i0e bessel_i1e"
).split()
_NARY = (
    "add add_any sub mul div rem pow max min atan2 nextafter eq ne lt le gt ge eq_to lt_to "
    "le_to and or xor shift_left shift_right_logical shift_right_arithmetic complex igamma "
    "igammac igamma_grad_a random_gamma_grad polygamma zeta regularized_incomplete_beta clamp"
).split()
# f(0) == 0 exactly, for the rules that track exact zeros
_KEEPS_ZERO = set(
    "neg abs sign floor ceil round expm1 log1p tanh sin tan asin atan sinh asinh atanh sqrt "
    "cbrt square erf erf_inv real imag conj convert_element_type reduce_precision copy "
    "copy_p".split()
)


def _zero_of(eqn, zeros: list[np.ndarray], shape) -> np.ndarray:
    """The output elements that are exactly 0, given the inputs' exact zeros."""
    name = eqn.primitive.name
    if name in ("mul", "and"):
        return functools.reduce(np.logical_or, zeros)
    if name in ("add", "add_any", "sub", "max", "min", "or"):
        return functools.reduce(np.logical_and, zeros)
    if name == "select_n":
        return functools.reduce(np.logical_and, zeros[1:])
    if name in _KEEPS_ZERO or (name == "integer_pow" and eqn.params["y"] > 0):
        return zeros[0]
    return np.zeros(shape, bool)


def _elementwise(eqn, ins, n):
    """Output element e depends on element e of every (broadcast) operand."""
    shape = _shape(eqn.outvars[0])
    deps = functools.reduce(np.logical_or, [np.broadcast_to(i.deps, shape + (n,)) for i in ins])
    zeros = [np.broadcast_to(i.zero, shape) for i in ins]
    return [_info(deps, _zero_of(eqn, zeros, shape))]


def _select_n(eqn, ins, n):
    if ins[0].value is None:
        return _elementwise(eqn, ins, n)
    return _move(eqn, ins, n, range(1, len(ins)))


# -- data movement --------------------------------------------------------------------
def _move(eqn, ins, n, data):
    """Pure data movement: run the primitive on element ids to see where elements go.

    ``data`` are the positions of the operands whose elements move; the others (the
    indices) must be constants, else None.
    """
    data = set(data)
    if any(i.value is None for k, i in enumerate(ins) if k not in data):
        return None
    deps, zero, args, start = [np.zeros((1, n), bool)], [np.zeros(1, bool)], [], 1
    for k, i in enumerate(ins):
        if k not in data:
            args.append(i.value)
            continue
        size = i.zero.size
        args.append(np.arange(start, start + size, dtype=np.int64).reshape(i.zero.shape))
        deps.append(i.deps.reshape(size, n))
        zero.append(i.zero.reshape(size))
        start += size
    deps, zero = np.concatenate(deps), np.concatenate(zero)
    params = dict(eqn.params)
    if "fill_value" in params:
        params["fill_value"] = -1  # id 0 or below: a fill, no operand's element
    outs = []
    for ids in _bind(eqn, args, params):
        ids = np.asarray(ids)
        ids = np.where((ids > 0) & (ids < start), ids, 0)
        outs.append(_Info(deps[ids], zero[ids], None))
    return outs


def _move_all(eqn, ins, n):
    return _move(eqn, ins, n, range(len(ins)))


def _move_first(k: int):
    return lambda eqn, ins, n: _move(eqn, ins, n, range(k))


def _scatter(eqn, ins, n):
    """scatter (set), scatter-add, -mul, -min, -max with constant indices.

    A scatter-add of distinct powers of two, 62 updates at a time, tells which update
    elements land on each operand element, duplicates included.
    """
    operand, indices, updates = ins
    if indices.value is None:
        return None
    u, shape = updates.zero.size, operand.zero.shape
    hits = np.zeros((operand.zero.size, u), bool)
    for lo in range(0, u, 62):
        k = np.arange(u) - lo
        w = np.where((k >= 0) & (k < 62), np.int64(1) << np.clip(k, 0, 61), 0).astype(np.int64)
        s = lax.scatter_add(np.zeros(shape, np.int64), indices.value, w.reshape(updates.zero.shape),
                            eqn.params["dimension_numbers"], mode=eqn.params["mode"])
        bits = np.arange(min(62, u - lo))
        hits[:, lo:lo + 62] = (np.asarray(s).reshape(-1, 1) >> bits) & 1
    landed = (hits.astype(np.int64) @ updates.deps.reshape(u, n).astype(np.int64)) > 0
    hit = hits.any(axis=1)
    before, was_zero = operand.deps.reshape(-1, n), operand.zero.reshape(-1)
    if eqn.primitive.name == "scatter":  # duplicates: one of them wins, any may
        deps = np.where(hit[:, None], landed, before)
        zero = np.where(hit, ~(hits & ~updates.zero.reshape(1, u)).any(axis=1), was_zero)
    else:
        deps, zero = before | landed, np.zeros_like(was_zero)
    return [_info(deps.reshape(shape + (n,)), zero.reshape(shape))]


# -- reductions and contractions ------------------------------------------------------
def _reduce(eqn, ins, n):
    (i,) = ins
    axes = tuple(eqn.params["axes"])
    name = eqn.primitive.name
    empty = any(i.zero.shape[a] == 0 for a in axes)  # the max of nothing is -inf, not 0
    if name in ("reduce_sum", "reduce_or") or (name in ("reduce_max", "reduce_min") and not empty):
        zero = i.zero.all(axis=axes)
    elif name in ("reduce_prod", "reduce_and"):
        zero = i.zero.any(axis=axes)
    else:
        zero = np.zeros(_shape(eqn.outvars[0]), bool)
    return [_info(i.deps.any(axis=axes), zero)]


def _cumulative(eqn, ins, n):
    (i,) = ins
    axis, reverse = eqn.params["axis"], eqn.params["reverse"]
    deps = np.flip(i.deps, axis) if reverse else i.deps
    deps = np.logical_or.accumulate(deps, axis=axis)
    deps = np.flip(deps, axis) if reverse else deps
    return [_info(deps, np.zeros(i.zero.shape, bool))]


def _arrange(i: _Info, batch, contract, n):
    """deps (B, F, C, n) and zero (B, F, C): batch, free and contracting dims grouped."""
    shape = i.zero.shape
    free = [d for d in range(len(shape)) if d not in batch and d not in contract]
    order = [*batch, *free, *contract]
    sizes = [int(np.prod([shape[d] for d in ds], dtype=np.int64)) for ds in (batch, free, contract)]
    zero = i.zero.transpose(order).reshape(sizes)
    deps = i.deps.transpose(order + [len(shape)]).reshape(sizes + [n])
    return deps, zero, [shape[d] for d in free]


def _dot_general(eqn, ins, n):
    """Output (b, i, j) depends on lhs (b, i, c) and rhs (b, c, j) for every c, except
    the terms where either factor is an exact zero."""
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    lhs, rhs = ins
    a, za, free_a = _arrange(lhs, tuple(lb), tuple(lc), n)
    b, zb, free_b = _arrange(rhs, tuple(rb), tuple(rc), n)
    live = ~(za[:, :, None, :] | zb[:, None, :, :])  # (B, I, J, C)
    w = live.astype(np.int64)
    deps = (np.einsum("bijc,bics->bijs", w, a.astype(np.int64))
            + np.einsum("bijc,bjcs->bijs", w, b.astype(np.int64))) > 0
    shape = [lhs.zero.shape[d] for d in lb] + free_a + free_b
    zero = ~live.any(axis=-1)
    return [_info(deps.reshape(shape + [n]), zero.reshape(shape))]


# -- sub-jaxprs -----------------------------------------------------------------------
_CALLS = {
    "jit": "jaxpr", "pjit": "jaxpr", "closed_call": "call_jaxpr", "core_call": "call_jaxpr",
    "remat2": "jaxpr", "checkpoint": "jaxpr", "custom_jvp_call": "call_jaxpr",
    "custom_jvp_call_jaxpr": "fun_jaxpr", "custom_vjp_call": "call_jaxpr",
    "custom_vjp_call_jaxpr": "fun_jaxpr",
}


def _split_closed(j):
    return (j.jaxpr, j.consts) if isinstance(j, jc.ClosedJaxpr) else (j, ())


def _call(eqn, ins, n):
    """A call: the operands are the inner jaxpr's invars, one to one."""
    inner = eqn.params.get(_CALLS[eqn.primitive.name])
    if inner is None:
        return None
    jaxpr, consts = _split_closed(inner)
    if len(jaxpr.invars) != len(ins) or len(jaxpr.outvars) != len(eqn.outvars):
        return None
    return _analyse(jaxpr, consts, ins, n)


def _cond(eqn, ins, n):
    """Every branch, united; every output element also depends on the branch index."""
    index, ops = ins[0], ins[1:]
    per_branch = [_analyse(*_split_closed(b), ops, n) for b in eqn.params["branches"]]
    row = _union([index], n)
    outs = []
    for infos in zip(*per_branch):
        deps = functools.reduce(np.logical_or, [i.deps for i in infos]) | row
        outs.append(_info(deps, functools.reduce(np.logical_and, [i.zero for i in infos])))
    return outs


_RULES: dict[str, Callable] = {
    **{name: _elementwise for name in _UNARY + _NARY},
    "select_n": _select_n,
    **{name: _move_all for name in (
        "slice", "squeeze", "reshape", "broadcast_in_dim", "transpose", "rev", "concatenate",
        "stack", "tile", "split", "pad",
    )},
    "dynamic_slice": _move_first(1),
    "dynamic_update_slice": _move_first(2),
    "gather": _move_first(1),
    **{name: _scatter for name in ("scatter", "scatter-add", "scatter-mul", "scatter-min",
                                   "scatter-max")},
    **{name: _reduce for name in ("reduce_sum", "reduce_max", "reduce_min", "reduce_prod",
                                  "reduce_and", "reduce_or", "reduce_xor", "argmax", "argmin")},
    **{name: _cumulative for name in ("cumsum", "cumprod", "cummax", "cummin", "cumlogsumexp")},
    "dot_general": _dot_general,
    **{name: _call for name in _CALLS},
    "cond": _cond,
    "optimization_barrier": lambda eqn, ins, n: list(ins),
}
