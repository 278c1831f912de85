"""Start values by equation error: no integration, so unstable aircraft too; they seed the OEM."""

import math
import os

import jax.numpy as jnp
import numpy as np
import pytest

import helpers as H
import ped_jax as pj
from ped_jax._oem import _equation_error as EE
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


def _stable_3211(n=120, seed=0):
    """A 3211 record of the two-state alpha, q model (H.stable_model), 120 samples, with sensor noise."""
    return H.with_noise(H.stable_maneuver(n=n, dt=0.05), {"alpha": 1e-4, "q": 1e-3}, seed)


def test_a_dead_state_channel_is_refused_as_estimate_refuses_it():
    model, m = H.stable_model(), _stable_3211()
    dead = m.with_outputs({"alpha": np.full(m.n_samples, 0.05)})  # a vane stuck at 0.05 rad
    msg = (r"maneuver 'stable seed 0': channel 'alpha' is constant \(0.05\) over the whole maneuver: "
           "a dead sensor carries no information")
    with pytest.raises(ValueError, match=msg):
        pj.estimate(model, dead)
    # was: converged, Za -0.01 +- 0.03 for a truth of -1.5, Zde +1.6 for -0.2
    with pytest.raises(ValueError, match=msg):
        pj.equation_error(model, dead)
    flat = m.with_outputs({"q_dot": np.zeros(m.n_samples)})  # a dead measured derivative, too
    with pytest.raises(ValueError, match="channel 'q_dot' is constant \\(0\\)"):
        pj.equation_error(model, flat)


def test_the_schedule_counts_the_steps_of_every_fit_against_what_they_allow():
    r = pj.equation_error(H.stable_model(), _stable_3211(), max_iterations=2)
    (stage,) = r.stages
    steps = [int(s) for s in stage.message.split("Gauss-Newton steps: ")[1].split()[0].split("+")]
    assert len(steps) == EE.REWEIGHTINGS and all(1 <= s <= 2 for s in steps), stage.message
    # was: "schedule: equation error 8/2": the steps of all four fits against the maximum of one
    assert r.iterations == stage.iterations == sum(steps) <= stage.max_iterations == EE.REWEIGHTINGS * 2
    assert f"schedule: equation error {sum(steps)}/{EE.REWEIGHTINGS * 2} ({r.status.value})" in r.summary()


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
