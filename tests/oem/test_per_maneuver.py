"""Per-maneuver initial states and biases; several maneuvers; R per maneuver."""

import numpy as np
import pytest

import ped_jax as pj
import helpers as H

PLANTED = {
    "m1": {"x0_alpha": 0.012, "x0_q": -0.03, "dot_bias_q": 0.04, "bias_alpha": 0.003},
    "m2": {"x0_alpha": -0.008, "x0_q": 0.02, "dot_bias_q": -0.025, "bias_alpha": -0.002},
}


def _planted_maneuver(name, n, amplitude):
    """Noise-free data with planted initial states, a q-equation bias and an alpha sensor offset."""
    v = PLANTED[name]
    t = np.arange(n) * 0.02
    de = H.multistep_3211(t, 0.5, 0.5, amplitude)
    p = H.STABLE_TRUTH
    truth = pj.LinearModel(("alpha", "q"), ("de", "one"), ("alpha", "q"), {},
                           F=[[p["Za"], 1.0], [p["Ma"], p["Mq"]]],
                           G=[[p["Zde"], 0.0], [p["Mde"], v["dot_bias_q"]]])
    blank = pj.Maneuver(t, {"de": de, "one": np.ones(n)}, {},
                        initial_state={"alpha": v["x0_alpha"], "q": v["x0_q"]})
    sim = pj.simulate(truth, blank)
    return pj.Maneuver(t, {"de": de}, {"alpha": sim.state("alpha") + v["bias_alpha"], "q": sim.state("q")},
                       name=name)


@pytest.fixture(scope="module")
def maneuvers():
    return [_planted_maneuver("m1", 400, 0.02), _planted_maneuver("m2", 300, -0.03)]


@pytest.mark.parametrize("method", ["gauss-newton", "levenberg-marquardt"])
def test_planted_initial_states_and_biases_are_recovered(maneuvers, method):
    model = H.stable_model()
    r = pj.estimate(model, maneuvers, start=H.offsets(H.STABLE_TRUTH, {k: 30.0 for k in H.STABLE_TRUTH}),
                    schedule=[("coupled", 30)], method=method, initial_states=["alpha", "q"],
                    output_biases=["alpha"], state_biases=["q"])
    assert r.status is pj.Status.CONVERGED, r.summary()
    for k, v in H.STABLE_TRUTH.items():
        assert r.params[k] == pytest.approx(v, rel=1e-6)
    for m, planted in PLANTED.items():
        for name, v in planted.items():
            assert r.maneuver_params[m][name] == pytest.approx(v, rel=1e-6, abs=1e-10), (m, name)
            assert r.maneuver_std[m][name] > 0
    # kept apart from the aerodynamic parameters, but in the correlation matrix
    assert set(r.params) == set(H.STABLE_TRUTH) and set(r.std) == set(H.STABLE_TRUTH)
    assert "x0_q[m2]" in r.maneuver_free and "x0_q[m2]" in r.correlation_names
    assert r.correlation.shape == (5 + 8, 5 + 8)
    assert "dot_bias_q" in r.summary() and "m2" in r.summary()
    back = pj.EstimationResult.from_json(r.to_json())
    assert back.maneuver_params == r.maneuver_params and back.maneuver_std == r.maneuver_std


def test_fixed_per_maneuver_parameters(maneuvers):
    model = H.stable_model()
    r = pj.estimate(model, maneuvers, schedule=[("coupled", 30)], initial_states=["alpha", "q"],
                    output_biases=["alpha"], state_biases=["q"],
                    start={"x0_q[m1]": PLANTED["m1"]["x0_q"], "bias_alpha": 0.001},
                    fixed=["x0_q[m1]", "bias_alpha"])
    assert "x0_q[m1]" not in r.maneuver_free and "x0_q[m2]" in r.maneuver_free
    assert r.maneuver_params["m1"]["x0_q"] == PLANTED["m1"]["x0_q"]
    assert r.maneuver_params["m1"]["bias_alpha"] == r.maneuver_params["m2"]["bias_alpha"] == 0.001
    assert "bias_alpha" not in r.maneuver_std["m1"]


def test_default_initial_state_is_first_measured_sample(maneuvers):
    model = H.stable_model()
    r = pj.estimate(model, maneuvers, schedule=[("coupled", 30)], initial_states={"q": None})
    assert r.maneuver_params["m1"]["x0_q"] != pytest.approx(maneuvers[0].outputs["q"][0])  # estimated
    r0 = pj.estimate(model, maneuvers, schedule=[("coupled", 1)], initial_states=["q"], fixed=["x0_q"])
    assert r0.maneuver_params["m1"]["x0_q"] == maneuvers[0].outputs["q"][0]


def test_R_per_maneuver(maneuvers):
    model = H.stable_model()
    noisy = [H.with_noise(maneuvers[0], {"alpha": 1e-4, "q": 2e-4}, 1).with_outputs({}, name="a"),
             H.with_noise(maneuvers[1], {"alpha": 1e-3, "q": 2e-3}, 2).with_outputs({}, name="b")]
    kw = dict(schedule=[("coupled", 30)], initial_states=["alpha", "q"], output_biases=["alpha"],
              state_biases=["q"])
    common = pj.estimate(model, noisy, **kw)
    per = pj.estimate(model, noisy, R_per_maneuver=True, **kw)
    assert common.R.shape == (2, 2) and per.R.shape == (2, 2, 2)
    assert np.sqrt(per.R[0, 0, 0]) == pytest.approx(1e-4, rel=0.2)
    assert np.sqrt(per.R[1, 0, 0]) == pytest.approx(1e-3, rel=0.2)
    # weighting each maneuver by its own noise gives tighter bounds than the pooled R
    assert all(per.std[k] < common.std[k] for k in H.STABLE_TRUTH)
    for k, v in H.STABLE_TRUTH.items():
        assert per.params[k] == pytest.approx(v, abs=4 * per.std[k])


def test_bad_per_maneuver_names(maneuvers):
    model = H.stable_model()
    with pytest.raises(ValueError, match=r"initial_states: 'w' is not a state"):
        pj.estimate(model, maneuvers, initial_states=["w"])
    with pytest.raises(ValueError, match=r"output_biases: 'nz' is not an output"):
        pj.estimate(model, maneuvers, output_biases=["nz"])
    with pytest.raises(ValueError, match=r"start: 'x0_q\[m3\]' is not a parameter"):
        pj.estimate(model, maneuvers, initial_states=["q"], start={"x0_q[m3]": 0.0})
    with pytest.raises(ValueError, match=r"names must be unique"):
        pj.estimate(model, [maneuvers[0], maneuvers[0]], initial_states=["q"])
