import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import ped_jax as pj
from helpers import PAPER_F, PAPER_FSTAR, PAPER_KO, PAPER_STATES

S4 = PAPER_STATES


def test_constructors_and_labels():
    assert pj.Coupling.coupled(S4).is_coupled
    assert np.array_equal(pj.Coupling.coupled(S4).KO, np.ones((4, 4)))
    assert np.array_equal(pj.Coupling.decoupled(S4).KO, np.eye(4))
    assert np.array_equal(pj.Coupling.decoupled(S4).KOI, 1 - np.eye(4))
    c = pj.Coupling.decouple(S4, "x3")
    assert np.array_equal(c.KO, PAPER_KO)
    assert c.label == "x3 decoupled"
    assert pj.Coupling.from_groups(S4, [["x1", "x2", "x4"]]) == c
    assert pj.Coupling.from_matrix(S4, PAPER_KO) == c
    assert hash(pj.Coupling.from_matrix(S4, PAPER_KO)) == hash(c)
    assert c.group_names == (("x1", "x2", "x4"), ("x3",))


@pytest.mark.parametrize(
    "KO, rule",
    [
        (np.array([[1, 2], [0, 1]]), "(2b)"),
        (np.array([[1, 0.5], [0, 1]]), "(2b)"),
        (np.array([[0, 0], [0, 1]]), "(2c)"),
        (np.array([[1, 1], [0, 1]]), "(2d)"),  # not symmetric
        (np.array([[1, 1, 0], [1, 1, 1], [0, 1, 1]]), "(2d)"),  # not transitive
    ],
)
def test_rule_violations_name_the_rule(KO, rule):
    states = tuple(f"s{i}" for i in range(KO.shape[0]))
    with pytest.raises(ValueError, match=rf"rule {rule.replace('(', r'[(]').replace(')', r'[)]')}"):
        pj.Coupling.from_matrix(states, KO)


def test_rule_2d_names_indices():
    with pytest.raises(ValueError, match=r"i,j,k = 1,0,2"):
        pj.Coupling.from_matrix(("a", "b", "c"), [[1, 1, 0], [1, 1, 1], [0, 1, 1]])


def test_rule_2e_koi():
    KO = np.eye(2)
    with pytest.raises(ValueError, match=r"rule \(2e\)"):
        pj.Coupling.from_matrix(("a", "b"), KO, KOI=np.zeros((2, 2)))
    assert pj.Coupling.from_matrix(("a", "b"), KO, KOI=1 - KO).is_decoupled


def test_bad_groups():
    with pytest.raises(ValueError, match="unknown state 'z'"):
        pj.Coupling.from_groups(S4, [["x1", "z"]])
    with pytest.raises(ValueError, match="disjoint"):
        pj.Coupling(S4, [(0, 1), (1, 2, 3)])
    with pytest.raises(ValueError, match="shape"):
        pj.Coupling.from_matrix(S4, np.eye(3))


@st.composite
def partitions(draw):
    n = draw(st.integers(1, 8))
    labels = draw(st.lists(st.integers(0, n - 1), min_size=n, max_size=n))
    perm = draw(st.permutations(range(n)))
    return n, [labels[perm[i]] for i in range(n)]


@settings(max_examples=200, deadline=None)
@given(partitions())
def test_partitions_round_trip(part):
    n, labels = part
    states = tuple(f"s{i}" for i in range(n))
    groups = {}
    for i, g in enumerate(labels):
        groups.setdefault(g, []).append(states[i])
    c = pj.Coupling.from_groups(states, groups.values())
    KO = c.KO
    # rules (2b)-(2e) hold, and KO is exactly "same group"
    assert set(np.unique(KO)) <= {0, 1}
    assert np.all(np.diag(KO) == 1)
    assert np.array_equal(KO, KO.T)
    assert np.array_equal((KO @ KO > 0).astype(int), KO)  # transitive
    assert np.array_equal(c.KOI, 1 - KO)
    same = np.equal.outer(np.array(labels), np.array(labels)).astype(int)
    assert np.array_equal(KO, same)
    # matrix -> groups -> matrix
    back = pj.Coupling.from_matrix(states, KO)
    assert back == c and np.array_equal(back.KO, KO)
    assert sorted(sum(map(list, c.groups), [])) == list(range(n))
    assert c.is_coupled == (len(set(labels)) == 1)
    assert c.is_decoupled == (len(set(labels)) == n)


@settings(max_examples=100, deadline=None)
@given(st.integers(2, 6), st.data())
def test_non_equivalence_matrices_are_rejected(n, data):
    KO = np.array(data.draw(st.lists(st.lists(st.integers(0, 1), min_size=n, max_size=n), min_size=n, max_size=n)))
    np.fill_diagonal(KO, 1)
    is_equivalence = np.array_equal(KO, KO.T) and np.array_equal((KO @ KO > 0).astype(int), KO)
    states = tuple(f"s{i}" for i in range(n))
    if is_equivalence:
        assert np.array_equal(pj.Coupling.from_matrix(states, KO).KO, KO)
    else:
        with pytest.raises(ValueError, match=r"rule \(2d\)"):
            pj.Coupling.from_matrix(states, KO)


def _paper_model():
    names = [[f"f{i}{j}" for j in range(4)] for i in range(4)]
    params = {names[i][j]: float(PAPER_F[i, j]) for i in range(4) for j in range(4) if PAPER_F[i, j] != 0}
    F = [[names[i][j] if PAPER_F[i, j] != 0 else 0.0 for j in range(4)] for i in range(4)]
    return pj.LinearModel(S4, ("u",), S4, params, F=F, G=[[1.0], [0.0], [0.0], [0.0]])


def test_paper_example_decoupled_matrix():
    """F and KO (third equation decoupled) give exactly the paper's F*; F* is Hurwitz."""
    model = _paper_model()
    c = pj.Coupling.decouple(S4, "x3")
    F, *_ = model.matrices()
    assert np.array_equal(F, PAPER_F)
    Fstar = F * c.KO
    assert np.array_equal(Fstar, PAPER_FSTAR)
    assert np.linalg.eigvals(PAPER_F).real.max() > 0
    assert np.linalg.eigvals(Fstar).real.max() < 0
    # The model's decoupled derivative is F*x + (F∘KOI) y + G u.
    import jax.numpy as jnp
    p = {k: jnp.float64(v) for k, v in model.default_params().items()}
    x = jnp.array([0.3, -0.2, 0.5, 0.1])
    y = jnp.array([1.0, 2.0, -1.0, 0.5])
    u = jnp.array([0.7])
    KO = jnp.asarray(c.KO, dtype=jnp.float64)
    xdot = model.derivative(x, y, u, p, KO)
    expect = PAPER_FSTAR @ np.asarray(x) + (PAPER_F * c.KOI) @ np.asarray(y) + np.array([0.7, 0, 0, 0])
    np.testing.assert_allclose(np.asarray(xdot), expect, rtol=0, atol=1e-15)
    # the generic per-group evaluation of a nonlinear model agrees
    generic = pj.Model.derivative(model, x, y, u, p, KO)
    np.testing.assert_allclose(np.asarray(generic), expect, rtol=0, atol=1e-15)
