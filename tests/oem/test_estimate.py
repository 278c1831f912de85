import json

import numpy as np
import pytest

import ped_jax as pj
import helpers as H
from ped_jax._seam import trace_counts

ALL_50 = {k: 50.0 for k in H.STABLE_TRUTH}
# Offsets of 50-125 %, as in the paper's study.
UNSTABLE_OFFSETS = {"Za": 60.0, "Zeta": 50.0, "Ma": 70.0, "Mq": 100.0, "Meta": 125.0}


@pytest.fixture(scope="module")
def stable():
    return H.stable_model(), H.stable_maneuver()


@pytest.fixture(scope="module")
def unstable():
    return H.unstable_model(), H.unstable_maneuver()


def _rel_err(result, truth):
    return {k: abs(result.params[k] / truth[k] - 1.0) for k in truth}


@pytest.mark.parametrize("method", ["gauss-newton", "levenberg-marquardt"])
@pytest.mark.parametrize("schedule", [[("coupled", 20)], None])
def test_noise_free_stable_recovery(stable, method, schedule):
    model, man = stable
    r = pj.estimate(model, man, start=H.offsets(H.STABLE_TRUTH, ALL_50), schedule=schedule, method=method)
    assert r.status is pj.Status.CONVERGED, r.message
    assert r.coupling == "coupled"
    assert max(_rel_err(r, H.STABLE_TRUTH).values()) < 1e-6
    assert r.iterations <= 20
    assert np.all(np.isfinite(r.history.cost))


def test_unstable_model_is_at_paper_scale(unstable):
    model, man = unstable
    F = model.matrices()[0]
    assert 0.18 < H.time_to_double(F) < 0.22
    assert man.n_samples == 236 and abs(man.dt - 0.0125) < 1e-15


@pytest.mark.parametrize("method", ["gauss-newton", "levenberg-marquardt"])
def test_unstable_coupled_reports_divergence(unstable, method):
    model, man = unstable
    r = pj.estimate(model, man, start=H.offsets(H.UNSTABLE_TRUTH, UNSTABLE_OFFSETS),
                    schedule=[("coupled", 10)], method=method)
    assert r.status is pj.Status.DIVERGED
    assert "maneuver '3211'" in r.message and "t = " in r.message and "state" in r.message
    assert r.divergence["maneuver"] == "3211" and r.divergence["state"] in model.states
    assert 0.0 < r.divergence["time_s"] <= man.time[-1]
    assert len(r.history) >= 1
    assert np.all(np.isfinite(r.history.cost)) and np.all(np.isfinite(r.history.det_R))
    for v in r.history.params.values():
        assert np.all(np.isfinite(v))
    assert r.params == {**model.default_params(), **H.offsets(H.UNSTABLE_TRUTH, UNSTABLE_OFFSETS)}


@pytest.mark.parametrize("method", ["gauss-newton", "levenberg-marquardt"])
def test_unstable_decoupled_converges(unstable, method):
    model, man = unstable
    r = pj.estimate(model, man, start=H.offsets(H.UNSTABLE_TRUTH, UNSTABLE_OFFSETS),
                    schedule=[("decoupled", 6)], method=method)
    assert r.status is pj.Status.CONVERGED, r.summary()
    assert r.iterations <= 6
    assert max(_rel_err(r, H.UNSTABLE_TRUTH).values()) < 0.01


def test_unstable_decoupled_then_q_decoupled(unstable):
    model, man = unstable
    r = pj.estimate(model, man, start=H.offsets(H.UNSTABLE_TRUTH, UNSTABLE_OFFSETS),
                    schedule=[(pj.Coupling.decoupled(model.states), 3),
                              (pj.Coupling.decouple(model.states, "q"), 10)])
    assert r.coupling == "q decoupled"
    assert r.status is pj.Status.CONVERGED
    assert max(_rel_err(r, H.UNSTABLE_TRUTH).values()) < 0.01
    assert [s.coupling for s in r.stages] == ["decoupled", "q decoupled"]
    assert set(r.history.coupling) == {"decoupled", "q decoupled"}


def test_fallback_when_coupled_stage_diverges(unstable):
    model, man = unstable
    start = H.offsets(H.UNSTABLE_TRUTH, UNSTABLE_OFFSETS)
    start["Ma"] = 40.0  # coupled from here runs away at once
    r = pj.estimate(model, man, start=start, schedule=[("decoupled", 1), ("coupled", 5), ("q decoupled", 5)])
    assert r.stages[0].status == "max_iterations"
    assert r.stages[1].status == "diverged"
    assert r.stages[2].status == "skipped"
    assert r.fallback and "stage 1 (coupled) diverged" in r.fallback and "stage 0 (decoupled)" in r.fallback
    assert r.coupling == "decoupled"
    dec = pj.estimate(model, man, start=start, schedule=[("decoupled", 1)])
    assert r.params == dec.params
    assert r.history.coupling[-1] == "coupled"  # the failed attempt stays in the history


def test_same_shape_does_not_retrace(stable):
    model, man = stable
    start = H.offsets(H.STABLE_TRUTH, ALL_50)
    r1 = pj.estimate(model, man, start=start, schedule=[("coupled", 10)])
    n1 = trace_counts()["solve"]
    other = H.with_noise(man, {"alpha": 1e-4, "q": 1e-4}, seed=3)
    r2 = pj.estimate(model, other, start={k: v * 1.1 for k, v in start.items()}, schedule=[("coupled", 10)])
    assert trace_counts()["solve"] == n1, "a new maneuver of the same shape retraced the model"
    assert r1.params != r2.params
    longer = H.stable_maneuver(n=450)
    pj.estimate(model, longer, start=start, schedule=[("coupled", 10)])
    assert trace_counts()["solve"] == n1 + 1  # a new shape compiles anew


def test_result_reports_and_round_trips(stable, tmp_path):
    model, man = stable
    noisy = H.with_noise(man, {"alpha": 2e-4, "q": 5e-4}, seed=1)
    r = pj.estimate(model, noisy, start=H.offsets(H.STABLE_TRUTH, ALL_50), schedule=[("coupled", 20)])
    text = r.summary()
    for name in H.STABLE_TRUTH:
        assert name in text
    assert "CR std" in text and "status: converged" in text
    assert r.correlation.shape == (5, 5) and np.allclose(np.diag(r.correlation), 1.0)
    assert np.allclose(r.correlation, r.correlation.T)
    assert all(abs(rho) > 0.9 for _, _, rho in r.high_correlations)
    for k in r.free:
        assert r.std[k] > 0 and np.isclose(r.rel_std_pct[k], 100 * r.std[k] / abs(r.params[k]))
    assert r.R.shape == (2, 2) and r.R[0, 1] == 0.0
    assert np.sqrt(r.R[0, 0]) == pytest.approx(2e-4, rel=0.15)
    np.testing.assert_allclose(r.residuals[0] + r.model_outputs[0],
                               np.stack([noisy.outputs["alpha"], noisy.outputs["q"]], 1), atol=1e-14)
    path = tmp_path / "result.json"
    r.to_json(path)
    back = pj.EstimationResult.from_json(path)
    assert back.params == r.params and back.std == r.std and back.status is r.status
    np.testing.assert_array_equal(back.correlation, r.correlation)
    np.testing.assert_array_equal(back.history.cost, r.history.cost)
    assert back.summary() == r.summary()
    json.loads(r.to_json())


def test_full_covariance_option(stable):
    model, man = stable
    noisy = H.with_noise(man, {"alpha": 2e-4, "q": 5e-4}, seed=2)
    r = pj.estimate(model, noisy, start=H.offsets(H.STABLE_TRUTH, ALL_50), schedule=[("coupled", 20)],
                    covariance="full")
    assert r.converged and r.R[0, 1] != 0.0
    d = pj.estimate(model, noisy, start=H.offsets(H.STABLE_TRUTH, ALL_50), schedule=[("coupled", 20)])
    for k in H.STABLE_TRUTH:
        assert r.params[k] == pytest.approx(d.params[k], rel=0.05, abs=3 * d.std[k])


def test_singular_information_names_parameters(stable):
    model0, man = stable
    model = pj.LinearModel(
        model0.states, model0.inputs, model0.outputs, {**H.STABLE_TRUTH, "Xdead": 0.3},
        F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zde"], ["Mde"]],
    )
    r = pj.estimate(model, man, start=H.offsets(H.STABLE_TRUTH, ALL_50), schedule=[("coupled", 20)])
    assert r.status is pj.Status.SINGULAR
    assert "Xdead" in r.message and "Za" not in r.message
    assert np.isnan(r.std["Xdead"]) and np.isfinite(r.std["Za"])


def test_fixed_parameters_stay(stable):
    model, man = stable
    start = H.offsets(H.STABLE_TRUTH, ALL_50)
    r = pj.estimate(model, man, start=start, fixed=["Zde"], schedule=[("coupled", 20)])
    assert r.params["Zde"] == start["Zde"]
    assert "Zde" not in r.free and "Zde" in r.fixed and "Zde" not in r.std


def test_bounded_parameter(stable):
    model0, man = stable
    model = pj.LinearModel(
        model0.states, model0.inputs, model0.outputs,
        {**H.STABLE_TRUTH, "Mq": pj.Parameter(-2.0, bounds=(-10.0, 0.0))},
        F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zde"], ["Mde"]],
    )
    r = pj.estimate(model, man, start=H.offsets(H.STABLE_TRUTH, {"Za": 20, "Ma": 20}), schedule=[("coupled", 30)])
    assert r.converged
    assert r.params["Mq"] == pytest.approx(-2.5, rel=1e-6)


def test_two_maneuvers_jointly(stable):
    model, man = stable
    a = H.with_noise(man, {"alpha": 2e-4, "q": 5e-4}, seed=4)
    r1 = pj.estimate(model, a, start=H.offsets(H.STABLE_TRUTH, ALL_50), schedule=[("coupled", 20)])
    r2 = pj.estimate(model, [a, a], start=H.offsets(H.STABLE_TRUTH, ALL_50), schedule=[("coupled", 20)])
    assert r2.maneuvers == (a.name, a.name) and len(r2.residuals) == 2
    for k in H.STABLE_TRUTH:
        assert r2.params[k] == pytest.approx(r1.params[k], rel=1e-8)
        assert r2.std[k] == pytest.approx(r1.std[k] / np.sqrt(2), rel=1e-6)


def test_simulate_reports_divergence(unstable):
    model, man = unstable
    sim = pj.simulate(model, man, params={"Ma": 30.0})
    assert sim.diverged and "maneuver '3211'" in sim.message
    assert np.all(np.isfinite(sim.states))
    dec = pj.simulate(model, man, params={"Ma": 30.0}, coupling="decoupled")
    assert not dec.diverged
    truth = pj.simulate(model, man, coupling="decoupled")
    np.testing.assert_allclose(truth.state("q"), man.outputs["q"], atol=1e-3 * np.abs(man.outputs["q"]).max())


def test_simulate_overflow_is_reported_not_raised():
    model = pj.LinearModel(("x",), ("u",), ("x",), {"a": 400.0}, F=[["a"]], G=[[1.0]])
    t = np.arange(500) * 0.01
    man = pj.Maneuver(t, {"u": np.ones(500)}, {"x": np.zeros(500)})
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sim = pj.simulate(model, man)
    assert sim.diverged and np.all(np.isfinite(sim.states))
    assert np.abs(sim.states).max() <= 1e30


def test_state_limit_is_reported(stable):
    model0, man = stable
    model = pj.LinearModel(model0.states, model0.inputs, model0.outputs, dict(H.STABLE_TRUTH),
                           F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zde"], ["Mde"]], state_limits={"q": 0.01})
    sim = pj.simulate(model, man)
    assert sim.diverged and sim.divergence["state"] == "q"
    k = sim.divergence["sample"]
    assert abs(sim.state("q")[k]) > 0.01 and np.all(np.abs(sim.state("q")[:k]) <= 0.01)
    r = pj.estimate(model, man, schedule=[("coupled", 5)])
    assert r.status is pj.Status.DIVERGED and "state 'q'" in r.message


def test_with_parameters_copies(stable):
    model, man = stable
    m2 = model.with_parameters({"Za": -2.0, "Zde": pj.Parameter(-0.2, free=False)})
    assert m2.parameters["Za"].value == -2.0 and not m2.parameters["Zde"].free
    assert model.parameters["Za"].value == H.STABLE_TRUTH["Za"] and model.parameters["Zde"].free
    r = pj.estimate(m2, man, schedule=[("coupled", 20)])
    assert "Zde" in r.fixed and r.params["Za"] == pytest.approx(-1.5, rel=1e-6)
    with pytest.raises(ValueError, match="'Zq' is not a parameter"):
        model.with_parameters({"Zq": 1.0})
