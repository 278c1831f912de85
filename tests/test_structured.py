"""Structured forward sensitivities (ped_jax._structured) against dense jacfwd, and in estimate."""

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ped_jax as pj
import helpers as H
from ped_jax import _structured as S
from ped_jax._coupling import resolve_coupling
from ped_jax._estimate import _Options, _setup
from ped_jax._problem import residuals, weighted

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
import models as BM  # noqa: E402  (the paper-like nonlinear longitudinal model)

LONG_COUPLINGS = ["coupled", "q decoupled", [["V", "q"], ["alpha", "theta"]], "decoupled"]
FIGHTER_COUPLINGS = ["coupled", "q decoupled", "decoupled"]


def _fighter_with_output_gain():
    """The unstable fighter, plus a free gain of the q sensor: a parameter in no state equation."""
    return pj.LinearModel(
        states=("alpha", "q", "theta"), inputs=("eta",), outputs=("alpha", "q", "theta"),
        parameters={**H.UNSTABLE_TRUTH, "kq": 1.0},
        F=[["Za", 1.0, 0.0], ["Ma", "Mq", 0.0], [0.0, 1.0, 0.0]], G=[["Zeta"], ["Meta"], [0.0]],
        H=[[1.0, 0.0, 0.0], [0.0, "kq", 0.0], [0.0, 0.0, 1.0]],
    )


def _problem(model, maneuvers, start, per_maneuver):
    kw = dict(initial_states=None, output_biases=None, state_biases=None)
    if per_maneuver:
        kw = per_maneuver
    o = _Options(start, (), None, "gauss-newton", "diagonal", "rk4", 20, 1e-6, 10.0,
                 kw["initial_states"], kw["output_biases"], kw["state_biases"], False, "structured")
    return _setup(model, maneuvers, o)


def _compare(setup, data, couplings, seed=0, through_jacfwd=True):
    """max |J_structured - J_dense| / max |J_dense| per coupling: the structured Jacobian as
    optimistix gets it (jax.linearize of the custom_jvp) and, for the first coupling, by jacfwd."""
    struct, tr, fixed = setup.struct, setup.tr, setup.fixed_values
    ny = len(struct.model.outputs)
    rng = np.random.default_rng(seed)
    W = jnp.asarray(np.stack([np.diag(rng.uniform(0.5, 2.0, ny)) for _ in data]))
    z = setup.z0 * (1.0 + 0.05 * jnp.asarray(rng.standard_normal(setup.z0.shape)))
    cs = [resolve_coupling(c, struct.model.states) for c in couplings]

    @jax.jit
    def both(z, W, tr, fixed, data):
        out = []
        for k, c in enumerate(cs):
            def r(zz):
                return weighted(residuals(struct, c, tr.theta(struct.kinds, zz), fixed, data)[0], W)

            fn = S.structured_residual(struct, c)
            dense = jax.jacfwd(r)(z)
            f_lin, lin = jax.linearize(lambda zz: fn(zz, W, tr, fixed, data), z)  # what optimistix does
            Js = [jax.vmap(lin)(jnp.eye(z.shape[0])).T]
            if k == 0 and through_jacfwd:  # and jacfwd through the custom_jvp, once
                Js.append(jax.jacfwd(lambda zz: fn(zz, W, tr, fixed, data))(z))
            out.append((dense, *Js, (f_lin - r(z)) / jnp.max(jnp.abs(r(z)))))
        return out

    errs = []
    for c, (dense, *rest) in zip(cs, both(z, W, tr, fixed, data)):
        *others, dr = rest
        dense = np.asarray(dense)
        scale = np.abs(dense).max()
        assert scale > 0 and np.all(np.isfinite(dense))
        assert np.abs(np.asarray(dr)).max() <= 1e-13, c  # the same residual values
        for J in others:
            errs.append((c.label, float(np.abs(np.asarray(J) - dense).max() / scale)))
    return errs


@pytest.mark.parametrize("per_maneuver,couplings", [
    (None, ["coupled", "decoupled"]),
    (dict(initial_states=["alpha", "q"], output_biases=["nz"], state_biases=["q"]),
     ["q decoupled", [["V", "q"], ["alpha", "theta"]]]),
], ids=["model", "per-maneuver"])
def test_nonlinear_longitudinal_equals_dense(per_maneuver, couplings):
    model = BM.longitudinal_model()
    ms = [BM.longitudinal_maneuver(n=120, seed=1, name="a"), BM.longitudinal_maneuver(n=120, seed=2, name="b")]
    setup, data = _problem(model, ms, BM.longitudinal_start(), per_maneuver)
    for label, err in _compare(setup, data, couplings, through_jacfwd=False):
        assert err <= 1e-12, (label, err)


@pytest.mark.parametrize("per_maneuver", [None, dict(initial_states=["q"], output_biases=["alpha"],
                                                      state_biases=["alpha", "q"])], ids=["model", "per-maneuver"])
def test_linear_fighter_equals_dense(per_maneuver):
    model = _fighter_with_output_gain()
    ms = [H.unstable_maneuver(name="m1"), H.unstable_maneuver(amplitude=-0.015, name="m2")]
    start = {**H.offsets(H.UNSTABLE_TRUTH, {"Za": 20.0, "Ma": -10.0, "Mq": 30.0, "Meta": 20.0}), "kq": 1.1}
    setup, data = _problem(model, ms, start, per_maneuver)
    for label, err in _compare(setup, data, FIGHTER_COUPLINGS, seed=1):
        assert err <= 1e-12, (label, err)


def test_diverged_simulation_equals_dense():
    """Coupled and unstable from a bad start: the integration freezes, and so do the sensitivities."""
    model = H.unstable_model()
    start = {**H.offsets(H.UNSTABLE_TRUTH, {"Za": 60.0, "Mq": 100.0}), "Ma": 40.0}
    setup, data = _problem(model, [H.unstable_maneuver()], start, None)
    c = resolve_coupling("coupled", model.states)
    div = residuals(setup.struct, c, setup.tr.theta(setup.struct.kinds, setup.z0), setup.fixed_values, data)[1]
    assert bool(div[0].diverged)
    for label, err in _compare(setup, data, ["coupled"]):
        assert err <= 1e-12, (label, err)


def test_tangents_of_the_other_arguments_fall_back_to_forward_mode():
    model = H.unstable_model()
    setup, data = _problem(model, [H.unstable_maneuver(n=60)], H.offsets(H.UNSTABLE_TRUTH, {"Ma": 10.0}), None)
    struct, tr, fixed = setup.struct, setup.tr, setup.fixed_values
    c = resolve_coupling("decoupled", model.states)
    fn = S.structured_residual(struct, c)
    W = jnp.eye(3)[None] * 2.0
    dz, dW = jnp.ones_like(setup.z0), jnp.eye(3)[None] * 0.1

    def plain(z, W):
        return weighted(residuals(struct, c, tr.theta(struct.kinds, z), fixed, data)[0], W)

    got = jax.jit(lambda z, W: jax.jvp(lambda a, b: fn(a, b, tr, fixed, data), (z, W), (dz, dW)))(setup.z0, W)
    want = jax.jit(lambda z, W: jax.jvp(plain, (z, W), (dz, dW)))(setup.z0, W)
    for a, b in zip(got, want):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12 * float(jnp.abs(b).max()))


def test_sparsity_and_colouring():
    model = BM.longitudinal_model()
    setup, data = _problem(model, [BM.longitudinal_maneuver(n=120)],
                           BM.longitudinal_start(), dict(initial_states=["q"], output_biases=["nz"], state_biases=None))
    sp = setup.struct.sparsity
    free = setup.struct.free
    enters = {s: {free[k] for k, on in enumerate(sp.rows[i]) if on} for i, s in enumerate(model.states)}
    assert enters == {"V": {"CDa"}, "alpha": {"CLa", "CLeta"}, "q": {"Cma", "Cmq", "Cmeta"}, "theta": set()}
    n = setup.struct.n_free  # 6 derivatives, x0_q, bias_nz
    for coupling, n_colours in (("coupled", 7), ("q decoupled", 4), ("decoupled", 4)):
        c = resolve_coupling(coupling, model.states)
        pl = S.plan(sp, c, 0, n)
        assert pl.n_colours == n_colours, coupling
        moved = sp.groups_moved(c, 0, n)
        assert pl.colours[-1] == -1 and not moved[-1]  # the output bias moves no state
        for a in range(n):
            for b in range(a + 1, n):
                if moved[a] & moved[b]:
                    assert pl.colours[a] != pl.colours[b]


def _same_estimates(a, b, rel=1e-8, per_maneuver=True):
    assert a.status is b.status and a.iterations == b.iterations and a.coupling == b.coupling
    for k in a.free:
        assert a.params[k] == pytest.approx(b.params[k], rel=rel), k
        assert a.std[k] == pytest.approx(b.std[k], rel=1e-6), k
    for m in a.maneuver_params if per_maneuver else ():
        for k, v in a.maneuver_params[m].items():
            assert v == pytest.approx(b.maneuver_params[m][k], rel=rel, abs=1e-12), (m, k)


def test_estimate_structured_equals_dense_unstable_fighter():
    model, man = H.unstable_model(), H.unstable_maneuver()
    start = H.offsets(H.UNSTABLE_TRUTH, {"Za": 60.0, "Zeta": 50.0, "Ma": 70.0, "Mq": 100.0, "Meta": 125.0})
    kw = dict(start=start, schedule=[("decoupled", 4), ("q decoupled", 10)], initial_states=["q"],
              method="levenberg-marquardt")
    dense = pj.estimate(model, man, **kw)
    structured = pj.estimate(model, man, jacobian="structured", **kw)
    assert dense.status is pj.Status.CONVERGED
    _same_estimates(dense, structured)
    batch = pj.estimate_batch(model, [man, man.with_outputs({}, name="copy")], jacobian="structured", **kw)
    for r in batch:
        _same_estimates(dense, r, per_maneuver=False)
        assert r.maneuver_params[r.maneuvers[0]] == pytest.approx(dense.maneuver_params["3211"], rel=1e-8)


def test_estimate_structured_equals_dense_nonlinear_and_does_not_retrace():
    base = BM.longitudinal_model()
    calls = []

    def f(x, u, p):
        calls.append(1)
        return BM.state_fn(x, u, p)

    model = pj.Model(base.states, base.inputs, base.outputs, f, base.output_fn, base.parameters)
    ms = [BM.longitudinal_maneuver(n=150, seed=3, name="a"),
          BM.longitudinal_maneuver(n=150, amplitude=-0.02, seed=4, name="b")]
    kw = dict(start=BM.longitudinal_start(), schedule=[("decoupled", 8)], initial_states=["alpha"],
              output_biases=["nz"], state_biases=["q"])
    dense = pj.estimate(model, ms, **kw)
    structured = pj.estimate(model, ms, jacobian="structured", **kw)
    assert dense.status is pj.Status.CONVERGED, dense.summary()
    _same_estimates(dense, structured)
    n = len(calls)
    pj.estimate(model, [m.with_outputs({"q": m.outputs["q"] + 1e-4}) for m in ms], jacobian="structured", **kw)
    assert len(calls) == n, "new data of the same shape retraced the structured estimation"


def test_bad_jacobian_option():
    model, man = H.stable_model(), H.stable_maneuver(n=50)
    with pytest.raises(ValueError, match="jacobian"):
        pj.estimate(model, man, jacobian="sparse")
    with pytest.raises(ValueError, match="jacobian"):
        pj.estimate_batch(model, [man], jacobian=None)
