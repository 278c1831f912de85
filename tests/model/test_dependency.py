"""ped_jax._model._dependency: which parameters, states and inputs reach which state equations."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

import ped_jax as pj
from ped_jax import examples
from ped_jax._model._dependency import Dependencies, state_dependencies
from ped_jax.models import hfb320


def _deps(model) -> Dependencies:
    return state_dependencies(model.state_fn, len(model.states), len(model.inputs), model.parameter_names)


def _probe(fn, nx, nu, names, seed=0, n_points=6):
    """Jacobian nonzeros (states, inputs, params) at random points: what a probe finds."""
    def flat(x, u, pv):
        return jnp.asarray(fn(x, u, dict(zip(names, pv))))

    jac = jax.jit(jax.jacfwd(flat, argnums=(0, 1, 2)))
    rng = np.random.default_rng(seed)
    found = [np.zeros((nx, nx), bool), np.zeros((nx, nu), bool), np.zeros((nx, len(names)), bool)]
    for _ in range(n_points):
        x, u, pv = rng.uniform(0.5, 2.0, nx), rng.uniform(0.5, 2.0, nu), rng.uniform(0.5, 2.0, len(names))
        for acc, J in zip(found, jac(x, u, pv)):
            acc |= np.asarray(J) != 0
    return found


def _rows(n_cols, *rows):
    """A bool matrix from, per row, the column indices that are True."""
    out = np.zeros((len(rows), n_cols), bool)
    for i, cols in enumerate(rows):
        out[i, list(cols)] = True
    return out


# -- hand-written models ----------------------------------------------------------------
def test_indexing_and_stack_are_per_element():
    def f(x, u, p):
        return jnp.stack([p["a"] * x[1], x[0] + u[1], -x[2] * u[0] + p["b"]])

    d = state_dependencies(f, 3, 2, ["a", "b"])
    np.testing.assert_array_equal(d.states, _rows(3, [1], [0], [2]))
    np.testing.assert_array_equal(d.inputs, _rows(2, [], [1], [0]))
    np.testing.assert_array_equal(d.params, _rows(2, [0], [], [1]))


def test_parameter_whose_effect_vanishes_almost_everywhere():
    def f(x, u, p):
        return jnp.stack([p["k"] * jnp.maximum(x[0] - 10.0, 0.0), p["c"] * x[1]])

    d = state_dependencies(f, 2, 0, ["k", "c"])
    np.testing.assert_array_equal(d.params, _rows(2, [0], [1]))
    np.testing.assert_array_equal(d.states, _rows(2, [0], [1]))
    # a probe at ordinary points does not see k at all
    assert not _probe(f, 2, 0, ["k", "c"])[2][0, 0]


def test_where_depends_on_the_condition_and_both_cases():
    def f(x, u, p):
        return jnp.stack([jnp.where(x[0] > 0, p["a"] * x[1], p["b"]), p["c"] * x[2], x[0]])

    d = state_dependencies(f, 3, 0, ["a", "b", "c"])
    np.testing.assert_array_equal(d.states, _rows(3, [0, 1], [2], [0]))
    np.testing.assert_array_equal(d.params, _rows(3, [0, 1], [2], []))


def test_jitted_helpers_are_followed_inside():
    @jax.jit
    def helper(x, p):
        return jnp.stack([p["a"] * x[1], jnp.sin(x[0])])

    @jax.jit
    def outer(x, u, p):
        h = helper(x, p)
        return jnp.stack([h[1], h[0] + u[0], x[2]])

    d = state_dependencies(outer, 3, 1, ["a", "b"])
    np.testing.assert_array_equal(d.states, _rows(3, [0], [1], [2]))
    np.testing.assert_array_equal(d.inputs, _rows(1, [], [0], []))
    np.testing.assert_array_equal(d.params, _rows(2, [], [0], []))


def test_cond_is_conservative_but_stays_in_its_equation():
    def f(x, u, p):
        c = lax.cond(x[0] > 0, lambda z: z[1] * p["a"], lambda z: p["b"], x)
        return jnp.stack([c, p["c"] * x[2], x[1]])

    d = state_dependencies(f, 3, 0, ["a", "b", "c"])
    np.testing.assert_array_equal(d.states, _rows(3, [0, 1], [2], [1]))  # the predicate's x[0] too
    np.testing.assert_array_equal(d.params, _rows(3, [0, 1], [2], []))


def test_loops_are_conservative():
    def f(x, u, p):
        w = lax.while_loop(lambda c: c[0] < 10.0, lambda c: (c[0] + x[1], c[1]), (x[0], p["a"]))[0]
        s = lax.fori_loop(0, 3, lambda i, z: z * x[2], p["b"])
        return jnp.stack([w, s, x[0]])

    d = state_dependencies(f, 3, 0, ["a", "b"])
    # every operand of a loop reaches every output of it: the bodies close over all of x,
    # and a is a carry that never changes w
    np.testing.assert_array_equal(d.states, _rows(3, range(3), range(3), [0]))
    np.testing.assert_array_equal(d.params, _rows(2, [0], [1], []))


def test_custom_derivatives_and_remat():
    @jax.custom_vjp
    def double(a):
        return 2.0 * a

    double.defvjp(lambda a: (2.0 * a, None), lambda _, g: (2.0 * g,))

    def f(x, u, p):
        return jnp.stack([jax.nn.relu(x[1]), double(x[2]) * p["a"],
                          jax.checkpoint(lambda z: z ** 2)(x[0]), jax.nn.softplus(x[0])])

    d = state_dependencies(f, 4, 0, ["a"])
    np.testing.assert_array_equal(d.states, _rows(4, [1], [2], [0], [0]))
    np.testing.assert_array_equal(d.params, _rows(1, [], [0], [], []))


def test_matrix_products_are_exact_per_entry():
    def f(x, u, p):
        M = jnp.array([[p["a"], 0.0], [x[0], p["b"]]])
        N = jnp.array([[x[1], 1.0], [0.0, x[2]]])
        P = M @ N  # [[a x1, a], [x0 x1, x0 + b x2]]
        v = jnp.stack([M, N]) @ jnp.stack([x[:2], x[2:4]])[..., None]  # batched
        return jnp.stack([P[0, 0], P[0, 1], P[1, 0], P[1, 1], v[0, 0, 0], v[1, 1, 0]])

    d = state_dependencies(f, 6, 0, ["a", "b"])
    np.testing.assert_array_equal(d.states, _rows(6, [1], [], [0, 1], [0, 2], [0], [2, 3]))
    np.testing.assert_array_equal(d.params, _rows(2, [0], [0], [], [1], [0], []))


def _one(g):
    """A 6-state model whose first equation is g(x), the others 0."""
    return lambda x, u, p: jnp.stack([g(x)] + [jnp.float64(0.0)] * 5)


_CASES = {
    "gather": (lambda x: x[jnp.array([4, 1])][1], [1]),
    "gather_2d": (lambda x: x[:4].reshape(2, 2)[jnp.array([1]), jnp.array([0])][0], [2]),
    "dynamic_index": (lambda x: lax.dynamic_index_in_dim(x, 3, keepdims=False), [3]),
    "dynamic_slice": (lambda x: lax.dynamic_slice(x, (2,), (2,))[1], [3]),
    "dynamic_slice_clamped": (lambda x: lax.dynamic_slice(x, (5,), (2,))[0], [4]),
    "traced_index": (lambda x: x[jnp.argmax(x[:2])], range(6)),
    "dynamic_update_slice": (lambda x: lax.dynamic_update_slice(x, x[:2], (3,))[4], [1]),
    "concatenate": (lambda x: jnp.concatenate([x[3:], x[:1]])[3], [0]),
    "reshape_transpose": (lambda x: x.reshape(2, 3).T[2, 1], [5]),
    "broadcast": (lambda x: jnp.broadcast_to(x[2], (3,))[1], [2]),
    "flip": (lambda x: jnp.flip(x)[1], [4]),
    "roll": (lambda x: jnp.roll(x, 1)[0], [5]),
    "pad_value": (lambda x: jnp.pad(x[:2], 2)[0], []),
    "pad": (lambda x: jnp.pad(x[:2], 2)[3], [1]),
    "tile": (lambda x: jnp.tile(x[:2], 3)[5], [1]),
    "split": (lambda x: jnp.split(x, [2, 4])[1][1], [3]),
    "scatter_set": (lambda x: x.at[1].set(7.0)[1], []),
    "scatter_set_other": (lambda x: x.at[1].set(7.0)[2], [2]),
    "scatter_duplicates": (lambda x: x.at[jnp.array([0, 0])].set(x[4:])[0], [4, 5]),
    "scatter_add": (lambda x: jnp.zeros(3).at[jnp.array([0, 0])].add(x[:2])[0], [0, 1]),
    "scatter_add_kept": (lambda x: x.at[2].add(x[5])[2], [2, 5]),
    "cumsum": (lambda x: jnp.cumsum(x)[2], [0, 1, 2]),
    "cumsum_reverse": (lambda x: lax.cumsum(x, reverse=True)[4], [4, 5]),
    "sum": (lambda x: jnp.sum(x[1:3]), [1, 2]),
    "max": (lambda x: jnp.max(x[3:]), [3, 4, 5]),
    "outer": (lambda x: jnp.outer(x[:2], x[2:4])[1, 0], [1, 2]),
    "select_constant_predicate": (lambda x: jnp.where(jnp.array([True, False]), x[:2], x[2:4])[1], [3]),
    "clip": (lambda x: jnp.clip(x[0], x[1], 1.0), [0, 1]),
    "astype": (lambda x: x[0].astype(jnp.int32).astype(jnp.float64), [0]),
    "times_constant_zero": (lambda x: 0.0 * x[1] + x[2], [2]),
    "zero_matrix": (lambda x: jnp.zeros((6, 6)) @ x, None),
    "eye_row": (lambda x: (jnp.eye(6) @ x)[2], [2]),
    "sort_unknown": (lambda x: jnp.sort(x)[0], range(6)),
}


@pytest.mark.parametrize("name", list(_CASES))
def test_primitives(name):
    g, expected = _CASES[name]
    if expected is None:  # a vector: reduce it to one entry that depends on nothing
        g, expected = (lambda h: lambda x: h(x)[3])(g), []
    d = state_dependencies(_one(g), 6, 0, [])
    np.testing.assert_array_equal(d.states[0], _rows(6, expected)[0])
    assert not d.states[1:].any()
    found = _probe(_one(g), 6, 0, [])[0]
    assert not (found & ~d.states).any()


# -- real models ------------------------------------------------------------------------
def test_unstable_linear_example():
    m = examples.unstable_linear_model()
    d = _deps(m)
    assert m.parameter_names == ("Za", "Zeta", "Ma", "Mq", "Meta")
    np.testing.assert_array_equal(d.params, _rows(5, [0, 1], [2, 3, 4], []))
    np.testing.assert_array_equal(d.states, _rows(3, [0, 1], [0, 1], [1]))  # F's zeros are seen
    np.testing.assert_array_equal(d.inputs, _rows(1, [0], [0], []))


def _expected_linear(F, G, names):
    def has(e, k):
        return isinstance(e, str) and e.lstrip("-") == names[k]

    nx = len(F)
    params = np.array([[any(has(e, k) for e in F[i] + G[i]) for k in range(len(names))]
                       for i in range(nx)], bool).reshape(nx, len(names))
    states = np.array([[isinstance(e, str) or e != 0 for e in row] for row in F], bool)
    inputs = np.array([[isinstance(e, str) or e != 0 for e in row] for row in G], bool)
    inputs = inputs.reshape(nx, len(G[0]))
    return params, states, inputs


def test_linear_model_with_named_entries():
    F = [["a", 0.0, "-b"], [1.0, "c", 0.0], ["a", "d", "e"]]
    G = [[0.0, "g"], ["-g", 0.0], [0.0, 0.0]]
    names = ["a", "b", "c", "d", "e", "g", "unused"]
    m = pj.LinearModel(("x", "y", "z"), ("u", "v"), ("x",), dict.fromkeys(names, 0.5), F=F, G=G)
    d = _deps(m)
    params, states, inputs = _expected_linear(F, G, names)
    np.testing.assert_array_equal(d.params, params)
    np.testing.assert_array_equal(d.states, states)
    np.testing.assert_array_equal(d.inputs, inputs)
    assert not d.params[:, names.index("unused")].any()


@pytest.mark.parametrize("seed", range(4))
def test_random_linear_models_never_miss(seed):
    rng = np.random.default_rng(seed)
    nx, nu = int(rng.integers(2, 6)), int(rng.integers(0, 3))
    names = [f"p{k}" for k in range(int(rng.integers(1, 8)))]

    def entry():
        r = rng.random()
        if r < 0.35:
            return 0.0
        if r < 0.55:
            return float(rng.normal())
        return ("-" if rng.random() < 0.3 else "") + str(rng.choice(names))

    F = [[entry() for _ in range(nx)] for _ in range(nx)]
    G = [[entry() for _ in range(nu)] for _ in range(nx)]
    m = pj.LinearModel([f"x{i}" for i in range(nx)], [f"u{j}" for j in range(nu)], ["x0"],
                       dict.fromkeys(names, 1.0), F=F, G=G if nu else None)
    d = _deps(m)
    params, states, inputs = _expected_linear(F, G, names)
    for got, found, expected in zip((d.states, d.inputs, d.params),
                                    _probe(m.state_fn, nx, nu, m.parameter_names, seed),
                                    (states, inputs, params)):
        assert not (found & ~got).any()  # never misses
        np.testing.assert_array_equal(got, expected)


def test_random_nonlinear_models_never_miss():
    rng = np.random.default_rng(7)
    nx, nu, names = 5, 2, [f"p{k}" for k in range(6)]
    unary = [jnp.sin, jnp.tanh, jnp.exp, lambda z: z ** 3, jnp.cos]
    terms = [[(int(rng.integers(nx)), int(rng.integers(nu)), str(rng.choice(names)), int(rng.integers(5)))
              for _ in range(int(rng.integers(1, 4)))] for _ in range(nx)]

    def f(x, u, p):
        return jnp.stack([sum(p[k] * unary[op](x[j]) * u[l] for j, l, k, op in row) for row in terms])

    d = state_dependencies(f, nx, nu, names)
    found = _probe(f, nx, nu, names)
    for got, fnd in zip((d.states, d.inputs, d.params), found):
        assert not (fnd & ~got).any()
        np.testing.assert_array_equal(got, fnd)  # generic points: the structure is exact


def test_hfb320_matches_the_jacobian_structure():
    m = hfb320.model()
    d = _deps(m)
    found = _probe(m.state_fn, 4, 2, m.parameter_names)
    for got, fnd in zip((d.states, d.inputs, d.params), found):
        np.testing.assert_array_equal(got, fnd)
    names = m.parameter_names
    V, alpha, theta, q = range(4)
    q_eq = d.params[q]
    assert not any(q_eq[names.index(k)] for k in ("CD0", "CDV", "CDal", "CL0", "CLV", "CLal"))
    assert all(q_eq[names.index(k)] for k in ("Cm0", "CmV", "Cmal", "Cmq", "Cmde"))
    np.testing.assert_array_equal(d.states[theta], _rows(4, [q])[0])  # theta' = q
    assert not d.params[theta].any() and not d.inputs[theta].any()
    assert not d.states[q, theta] and d.inputs[q].all()  # q' sees delta_e and F_e
    assert not any(d.params[V, names.index(k)] for k in ("CL0", "CLV", "CLal", "Cm0", "Cmq"))


# -- the result -------------------------------------------------------------------------
def test_result_is_frozen_and_read_only():
    d = _deps(examples.unstable_linear_model())
    assert d.params.dtype == bool and d.params.shape == (3, 5)
    assert d.states.shape == (3, 3) and d.inputs.shape == (3, 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.params = None
    with pytest.raises(ValueError):
        d.states[0, 0] = False


def test_no_inputs_no_parameters_constant_equations():
    d = state_dependencies(lambda x, u, p: jnp.zeros(2), 2, 0, [])
    assert d.params.shape == (2, 0) and d.inputs.shape == (2, 0) and not d.states.any()


def test_wrong_shape_is_an_error():
    with pytest.raises(ValueError, match="expected \\(3,\\)"):
        state_dependencies(lambda x, u, p: x[:2], 3, 0, [])


def test_works_under_a_trace():
    m = examples.unstable_linear_model()

    @jax.jit
    def g(z):
        return z + _deps(m).params.sum()

    assert float(g(0.0)) == 5.0
