"""Start values by equation error: no integration, so unstable aircraft too; they seed the OEM."""

import math
import os

import jax.numpy as jnp
import numpy as np
import pytest

import ped_jax as pj
from ped_jax import _equation_error as EE
from ped_jax.examples import UNSTABLE_TRUTH, unstable_linear_maneuver, unstable_linear_model

CUSTOMARY = {"Za": -1.9, "Zeta": -0.23, "Ma": 41.0, "Mq": -3.0, "Meta": 27.0}  # the README's, 50-125 % off
SCHEDULE = [("decoupled", 3), ("q decoupled", 6)]
RECORD = os.environ.get("PED_JAX_HFB320")


def test_savitzky_golay_passes_cubics_with_their_slopes_up_to_the_ends():
    t = np.arange(40) * 0.05
    y = np.column_stack([1 + 2 * t - 3 * t**2 + 0.5 * t**3, np.full_like(t, 4.0)])
    values, slopes = EE.savitzky_golay(jnp.asarray(y), 0.05, 9)
    np.testing.assert_allclose(np.asarray(values), y, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(slopes)[:, 0], 2 - 6 * t + 1.5 * t**2, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(slopes)[:, 1], 0.0, atol=1e-10)


def test_noise_free_unstable_data_give_the_truth_without_integrating():
    r = pj.equation_error(unstable_linear_model(), unstable_linear_maneuver(), start=CUSTOMARY, window=1)
    assert r.converged and r.coupling == "equation error" and r.outputs == ("alpha_dot", "q_dot", "theta_dot")
    for n, v in UNSTABLE_TRUTH.items():
        assert r.params[n] == pytest.approx(v, rel=5e-3), n  # the trapezoidal rule's error
    assert all(math.isfinite(r.std[n]) and math.isfinite(r.std_corrected[n]) for n in r.free)


@pytest.fixture(scope="module")
def noisy():
    return unstable_linear_maneuver(noise={"alpha": 2e-4, "q": 5e-4, "theta": 1e-4}, seed=1)


def test_equation_error_starts_reach_the_customary_starts_estimates(noisy):
    model = unstable_linear_model()
    ee = pj.equation_error(model, noisy, start=CUSTOMARY)
    assert all(abs(ee.params[n] / UNSTABLE_TRUTH[n] - 1) < 0.25 for n in ee.free), ee.params  # biased, close
    from_ee = pj.estimate(model, noisy, start=ee.estimates, schedule=SCHEDULE)
    customary = pj.estimate(model, noisy, start=CUSTOMARY, schedule=SCHEDULE)
    assert from_ee.converged and customary.converged
    for n in model.parameter_names:
        assert from_ee.params[n] == pytest.approx(customary.params[n], rel=1e-6), n
    text = ee.summary()
    assert "equation error" in text and "q_dot" in text
    assert pj.EstimationResult.from_json(ee.to_json()).summary() == text


def test_new_data_of_the_same_shape_do_not_retrace(noisy):
    model = unstable_linear_model()
    pj.equation_error(model, noisy, start=CUSTOMARY)
    before = dict(EE.TRACES)
    other = unstable_linear_maneuver(noise={"alpha": 2e-4, "q": 5e-4, "theta": 1e-4}, seed=2)
    pj.equation_error(model, other, start={"Ma": 30.0})
    assert EE.TRACES == before


def test_measured_derivatives_replace_the_smoothed_ones(noisy):
    model = unstable_linear_model()
    qdot = np.gradient(noisy["q"], noisy.dt) + 0.3  # a deliberately offset "measurement"
    m = noisy.with_outputs({"q_meas_dot": qdot})
    plain = pj.equation_error(model, m, start=CUSTOMARY)
    named = pj.equation_error(model, m, start=CUSTOMARY, derivatives={"q": "q_meas_dot"})
    np.testing.assert_allclose(named.residuals[0][:, 1] + named.model_outputs[0][:, 1],
                               0.5 * (qdot[1:] + qdot[:-1]), rtol=1e-12)
    assert named.params["Ma"] != pytest.approx(plain.params["Ma"], rel=1e-3)


def test_bad_input_names_the_field(noisy):
    model = unstable_linear_model()
    with pytest.raises(ValueError, match="window: must be 1 \\(no smoothing\\) or an odd integer"):
        pj.equation_error(model, noisy, window=10)
    with pytest.raises(ValueError, match=r"state\(s\) \['theta'\] not measured"):
        pj.equation_error(model, pj.Maneuver(noisy.time, noisy.inputs,
                                             {k: v for k, v in noisy.outputs.items() if k != "theta"}))
    with pytest.raises(ValueError, match=r"derivatives\['q'\]: maneuver '3211' has no channel 'qd'"):
        pj.equation_error(model, noisy, derivatives={"q": "qd"})
    with pytest.raises(ValueError, match="start: \\['Xx'\\] not parameters"):
        pj.equation_error(model, noisy, start={"Xx": 1.0})
    with pytest.raises(TypeError, match="model: expected a ped_jax.Model"):
        pj.equation_error("model", noisy)


@pytest.mark.skipif(not RECORD, reason="PED_JAX_HFB320 is not set (the HFB-320 record is optional)")
def test_hfb320_equation_error_starts_reach_the_customary_estimates():
    from ped_jax.models import hfb320

    m = hfb320.load_record(RECORD)
    ee = pj.equation_error(hfb320.model(), m)  # qdot is measured: it is q's derivative
    assert ee.converged and 2.0 < ee.params["CLal"] < 4.0 and ee.params["Cmal"] < 0
    a = pj.estimate(hfb320.model(), m, schedule=[("coupled", 30)])
    b = pj.estimate(hfb320.model(), m, start=ee.estimates, schedule=[("coupled", 30)])
    assert a.converged and b.converged
    for n in a.free:
        assert b.params[n] == pytest.approx(a.params[n], rel=1e-5, abs=1e-7), n
