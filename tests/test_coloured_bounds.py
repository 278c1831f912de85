"""Coloured-residual CR bounds under turbulence (issue 28, section 1): a side gust drives the states.

16 records of the business jet in a first-order side gust (tau = 1 s), estimated by coupled OEM
from the truth in one batch.  The AR(1) output-noise Monte Carlo of test_uncertainty.py cannot see
this case: there the colour is added to the outputs, here it goes through the dynamics, and the
estimate absorbs the part of it that looks like the model's sensitivities.
"""

import json

import numpy as np
import pytest

import ped_jax as pj
from ped_jax import examples

TRUTH = examples.LATERAL_TRUTH
SEEDS = range(16)


@pytest.fixture(scope="module")
def results():
    model = examples.lateral_model()
    records = [examples.lateral_gust_maneuver(s) for s in SEEDS]
    return model, pj.estimate_batch(model, records, start=TRUTH, schedule=[("coupled", 20)])


def _z(results, std):
    return np.array([[(r.params[k] - v) / getattr(r, std)[k] for k, v in TRUTH.items()] for r in results])


def test_corrected_bounds_are_closer_to_the_errors_under_turbulence(results):
    _, rs = results
    assert all(r.status is pj.Status.CONVERGED for r in rs)
    classical, corrected = _z(rs, "std"), _z(rs, "std_corrected")
    rms = lambda z: float(np.sqrt(np.mean(z ** 2)))  # noqa: E731
    # measured over these 16 seeds: classical 32.2; corrected 2.16 (was 3.26 with the residuals'
    # all-lags sum alone), 31 % beyond 2 corrected std (was 43 %); |mean| <= 1.49 (was 2.47)
    assert rms(classical) > 10.0, rms(classical)
    assert rms(corrected) < 2.8, rms(corrected)
    assert np.mean(np.abs(corrected) > 2.0) < 0.38, np.mean(np.abs(corrected) > 2.0)
    assert np.abs(corrected.mean(axis=0)).max() < 2.0, corrected.mean(axis=0)
    assert all(r.std_corrected[k] > 3.0 * r.std[k] for r in rs for k in TRUTH)


@pytest.mark.xfail(strict=True, reason="issue 28 section 1 target not met: the OEM residuals keep ~3 % of the "
                   "gust's weight in the sandwich (the estimate absorbs the rest); corrected rms 2.16, not 0.75-1.3")
def test_corrected_bounds_cover_the_errors_under_turbulence(results):
    _, rs = results
    z = _z(rs, "std_corrected")
    assert 0.75 < np.sqrt(np.mean(z ** 2)) < 1.3 and np.mean(np.abs(z) > 2.0) <= 0.10


def test_corrected_covariance_is_kept_and_propagated_to_the_modes(results):
    model, rs = results
    r = rs[0]
    C = r.covariance_corrected
    assert C.shape == (len(r.correlation_names),) * 2 and np.allclose(C, C.T)
    np.testing.assert_allclose(np.sqrt(np.diag(C)), [r.std_corrected[n] for n in r.free], rtol=1e-12)
    back = pj.EstimationResult.from_json(r.to_json())
    np.testing.assert_array_equal(back.covariance_corrected, C)
    d = json.loads(r.to_json())
    del d["covariance_corrected"]
    assert pj.EstimationResult.from_json(json.dumps(d)).covariance_corrected is None
    md = pj.modes(model, r)
    dutch = next(m for m in md if m.kind == "oscillatory")
    for q in ("omega_n", "zeta", "real", "imag"):
        assert dutch.std_corrected[q] > 2.0 * dutch.std[q], (q, dutch.std, dutch.std_corrected)
    again = pj.Modes.from_dict(json.loads(json.dumps(md.to_dict())))
    values = lambda m: [m.std_corrected[q] for q in pj.Mode.QUANTITIES]  # noqa: E731
    np.testing.assert_array_equal(values(again[0]), values(md[0]))
    np.testing.assert_allclose(values(pj.modes(model, back)[0]), values(md[0]), rtol=1e-9)
