"""Forward sensitivity equations, vectorised over time: the structured Jacobian.

Dense ``jacfwd`` pushes every parameter tangent through the sequential scan, one
sample at a time, with tiny arrays.  Here the integration runs once, and the
integrator step is then differentiated at every sample of that trajectory at
once (``jax.jacfwd`` vectorised over time): A[n] = ∂x_{n+1}/∂x_n and
B[n] = ∂x_{n+1}/∂θ.  The state sensitivities follow the linear recurrence
S[n+1] = A[n] S[n] + B[n] in a small ``lax.scan`` -- the paper's sensitivity
equations (Eq. 5) in discrete form -- frozen after a divergence as the
integration is.  Equation decoupling needs no special case: with KO as data, A
is zero where KO is (the measured states carry no tangent), which is Eq. 6.

When the coupling is complete decoupling (KO = I, the usual first stage), a
second branch compresses the columns: parameters whose equations lie in
different states share one tangent (column colouring of B), since A is then
diagonal.  The sparsity that colouring needs -- which parameters enter which
state equations -- comes from the traced ``state_fn`` itself
(:mod:`ped_jax._model._dependency`), never from probing values.

The output equation's Jacobians are applied per sample: ∂g/∂x·S + ∂g/∂θ.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._model._dependency import state_dependencies
from .._model._integrate import integrator_step
from ._problem import ManeuverData, Problem, param_dict, per_maneuver, simulate_data

JACOBIANS = ("dense", "structured")


def check_jacobian(jacobian) -> str:
    if jacobian not in JACOBIANS:
        raise ValueError(f"jacobian: {jacobian!r} is not one of {list(JACOBIANS)}")
    return jacobian


@dataclasses.dataclass(frozen=True)
class Sparsity:
    """Which free parameters can move which state equations: static, hashable, part of the jit key."""

    rows: tuple[tuple[bool, ...], ...]
    """rows[i][k]: theta entry k enters the equation of state i (directly, not through states)."""

    def colouring(self) -> tuple[np.ndarray, int]:
        """Decoupled column colours: parameters of different state equations share a colour.

        Returns (colour of each theta entry, -1 where it enters no state equation;
        number of colours = the most parameters one state equation has).
        """
        rows = np.asarray(self.rows, bool).reshape(len(self.rows), -1)
        colours = np.full(rows.shape[1], -1)
        taken: list[set[int]] = []
        order = sorted(range(rows.shape[1]), key=lambda k: (-int(rows[:, k].sum()), k))
        for k in order:
            states = set(np.flatnonzero(rows[:, k]).tolist())
            if not states:
                continue
            for c, used in enumerate(taken):
                if not used & states:
                    used |= states
                    colours[k] = c
                    break
            else:
                taken.append(states)
                colours[k] = len(taken) - 1
        return colours, len(taken)


class _ByKey:
    """A model that hashes and compares by its structure key (for the cache above)."""

    def __init__(self, key, model):
        self.key = key
        self.state_fn, self.states, self.inputs = model.state_fn, model.states, model.inputs
        self.parameter_names = model.parameter_names

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, _ByKey) and other.key == self.key


@functools.lru_cache(maxsize=64)
def _dependencies(model: _ByKey):
    """The dependency analysis, once per model structure."""
    return state_dependencies(model.state_fn, len(model.states), len(model.inputs), model.parameter_names)


def make_sparsity(problem: Problem, data: Sequence[ManeuverData]) -> Sparsity:
    """The :class:`Sparsity` of a problem, from its model's program and its per-maneuver layout."""
    model = problem.model
    dep = _dependencies(_ByKey(problem.model_key, model))
    nx, n = len(model.states), problem.n_free
    rows = np.zeros((nx, n), bool)
    for k, name in enumerate(problem.free):
        rows[:, k] = dep.params[:, model.parameter_names.index(name)]
    for d in data:  # a free initial state or state-equation bias belongs to its own state
        for table in (np.asarray(d.x0_idx), np.asarray(d.state_bias_idx)):
            for i, k in enumerate(table.reshape(-1, nx).max(axis=0)):
                if k >= 0:
                    rows[i, k] = True
    return Sparsity(tuple(tuple(bool(v) for v in r) for r in rows))


def _step_jacobians(problem, KO, theta, fixed, d, X, seeds, diagonal: bool):
    """∂x_{n+1}/∂x_n and ∂x_{n+1}/∂θ · seeds (N-1, nx, n_seeds), at every sample at once.

    The first is (N-1, nx, nx), or only its diagonal (N-1, nx) when it is diagonal.
    """
    model = problem.model
    nx = X.shape[1]

    def step(x, th, u0, u1, y0, y1):
        pp = param_dict(problem, th, fixed)
        state_bias = d.pick(th)[2]

        def f(x_, y_, u_):
            return model.derivative(x_, y_, u_, pp, KO) + state_bias

        return integrator_step(problem.method, f, x, d.h, u0, u1, y0, y1)

    def at(x, u0, u1, y0, y1):
        def of_x(x_):
            return step(x_, theta, u0, u1, y0, y1)

        # A diagonal A is its product with ones: one tangent instead of nx.
        A = jax.jvp(of_x, (x,), (jnp.ones(nx),))[1] if diagonal else jax.jacfwd(of_x)(x)
        B = jax.vmap(lambda t: jax.jvp(lambda th: step(x, th, u0, u1, y0, y1), (theta,), (t,))[1],
                     in_axes=1, out_axes=1)(seeds)
        return A, B

    return jax.vmap(at)(X[:-1], d.U[:-1], d.U[1:], d.Y[:-1], d.Y[1:])


def _sensitivities(problem, KO, theta, fixed, d, X, div, seeds, diagonal: bool):
    """dX/dθ·seeds (N, nx, n_seeds) by the recurrence S[n+1] = A S + B."""
    A, B = _step_jacobians(problem, KO, theta, fixed, d, X, seeds, diagonal)
    S0 = jax.vmap(lambda t: jax.jvp(lambda th: d.pick(th)[0], (theta,), (t,))[1], in_axes=1, out_axes=1)(seeds)
    N = X.shape[0]
    # The integration freezes every state from the first divergent sample on.
    states_div = div.diverged & (div.state != -1)  # -1: the outputs diverged, not a state
    live = ~states_div | (jnp.arange(1, N) < div.sample)

    def body(S, xs):
        a, b, ok = xs
        S_new = (a[:, None] * S if diagonal else a @ S) + b
        S_new = jnp.where(ok, S_new, S)
        return S_new, S_new

    _, S = jax.lax.scan(body, S0, (A, B, live))
    return jnp.concatenate([S0[None], S])


def _output_jacobian(problem, theta, fixed, d, X, S):
    """d(outputs)/dθ (N, ny, n) from the state sensitivities S (N, nx, n)."""
    model = problem.model

    def g(x, u, th):
        return jnp.asarray(model.output_fn(x, u, param_dict(problem, th, fixed))) + d.pick(th)[1]

    def per_sample(x, u, s):
        gx = jax.jacfwd(g, argnums=0)(x, u, theta)
        gth = jax.jacfwd(g, argnums=2)(x, u, theta)
        return g(x, u, theta), gx @ s + gth

    Yraw, dY = jax.vmap(per_sample)(X, d.U, S)
    return jnp.where(jnp.isfinite(Yraw)[:, :, None], dY, 0.0)


def _simulation(problem, KO, theta, fixed, d, plain):
    p = param_dict(problem, theta, fixed)
    return simulate_data(problem.model, KO, problem.method, d, p, theta=theta, plain=plain,
                         diagnose=False)  # named afterwards, as for the dense Jacobian


def _decoupled(problem, KO, theta, fixed, d, X, div):
    """State sensitivities under complete decoupling (KO = I): compressed columns, A diagonal."""
    n = theta.shape[0]
    colours, nc = problem.sparsity.colouring()
    seeds = np.zeros((n, max(nc, 1)))
    seeds[np.flatnonzero(colours >= 0), colours[colours >= 0]] = 1.0
    rows = jnp.asarray(np.asarray(problem.sparsity.rows, bool).reshape(-1, n))
    Sc = _sensitivities(problem, KO, theta, fixed, d, X, div, jnp.asarray(seeds), diagonal=True)
    # Decompress: state i's sensitivity to θ_k is its colour's, where θ_k is in equation i.
    return jnp.where(rows[None], Sc[:, :, np.maximum(colours, 0)], 0.0)


def _general(problem, KO, theta, fixed, d, X, div):
    """State sensitivities under any other KO."""
    return _sensitivities(problem, KO, theta, fixed, d, X, div, jnp.eye(theta.shape[0]), diagonal=False)


def structured_errors_and_jacobian(problem: Problem, KO, theta, fixed, data, plain=None):
    """Output errors, divergences and de/dθ per maneuver, by the forward sensitivity equations.

    The simulation runs once; the sensitivities take one of two branches, complete decoupling
    or any other KO.  The branch is chosen outside the vmap over same-length maneuvers
    (:func:`ped_jax._oem._problem.per_maneuver`): a cond inside it would be traced and then batched,
    both branches, at twice the tracing time.
    """
    if problem.sparsity is None:
        raise ValueError("jacobian: 'structured' needs the problem's sparsity (set up by estimate)")
    KO = KO if problem.decoupling else None
    Xs, Yhats, divs = per_maneuver(lambda d: _simulation(problem, KO, theta, fixed, d, plain), data)
    runs = list(zip(data, Xs, divs))

    def sensitivities(branch):
        return per_maneuver(lambda r: (branch(problem, KO, theta, fixed, *r),), runs)[0]

    if KO is None or plain is not None:  # coupled only; or a batch's lanes, where a cond on
        Ss = sensitivities(_general)     # each lane's KO would run both branches
    else:
        Ss = jax.lax.cond(jnp.all(KO == jnp.eye(KO.shape[0])), lambda: sensitivities(_decoupled),
                          lambda: sensitivities(_general))
    dYs = per_maneuver(lambda r: (_output_jacobian(problem, theta, fixed, *r),), list(zip(data, Xs, Ss)))[0]
    return [d.Z - Y for d, Y in zip(data, Yhats)], divs, [-dY for dY in dYs]


