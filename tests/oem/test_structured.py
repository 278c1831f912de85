"""Structured forward sensitivities (ped_jax._oem._structured) against dense jacfwd, and in estimate."""

import functools
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ped_jax as pj
import helpers as H
from ped_jax._seam import functions, prepare_problem, trace_counts

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "benchmarks"))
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


@functools.cache
def _xla_options() -> dict:
    """The XLA options ped_jax compiles its own programs with (docs/guides/performance.md, "Compiled
    programs"), where this XLA knows them: the test's programs hold the engine's functions, and compile
    faster so."""
    options = {"xla_cpu_use_fusion_emitters": False}
    try:
        jax.jit(lambda x: x, compiler_options=options).lower(np.float64(0.0)).compile()
    except Exception:  # noqa: BLE001  (an XLA without the option: its defaults)
        return {}
    return {"compiler_options": options}


def _fighter_maneuvers():
    return [H.unstable_maneuver(name="m1"), H.unstable_maneuver(amplitude=-0.015, name="m2")]


def _problem(model, maneuvers, start, per_maneuver):
    return prepare_problem(model, maneuvers, start=start, jacobian="structured", **(per_maneuver or {}))


def _compare(prep, couplings, seed=0):
    """max |J - J_ref| / max |J_ref| per coupling, for the structured and the dense Jacobians
    as the OEM forms them, against jacfwd of the weighted residual.  KO is an argument:
    one compiled program serves every coupling, as in the estimator."""
    ny = len(prep.problem.model.outputs)
    rng = np.random.default_rng(seed)
    W = np.stack([np.diag(rng.uniform(0.5, 2.0, ny)) for _ in prep.data])  # host arrays: no eager programs
    z = np.asarray(prep.z0) * (1.0 + 0.05 * rng.standard_normal(prep.z0.shape))
    f = functions(prep)
    args = (prep.setup.tr, prep.setup.fixed_values, prep.data)

    def all_of(z, KO, W, tr, fixed, data):
        # jacfwd as jax forms it (a vmap of jvp over the basis), with the residual's value kept
        residual = lambda zz: f["residual"](zz, KO, W, tr, fixed, data)  # noqa: E731
        r0, ref = jax.vmap(lambda v: jax.jvp(residual, (z,), (v,)), out_axes=(None, -1))(jnp.eye(z.size))
        return ref, r0, [f[f"jacobian_{j}"](z, KO, W, tr, fixed, data) for j in ("structured", "dense")]

    all_of = jax.jit(all_of, **_xla_options())
    errs = []
    for c in couplings:
        ref, r0, got = all_of(z, prep.KO(c), W, *args)
        ref = np.asarray(ref)
        scale = np.abs(ref).max()
        assert scale > 0 and np.all(np.isfinite(ref))
        for j, (r, J) in zip(("structured", "dense"), got):
            assert np.abs(np.asarray(r) - np.asarray(r0)).max() <= 1e-13 * np.abs(np.asarray(r0)).max(), (c, j)
            errs.append((f"{c} {j}", float(np.abs(np.asarray(J) - ref).max() / scale)))
    return errs


@pytest.mark.parametrize("per_maneuver,couplings", [
    (None, ["coupled", "decoupled"]),
    (dict(initial_states=["alpha", "q"], output_biases=["nz"], state_biases=["q"]),
     ["q decoupled", [["V", "q"], ["alpha", "theta"]]]),
], ids=["model", "per-maneuver"])
def test_nonlinear_longitudinal_equals_dense(per_maneuver, couplings):
    model = BM.longitudinal_model()
    ms = [BM.longitudinal_maneuver(n=120, seed=1, name="a"), BM.longitudinal_maneuver(n=120, seed=2, name="b")]
    prep = _problem(model, ms, BM.longitudinal_start(), per_maneuver)
    for label, err in _compare(prep, couplings):
        assert err <= 1e-12, (label, err)


@pytest.mark.parametrize("per_maneuver", [None, dict(initial_states=["q"], output_biases=["alpha"],
                                                      state_biases=["alpha", "q"])], ids=["model", "per-maneuver"])
def test_linear_fighter_equals_dense(per_maneuver):
    model = _fighter_with_output_gain()
    ms = _fighter_maneuvers()
    start = {**H.offsets(H.UNSTABLE_TRUTH, {"Za": 20.0, "Ma": -10.0, "Mq": 30.0, "Meta": 20.0}), "kq": 1.1}
    prep = _problem(model, ms, start, per_maneuver)
    for label, err in _compare(prep, FIGHTER_COUPLINGS, seed=1):
        assert err <= 1e-12, (label, err)


def test_diverged_simulation_equals_dense():
    """Coupled and unstable from a bad start: the integration freezes, and so do the sensitivities.
    (The problem of test_linear_fighter_equals_dense[model] from another start: the same program.)"""
    model = _fighter_with_output_gain()
    start = {**H.offsets(H.UNSTABLE_TRUTH, {"Za": 60.0, "Mq": 100.0}), "Ma": 40.0}
    prep = _problem(model, _fighter_maneuvers(), start, None)
    diverged = jax.jit(lambda z: prep.errors("coupled", z)[1][0].diverged)  # one program, not op by op
    assert bool(diverged(prep.z0))
    for label, err in _compare(prep, ["coupled"]):
        assert err <= 1e-12, (label, err)


def test_sparsity_from_the_program_and_colouring():
    model = BM.longitudinal_model()
    prep = _problem(model, [BM.longitudinal_maneuver(n=120)], BM.longitudinal_start(),
                    dict(initial_states=["q"], output_biases=["nz"]))
    sp = prep.problem.sparsity
    names = prep.problem.parameter_names  # 6 derivatives, x0_q[...], bias_nz[...]
    enters = {s: {names[k] for k, on in enumerate(sp.rows[i]) if on} for i, s in enumerate(model.states)}
    x0q = names[6]
    assert enters == {"V": {"CDa"}, "alpha": {"CLa", "CLeta"}, "q": {"Cma", "Cmq", "Cmeta", x0q}, "theta": set()}
    colours, n_colours = sp.colouring()
    assert n_colours == 4  # the q equation's three derivatives and its initial state
    assert colours[-1] == -1  # the output bias enters no state equation
    rows = np.asarray(sp.rows)
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            if np.any(rows[:, a] & rows[:, b]):
                assert colours[a] != colours[b]


def test_a_parameter_with_no_effect_at_most_points_is_still_in_the_sparsity():
    """Probing values would miss a dead-zone term; the program's dependencies do not."""
    def f(x, u, p):
        return jnp.stack([p["a"] * x[0] + p["k"] * jnp.maximum(x[0] - 10.0, 0.0) + u[0], p["b"] * x[1] + x[0]])

    model = pj.Model(("x", "y"), ("u",), ("x", "y"), f, lambda x, u, p: x, {"a": -1.0, "k": 0.5, "b": -2.0})
    t = np.arange(50) * 0.02
    man = pj.Maneuver(t, {"u": np.sin(t)}, {"x": 0.1 * np.sin(t), "y": 0.1 * np.cos(t)})
    sp = _problem(model, [man], None, None).problem.sparsity
    assert sp.rows == ((True, True, False), (False, False, True))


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
    model = pj.Model(base.states, base.inputs, base.outputs, BM.state_fn, base.output_fn, base.parameters)
    # 120 samples, as the records above: their simulation program makes these too
    ms = [BM.longitudinal_maneuver(n=120, seed=3, name="a"),
          BM.longitudinal_maneuver(n=120, amplitude=-0.02, seed=4, name="b")]
    kw = dict(start=BM.longitudinal_start(), schedule=[("decoupled", 8)], initial_states=["alpha"],
              output_biases=["nz"], state_biases=["q"])
    dense = pj.estimate(model, ms, **kw)
    structured = pj.estimate(model, ms, jacobian="structured", **kw)
    assert dense.status is pj.Status.CONVERGED, dense.summary()
    _same_estimates(dense, structured)
    n = trace_counts()["solve"]
    pj.estimate(model, [m.with_outputs({"q": m.outputs["q"] + 1e-4}) for m in ms], jacobian="structured", **kw)
    assert trace_counts()["solve"] == n, "new data of the same shape retraced the structured estimation"


def test_bad_jacobian_option():
    t = np.arange(50) * 0.02  # NumPy data (the option is refused before anything runs): nothing to compile
    model, man = H.stable_model(), pj.Maneuver(t, {"de": np.sin(t)}, {"alpha": np.zeros(50), "q": np.zeros(50)})
    with pytest.raises(ValueError, match="jacobian"):
        pj.estimate(model, man, jacobian="sparse")
    with pytest.raises(ValueError, match="jacobian"):
        pj.estimate_batch(model, [man], jacobian=None)
