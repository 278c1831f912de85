"""Sines and cosines held once per value in a batch's Jacobian (ped_jax._model._hold)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ped_jax as pj
from helpers import NONLINEAR_TRUTH, nonlinear_maneuver, nonlinear_model, offsets
from ped_jax._seam import hold_trigonometry, prepare_problem


def _equations(x, u, p):
    a, q, th = x[0], x[1], x[2]
    inner = jax.jit(lambda v: jnp.cos(v) * jnp.tan(0.5 * v))  # a nested jit is inlined
    return jnp.stack([p["k"] * jnp.sin(a) + q * jnp.cos(th), inner(a) - jnp.sin(q) ** 2,
                      jnp.exp(-a) * jnp.cos(u[0] * p["k"])])


X = jnp.array([0.3, -0.7, 1.9])
U = jnp.array([0.25])
P = {"k": jnp.float64(1.7)}


def test_the_held_equations_give_the_same_values_and_jacobians():
    held = hold_trigonometry(_equations)
    np.testing.assert_array_equal(held(X, U, P), _equations(X, U, P))
    for argnums in (0, 2):
        J0 = jax.jacfwd(_equations, argnums=argnums)(X, U, P)
        J1 = jax.jacfwd(held, argnums=argnums)(X, U, P)
        for a, b in zip(jax.tree_util.tree_leaves(J0), jax.tree_util.tree_leaves(J1)):
            np.testing.assert_allclose(b, a, rtol=1e-14, atol=1e-15)
    xs = X[None, :] + 0.1 * jnp.arange(8.0)[:, None]
    batched = jax.jit(jax.vmap(jax.jacfwd(held), (0, None, None)))(xs, U, P)
    np.testing.assert_allclose(batched, jax.vmap(jax.jacfwd(_equations), (0, None, None))(xs, U, P),
                               rtol=1e-14, atol=1e-15)


def test_a_value_closed_over_under_differentiation_is_held_too():
    def f(s):
        return hold_trigonometry(lambda x: jnp.sin(s * x) + jnp.cos(x) / s)(X)

    def g(s):
        return jnp.sin(s * X) + jnp.cos(X) / s

    np.testing.assert_allclose(jax.jacfwd(f)(2.0), jax.jacfwd(g)(2.0), rtol=1e-14)


def test_nan_stays_nan_and_complex_values_are_left_alone():
    held = hold_trigonometry(lambda x: (jnp.sin(x), jnp.cos(x)))
    s, c = held(jnp.array([jnp.nan, 0.0]))
    assert np.isnan(s[0]) and np.isnan(c[0]) and s[1] == 0.0 and c[1] == 1.0
    z = jnp.array([1.0 + 1.0j])
    np.testing.assert_array_equal(hold_trigonometry(jnp.cos)(z), jnp.cos(z))


def _fusions_with_sines(fn, *args):
    """The output shapes of the compiled program's fusions that compute a sine or cosine."""
    text = jax.jit(fn).lower(*args).compile().as_text()
    shapes = []
    for block in re.split(r"\n(?=\S.*\{\n)", text):
        if " sine(" in block or " cosine(" in block:
            root = next((line for line in block.splitlines() if "ROOT" in line), "")
            shapes.append(re.search(r"= \(?f64\[([0-9,]*)\]", root).group(1) if "f64[" in root else "")
    return shapes


def test_the_sines_of_a_batched_jacobian_are_computed_once_per_lane_not_once_per_column():
    """Why the hold exists: XLA's CPU fusion recomputes sin/cos in each column's consumer."""
    lanes = 16
    xs = X[None, :] + 0.01 * jnp.arange(lanes)[:, None]
    jac = lambda f: jax.vmap(jax.jacfwd(f), (0, None, None))  # noqa: E731
    plain = _fusions_with_sines(jac(_equations), xs, U, P)
    held = _fusions_with_sines(jac(hold_trigonometry(_equations)), xs, U, P)
    size = lambda shape: int(np.prod([int(n) for n in shape.split(",") if n]))  # noqa: E731
    assert held and all(size(s) <= lanes for s in held), f"sines recomputed per Jacobian column: {held}"
    if jax.default_backend() == "cpu":  # the behaviour the hold works around; it tells when XLA changes
        assert any(size(s) > lanes for s in plain), plain


def test_a_batch_agrees_with_one_estimate_alone_and_the_held_jacobian_with_the_plain_one():
    start = offsets(NONLINEAR_TRUTH, {"Ma": 30.0, "Mq": -25.0})
    ms = [nonlinear_maneuver(name=f"m{k}", amplitude=0.05 + 0.01 * k) for k in range(2)]
    batch = pj.estimate_batch(nonlinear_model(), ms, start=start)
    for m, b in zip(ms, batch):
        one = pj.estimate(nonlinear_model(), m, start=start)
        for k in one.free:
            assert b.params[k] == pytest.approx(one.params[k], rel=1e-11)
    prep = prepare_problem(nonlinear_model(), ms[:1], start=start)
    r0, J0 = prep.jacobian("decoupled")
    r1, J1 = prep.jacobian("decoupled", hold=True)
    np.testing.assert_allclose(r1, r0, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(J1, J0, rtol=1e-13, atol=1e-13)
