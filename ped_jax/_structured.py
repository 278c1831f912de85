"""Structure-exploiting forward sensitivities: the paper's CPU saving, done with autodiff.

Equation decoupling shrinks the sensitivity equations (paper, Eq. 5 -> Eq. 6): a
parameter that appears only in the equations of one coupling group moves only
that group's integrated states.  Dense ``jacfwd`` gets none of this; it pushes
every parameter tangent through every state.  Here the Jacobian of the weighted
output errors is built in five steps:

1. **Sparsity.**  Which free parameters enter which state equations is found
   once, at setup, by probing ∂f/∂θ with ``jax.jacfwd`` at rows of the measured
   data and random perturbations of them (:func:`probe_rows`).  A per-maneuver
   initial state ``x0_i`` or state-equation bias ``bias_i_dot`` belongs to the
   group of state i; output biases and output-only parameters enter no state
   equation.  This lives in :class:`Sparsity`, a static part of the jit key.
2. **Colouring.**  Parameters are greedily coloured so that no two sharing a
   coupling group share a colour (column compression); the states of one group
   are seeded alike.  Completely decoupled: one state seed and as many colours
   as the busiest group has parameters.  Completely coupled: every seed on its
   own, i.e. dense.
3. **Compressed tangents.**  The states come from the existing integration
   (``simulate_data`` / ``integrate``).  Its step (``_integrate._step``) is then
   differentiated at every sample of that trajectory in one ``jax.jvp``
   vectorised over time and over the seeds -- no sequential loop -- and the
   compressed state sensitivities follow from the linear recurrence
   S[n+1] = A[n] S[n] + B[n] in a small ``lax.scan`` (A is block diagonal in the
   groups, so the columns of one colour never mix).  This is forward-mode
   differentiation of the integration (the same products, grouped differently),
   with the same freeze after a divergence.  Pushing the tangents through the
   scan itself (``jvp`` of ``integrate``) costs 2-3 times as much on a CPU: tiny
   arrays, one sample at a time.  A generic ``Model`` is evaluated here with each
   group keeping only its own rows of f (:class:`_RowWise`), about one f per
   stage instead of one per group.
4. **Decompression** with the group masks.
5. **Outputs.**  The output equation's Jacobians are applied per sample:
   ∂g/∂x·dX/dθ + ∂g/∂θ + output-bias terms, then the R^-1/2 weighting.

:func:`structured_residual` wraps the residual in ``jax.custom_jvp`` whose rule
computes this Jacobian J and returns J @ t, so optimistix (which linearizes the
residual with ``jax.linearize``) gets it and still does the solving.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from ._coupling import Coupling
from ._integrate import _step
from ._model import Model
from ._problem import ManeuverData, Structure, param_dict, residuals, simulate_data, weighted

JACOBIANS = ("dense", "structured")
N_PROBE = 64  # points at which ∂f/∂θ is probed (a fixed number: one compile per model)


def check_jacobian(jacobian) -> str:
    if jacobian not in JACOBIANS:
        raise ValueError(f"jacobian: {jacobian!r} is not one of {list(JACOBIANS)}")
    return jacobian


# -- 1. sparsity ------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Sparsity:
    """Which free parameters can move which states: static, hashable, part of the jit key."""

    rows: tuple[tuple[bool, ...], ...]
    """rows[i][k]: the model's free parameter ``free[k]`` enters the equation of state i."""
    x0: tuple[tuple[int, ...], ...]
    """Per maneuver, per state: the theta index of its free initial state, or -1."""
    state_bias: tuple[tuple[int, ...], ...]
    """Per maneuver, per state: the theta index of its free state-equation bias, or -1."""

    def groups_moved(self, coupling: Coupling, m: int, n_free: int) -> list[frozenset[int]]:
        """Per theta index: the coupling groups whose integrated states it moves in maneuver m."""
        group_of = _group_of(coupling)
        out = [set() for _ in range(n_free)]
        for i, row in enumerate(self.rows):
            for k, on in enumerate(row):
                if on:
                    out[k].add(int(group_of[i]))
        for table in (self.x0, self.state_bias):
            for i, k in enumerate(table[m]):
                if k >= 0:
                    out[k].add(int(group_of[i]))
        return [frozenset(s) for s in out]

    def union(self, other: Sparsity) -> Sparsity:
        rows = tuple(tuple(a or b for a, b in zip(r, s)) for r, s in zip(self.rows, other.rows))
        return dataclasses.replace(self, rows=rows)


@eqx.filter_jit
def _probe(struct: Structure, theta, fixed, X, U):
    def f(th, x, u):
        return jnp.asarray(struct.model.state_fn(x, u, param_dict(struct, th, fixed)))

    J = jax.vmap(jax.jacfwd(f), in_axes=(0, 0, 0))(theta, X, U)  # (P, nx, n_model_free)
    return jnp.any((J != 0) | ~jnp.isfinite(J), axis=0)


def probe_rows(struct: Structure, theta_model, fixed_values, data: Sequence[ManeuverData], seed: int = 0):
    """(nx, n_model_free) bool: ∂f_i/∂θ_k is nonzero at some probed point.

    The points: states from rows of the measured data (the initial state where a
    state is not measured), the inputs of the same samples, the free parameters
    at their start values; then random perturbations of all three.  A parameter
    whose effect on a state equation vanishes at every probed point is taken as
    absent from it.
    """
    nf = len(struct.free)
    nx = len(struct.model.states)
    if nf == 0:
        return np.zeros((nx, 0), bool)
    rng = np.random.default_rng(seed)
    xs, us = [], []
    per = max(N_PROBE // (2 * len(data)), 2)
    for d in data:
        Y, U, x0 = np.asarray(d.Y), np.asarray(d.U), np.asarray(d.x0)
        measured = np.isfinite(np.asarray(d.runaway))
        idx = np.linspace(0, Y.shape[0] - 1, per).astype(int)
        xs.append(np.where(measured[None, :], Y[idx], x0[None, :]))
        us.append(U[idx])
    X = np.concatenate(xs)[:N_PROBE // 2]
    U = np.concatenate(us)[:N_PROBE // 2]
    reps = -(-N_PROBE // X.shape[0])
    X, U = np.tile(X, (reps, 1))[:N_PROBE], np.tile(U, (reps, 1))[:N_PROBE]
    th = np.tile(np.asarray(theta_model, dtype=np.float64), (N_PROBE, 1))
    half = N_PROBE // 2  # the first half unperturbed, the second perturbed
    xscale = np.maximum(np.abs(X).max(axis=0), 1e-2)
    uscale = np.maximum(np.abs(U).max(axis=0), 1e-2) if U.size else np.ones(U.shape[1])
    X[half:] += 0.1 * np.abs(X[half:]) * rng.standard_normal(X[half:].shape) \
        + 0.05 * xscale * rng.standard_normal(X[half:].shape)
    U[half:] += 0.1 * np.abs(U[half:]) * rng.standard_normal(U[half:].shape) \
        + 0.05 * uscale * rng.standard_normal(U[half:].shape)
    th[half:] *= 1.0 + 0.2 * rng.standard_normal(th[half:].shape)
    th[half:] += 1e-3 * rng.standard_normal(th[half:].shape)
    nz = _probe(struct, jnp.asarray(th), jnp.asarray(fixed_values), jnp.asarray(X), jnp.asarray(U))
    return np.asarray(nz)


def make_sparsity(struct: Structure, theta_model, fixed_values, data: Sequence[ManeuverData]) -> Sparsity:
    """The :class:`Sparsity` of a problem, probed on its (concrete) data."""
    rows = probe_rows(struct, theta_model, fixed_values, data)
    return Sparsity(
        rows=tuple(tuple(bool(v) for v in r) for r in rows),
        x0=tuple(tuple(int(v) for v in np.asarray(d.x0_idx)) for d in data),
        state_bias=tuple(tuple(int(v) for v in np.asarray(d.state_bias_idx)) for d in data),
    )


# -- 2. colouring ------------------------------------------------------------------------
def _group_of(coupling: Coupling) -> np.ndarray:
    g = np.zeros(len(coupling.states), int)
    for k, grp in enumerate(coupling.groups):
        g[list(grp)] = k
    return g


def colour(moved: Sequence[frozenset[int]]) -> tuple[np.ndarray, int]:
    """Greedy colouring: parameters sharing a group never share a colour.

    Returns (colour per parameter, -1 for those that move no state; number of colours).
    Parameters moving the most groups are coloured first.
    """
    colours = np.full(len(moved), -1)
    taken: list[set[int]] = []
    for k in sorted(range(len(moved)), key=lambda k: (-len(moved[k]), k)):
        if not moved[k]:
            continue
        for c, groups in enumerate(taken):
            if not groups & moved[k]:
                groups |= moved[k]
                colours[k] = c
                break
        else:
            taken.append(set(moved[k]))
            colours[k] = len(taken) - 1
    return colours, len(taken)


@dataclasses.dataclass(frozen=True)
class _Plan:
    """The seeds of one maneuver's state sensitivities, for one coupling (static numpy)."""

    pos: np.ndarray  # (nx,) position of each state in its group
    same_group: np.ndarray  # (nx, nx) bool
    n_pos: int  # largest group size: the number of state seeds
    colours: np.ndarray  # (n_free,) colour, -1 for a parameter that moves no state
    n_colours: int
    seeds_x: np.ndarray  # (n_pos + n_colours, nx)
    seeds_theta: np.ndarray  # (n_pos + n_colours, n_free)
    group_has: np.ndarray  # (nx, n_colours) bool: state i's group has a parameter of colour c
    moves: np.ndarray  # (nx, n_free) bool: theta_k can move state i


def plan(sparsity: Sparsity, coupling: Coupling, m: int, n_free: int) -> _Plan:
    """The seeds: state j of every group together (the step Jacobian is block diagonal
    in the groups), and one seed per colour of parameters."""
    nx = len(coupling.states)
    group_of = _group_of(coupling)
    pos = np.zeros(nx, int)
    for grp in coupling.groups:
        pos[list(grp)] = np.arange(len(grp))
    n_pos = max(len(g) for g in coupling.groups)
    moved = sparsity.groups_moved(coupling, m, n_free)
    colours, nc = colour(moved)
    seeds_x = np.zeros((n_pos + nc, nx))
    seeds_x[pos, np.arange(nx)] = 1.0
    seeds_theta = np.zeros((n_pos + nc, n_free))
    for k, c in enumerate(colours):
        if c >= 0:
            seeds_theta[n_pos + c, k] = 1.0
    moves = np.array([[int(group_of[i]) in moved[k] for k in range(n_free)] for i in range(nx)],
                     bool).reshape(nx, n_free)
    group_has = np.zeros((nx, nc), bool)
    for k, c in enumerate(colours):
        if c >= 0:
            group_has[:, c] |= moves[:, k]
    return _Plan(pos, group_of[:, None] == group_of[None, :], n_pos, colours, nc,
                 seeds_x, seeds_theta, group_has, moves)


# -- 3.-5. the Jacobian --------------------------------------------------------------------
class _RowWise:
    """The model as the structured path integrates it: x' = f(KO∘x + KOI∘y, u, p) with
    each coupling group keeping only its own rows of f.

    ``Model.derivative`` evaluates f once per group with ``vmap`` (every row at every
    group's point); here each group's f is sliced to its rows, so XLA drops the other
    rows' work: about one f instead of one per group for a model written row by row.
    The values are the same.  A model with its own ``derivative`` (``LinearModel``'s
    F∘KO) is used as it is.
    """

    def __init__(self, model: Model):
        self.model = model
        self.output_fn = model.output_fn
        self.generic = type(model).derivative is Model.derivative

    def derivative(self, x, y, u, p, masks):
        if not self.generic or masks is None or masks.shape[0] == 1:
            return self.model.derivative(x, y, u, p, masks)
        m = np.asarray(masks) > 0
        rows = [None] * m.shape[1]
        for g in range(m.shape[0]):
            xdot = jnp.asarray(self.model.state_fn(jnp.where(m[g], x, y), u, p))
            for i in np.flatnonzero(m[g]):
                rows[i] = xdot[i]
        return jnp.stack(rows)


def state_sensitivities(struct: Structure, coupling: Coupling, pl: _Plan, theta, fixed, d: ManeuverData):
    """States X (N, nx), model outputs, divergence, and dX/dθ (N, nx, n_free)."""
    model = _RowWise(struct.model)
    p = param_dict(struct, theta, fixed)
    X, Yhat, div = simulate_data(model, coupling, struct.method, d, p, theta=theta)
    N, nx = X.shape
    nth = theta.shape[0]
    if pl.n_colours == 0:  # no free parameter moves a state
        return X, Yhat, div, jnp.zeros((N, nx, nth))
    masks = None if coupling.is_coupled else coupling.masks

    def step(x, th, u0, u1, y0, y1):  # the integrator's step, as in simulate_data
        pp = param_dict(struct, th, fixed)
        state_bias = d.pick(th)[2]

        def f(x_, y_, u_):
            return model.derivative(x_, y_, u_, pp, masks) + state_bias

        return _step(struct.method, f, x, d.h, u0, u1, y0, y1)

    sx, st = jnp.asarray(pl.seeds_x), jnp.asarray(pl.seeds_theta)

    def at(x, u0, u1, y0, y1):
        def one(a, b):
            return jax.jvp(lambda x_, t_: step(x_, t_, u0, u1, y0, y1), (x, theta), (a, b))[1]

        return jax.vmap(one)(sx, st)

    # 3. The compressed columns of the step Jacobian at every sample, vectorised over
    # time; the sensitivities then follow S[n+1] = A[n] S[n] + B[n], compressed too
    # (A is block diagonal, so the columns of one colour never mix).
    C = jax.vmap(at)(X[:-1], d.U[:-1], d.U[1:], d.Y[:-1], d.Y[1:])  # (N-1, seeds, nx)
    A = jnp.where(jnp.asarray(pl.same_group)[None], jnp.swapaxes(C[:, pl.pos, :], 1, 2), 0.0)
    B = jnp.where(jnp.asarray(pl.group_has)[None], jnp.swapaxes(C[:, pl.n_pos:, :], 1, 2), 0.0)
    S0 = jax.vmap(lambda t: jax.jvp(lambda th: d.pick(th)[0], (theta,), (t,))[1])(st[pl.n_pos:]).T
    S0 = jnp.where(jnp.asarray(pl.group_has), S0, 0.0)  # (nx, n_colours)
    # The integration freezes every state from the first divergent sample on.
    states_div = div.diverged & (div.state >= 0)
    live = ~states_div | (jnp.arange(1, N) < div.sample)

    def body(S, xs):
        a, b, ok = xs
        S_new = jnp.sum(a[:, :, None] * S[None, :, :], axis=1) + b
        S_new = jnp.where(ok, S_new, S)
        return S_new, S_new

    _, Sc = jax.lax.scan(body, S0, (A, B, live))
    Sc = jnp.concatenate([S0[None], Sc])  # (N, nx, n_colours)
    # 4. Decompress with the group masks.
    S = jnp.where(jnp.asarray(pl.moves)[None], Sc[:, :, np.maximum(pl.colours, 0)], 0.0)
    return X, Yhat, div, S


def maneuver_jacobian(struct: Structure, coupling: Coupling, pl: _Plan, theta, fixed, d: ManeuverData):
    """Model outputs (N, ny) and d(outputs)/dθ (N, ny, n_free) of one maneuver."""
    X, Yhat, _, S = state_sensitivities(struct, coupling, pl, theta, fixed, d)
    nth = theta.shape[0]
    model = struct.model

    def g(x, u, th):
        return jnp.asarray(model.output_fn(x, u, param_dict(struct, th, fixed))) + d.pick(th)[1]

    E = jnp.eye(nth)

    def per_sample(x, u, s):
        def one(sk, ek):
            return jax.jvp(lambda a, b: g(a, u, b), (x, theta), (sk, ek))

        y, dy = jax.vmap(one, in_axes=(1, 0), out_axes=(None, 1))(s, E)
        return y, dy

    Yraw, dY = jax.vmap(per_sample)(X, d.U, S)
    dY = jnp.where(jnp.isfinite(Yraw)[:, :, None], dY, 0.0)
    return Yhat, dY


def jacobian_theta(struct: Structure, coupling: Coupling, theta, fixed, data, W):
    """Weighted residuals r (as :func:`~ped_jax._problem.weighted`) and dr/dθ."""
    sp = struct.sparsity
    if sp is None:
        raise ValueError("jacobian: 'structured' needs the problem's sparsity (set up by estimate)")
    nth = theta.shape[0]
    rs, Js = [], []
    for m, d in enumerate(data):
        pl = plan(sp, coupling, m, nth)
        Yhat, dY = maneuver_jacobian(struct, coupling, pl, theta, fixed, d)
        rs.append(((d.Z - Yhat) @ W[m].T).ravel())
        Js.append(-jnp.einsum("jy,nyk->njk", W[m], dY).reshape(-1, nth))
    return jnp.concatenate(rs), jnp.concatenate(Js)


def jacobian_z(struct: Structure, coupling: Coupling, z, W, tr, fixed, data):
    """Weighted residuals and their Jacobian with respect to the solver's variables z."""
    theta = tr.theta(struct.kinds, z)
    dtheta = jax.jvp(lambda zz: tr.theta(struct.kinds, zz), (z,), (jnp.ones_like(z),))[1]  # diagonal
    r, J = jacobian_theta(struct, coupling, theta, fixed, data, W)
    return r, J * dtheta[None, :]


def structured_residual(struct: Structure, coupling: Coupling):
    """fn(z, W, tr, fixed, data): the weighted residuals, differentiated structurally.

    A ``jax.custom_jvp`` whose rule computes the structured Jacobian J and
    returns J @ dz: linear in the tangent, so ``jax.linearize`` (optimistix)
    evaluates J once and its linear map is a matrix product.  Tangents of the
    other arguments (never used by the estimator) fall back to plain forward mode.
    """

    def plain(z, W, tr, fixed, data):
        theta = tr.theta(struct.kinds, z)
        return weighted(residuals(struct, coupling, theta, fixed, data)[0], W)

    @jax.custom_jvp
    def fn(z, W, tr, fixed, data):
        return plain(z, W, tr, fixed, data)

    def rule(primals, tangents):
        z, W, tr, fixed, data = primals
        dz = tangents[0]
        r, J = jacobian_z(struct, coupling, z, W, tr, fixed, data)
        out = jnp.zeros_like(r) if isinstance(dz, SymbolicZero) else J @ dz
        rest = jax.tree_util.tree_leaves(tangents[1:], is_leaf=lambda t: isinstance(t, SymbolicZero))
        if not all(isinstance(t, SymbolicZero) for t in rest):
            others = jax.tree_util.tree_map(_instantiate, tangents[1:],
                                            is_leaf=lambda t: isinstance(t, SymbolicZero))
            out = out + jax.jvp(lambda *a: plain(z, *a), primals[1:], tuple(others))[1]
        return r, out

    fn.defjvp(rule, symbolic_zeros=True)
    return fn


def _instantiate(t):
    if not isinstance(t, SymbolicZero):
        return t
    if t.aval.dtype == jax.dtypes.float0:
        return np.zeros(t.aval.shape, dtype=jax.dtypes.float0)
    return jnp.zeros(t.aval.shape, t.aval.dtype)
