"""Honest uncertainty: residual whiteness, CR bounds corrected for coloured residuals,
parameters on bounds and unidentifiable ones."""

import json
import math
import re

import numpy as np
import pytest

import helpers as H
import ped_jax as pj
from ped_jax import _seam
from ped_jax._results._residuals import autocorrelation, coloured_information, diagnose, sandwich

# The shapes of test_noise.py's white-noise Monte Carlo (120 maneuvers of 500 samples): one program for both.
N_MC, N_SAMPLES, PHI = 120, 500, 0.9  # realisations; samples; AR(1) pole of the coloured noise
NOISE = np.array([5e-4, 1e-3])  # alpha, q: the stationary noise std


def _ar1(rng, n, phi):
    """Stationary AR(1) noise with unit variance: v_i = phi v_{i-1} + sqrt(1 - phi^2) w_i."""
    w = rng.standard_normal((n, 2))
    v = np.empty_like(w)
    v[0] = w[0]
    for i in range(1, n):
        v[i] = phi * v[i - 1] + math.sqrt(1 - phi * phi) * w[i]
    return v


@pytest.fixture(scope="module")
def monte_carlo():
    """N_MC realisations of coloured (AR(1)) measurement noise, estimated in one vmapped call."""
    clean = H.stable_maneuver(n=N_SAMPLES, dt=0.02, amplitude=0.03)
    rng = np.random.default_rng(20261215)
    maneuvers = []
    for k in range(N_MC):
        v = _ar1(rng, N_SAMPLES, PHI) * NOISE
        maneuvers.append(clean.with_outputs({"alpha": clean["alpha"] + v[:, 0], "q": clean["q"] + v[:, 1]},
                                            name=f"coloured {k}"))
    start = H.offsets(H.STABLE_TRUTH, {k: 30.0 for k in H.STABLE_TRUTH})
    return pj.estimate_batch(H.stable_model(), maneuvers, start=start, schedule=[("coupled", 15)])


def _ratios(results):
    free = results[0].free
    est = np.array([[r.params[n] for n in free] for r in results])
    spread = est.std(axis=0, ddof=1)
    classical = np.array([[r.std[n] for n in free] for r in results]).mean(axis=0)
    corrected = np.array([[r.std_corrected[n] for n in free] for r in results]).mean(axis=0)
    return corrected / spread, classical / spread


def test_corrected_bounds_match_the_monte_carlo_spread_of_coloured_noise(monte_carlo):
    """(White noise: tests/results/test_noise.py checks both bounds against the spread.)"""
    assert all(r.converged for r in monte_carlo)
    corrected, classical = _ratios(monte_carlo)
    assert np.all((corrected > 0.75) & (corrected < 1.25)), corrected
    # the classical bounds are too small by about sqrt((1 + phi) / (1 - phi)) = 4.4
    assert np.all(classical < 0.35), classical
    assert all(r.residual_diagnostics.coloured == ("alpha", "q") for r in monte_carlo)
    assert all(r.residual_diagnostics.lag1["alpha"] > 0.7 for r in monte_carlo)


def test_coloured_information_is_the_double_sum_over_all_lags():
    rng = np.random.default_rng(3)
    shapes = [(17, 2), (11, 2)]
    J = rng.standard_normal((sum(a * b for a, b in shapes), 3))
    r = rng.standard_normal(J.shape[0])
    expected, start = np.zeros((3, 3)), 0
    for N, ny in shapes:
        Jm, rm = J[start:start + N * ny].reshape(N, ny, 3), r[start:start + N * ny].reshape(N, ny)
        start += N * ny
        for i in range(N):
            for j in range(N):
                k = i - j  # R(k) = (1/N) sum_t r_{t+k} r_t^T
                Rk = sum(np.outer(rm[t + k], rm[t]) for t in range(max(0, -k), min(N, N - k))) / N
                expected += Jm[i].T @ Rk @ Jm[j]
    got = coloured_information(J, r, shapes)  # on the host, after the iterations
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)
    cov = np.linalg.inv(J.T @ J)
    np.testing.assert_allclose(sandwich(cov, got), cov @ got @ cov, rtol=1e-10)


def test_autocorrelation_and_whiteness_of_known_sequences():
    rng = np.random.default_rng(5)
    e = np.column_stack([rng.standard_normal(4000), _ar1(rng, 4000, 0.8)[:, 0]])
    rho = autocorrelation([e[:2000], e[2000:]], 5)
    assert rho.shape == (6, 2) and np.all(rho[0] == 1.0)
    assert abs(rho[1, 0]) < 0.05 and abs(rho[1, 1] - 0.8) < 0.05 and abs(rho[3, 1] - 0.512) < 0.06
    d = diagnose([e], ("white", "red"), dt=0.01)
    assert d.max_lag == 100 and d.limit == pytest.approx(1.96 / math.sqrt(4000))
    assert d.white == {"white": True, "red": False} and d.coloured == ("red",)
    assert d.outside["red"] > 0.1 and d.outside["white"] < 0.1  # 0.8^k leaves the band after ~15 lags
    zero = diagnose([np.zeros((50, 1))], ("z",), dt=0.1)
    assert zero.lag1 == {"z": 0.0} and zero.white == {"z": True}


@pytest.fixture(scope="module")
def coloured_result():
    man = H.stable_maneuver(n=400)
    v = _ar1(np.random.default_rng(11), 400, PHI) * NOISE
    man = man.with_outputs({"alpha": man["alpha"] + v[:, 0], "q": man["q"] + v[:, 1]}, name="red")
    return pj.estimate(H.stable_model(), man, schedule=[("coupled", 10)])


def _no_nan_constants(text):
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"JSON holds {c}"))


def test_summary_and_json_report_both_bounds_and_flag_coloured_residuals(coloured_result):
    r = coloured_result
    assert r.converged and not r.on_bounds and not r.cr_removed
    assert all(r.std_corrected[n] > 2 * r.std[n] for n in r.free)
    text = r.summary()
    assert "corrected" in text and "residuals: COLOURED (alpha, q" in text and "report the corrected" in text
    row = next(ln for ln in text.splitlines() if ln.startswith("Ma "))
    assert row.split()[-1] == f"{r.std_corrected['Ma']:.4g}" and row.split()[-3] == f"{r.std['Ma']:.4g}"
    d = _no_nan_constants(r.to_json())
    assert d["format"] == "ped_jax.EstimationResult/3" and d["std_corrected"] == r.std_corrected
    assert d["residual_diagnostics"]["white"] == {"alpha": False, "q": False}
    back = pj.EstimationResult.from_json(r.to_json())
    assert back.to_json() == r.to_json() and back.summary() == text
    np.testing.assert_array_equal(back.residual_diagnostics.autocorrelation, r.residual_diagnostics.autocorrelation)


def test_older_documents_still_read_without_the_new_fields(coloured_result):
    d = json.loads(coloured_result.to_json())
    for key in ("std_corrected", "maneuver_std_corrected", "on_bounds", "cr_removed", "residual_diagnostics"):
        del d[key]
    d["format"] = "ped_jax.EstimationResult/2"
    back = pj.EstimationResult.from_json(json.dumps(d))
    assert back.residual_diagnostics is None and all(math.isnan(back.std_corrected[n]) for n in back.free)
    assert back.std == coloured_result.std and "residuals:" not in back.summary()
    assert not re.search(r"\bnan\b", back.summary(), re.IGNORECASE)


def test_new_data_of_the_same_shape_does_not_retrace(coloured_result):
    man = H.with_noise(H.stable_maneuver(n=400), {"alpha": 2e-4, "q": 5e-4}, seed=9)
    before = _seam.trace_counts()
    r = pj.estimate(H.stable_model(), man, schedule=[("coupled", 10)])
    assert _seam.trace_counts() == before and r.residual_diagnostics.white == {"alpha": True, "q": True}


def test_parameter_on_a_bound_is_flagged_and_gets_no_bound():
    # the structure and shapes of test_estimate.py's bounded case: one program for both
    params = {**H.STABLE_TRUTH, "Mq": pj.Parameter(-1.0, bounds=(-1.5, 0.0))}  # the truth -2.5 lies outside
    model = pj.LinearModel(("alpha", "q"), ("de",), ("alpha", "q"), params,
                           F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zde"], ["Mde"]])
    man = H.with_noise(H.stable_maneuver(), {"alpha": 2e-4, "q": 5e-4}, seed=2)
    r = pj.estimate(model, man, schedule=[("coupled", 30)])
    assert r.params["Mq"] == pytest.approx(-1.5, abs=1e-6)
    assert r.on_bounds == {"Mq": "lower bound -1.5"} and list(r.cr_removed) == ["Mq"]
    assert math.isnan(r.std["Mq"]) and math.isnan(r.std_corrected["Mq"])
    assert all(math.isfinite(r.std[n]) and math.isfinite(r.std_corrected[n]) for n in r.free if n != "Mq")
    assert "on a bound: Mq (lower bound -1.5)" in r.message
    text = r.summary()
    row = next(ln for ln in text.splitlines() if ln.startswith("Mq "))
    assert row.endswith("ON LOWER BOUND -1.5") and row.count("n/a") == 3, row
    assert "CR std not available for Mq (on its lower bound -1.5" in text
    assert "the other CR std are conditional on Mq held at the values above" in text
    # the other bounds are those with Mq held at its bound: M restricted to the others, inverted
    others = [n for n in r.free if n != "Mq"]
    keep = [r.free.index(n) for n in others]
    cov = np.linalg.inv(r.information[np.ix_(keep, keep)])
    np.testing.assert_allclose([r.std[n] for n in others], np.sqrt(np.diag(cov)), rtol=1e-8)
    d = _no_nan_constants(r.to_json())
    assert d["on_bounds"] == {"Mq": "lower bound -1.5"} and "Mq" in d["std_missing"] and "Mq" not in d["std"]
