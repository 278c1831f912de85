"""Coloured-residual CR bounds under turbulence (issue 28, section 1): a side gust drives the states.

16 records of the business jet in a first-order side gust (tau = 1 s), estimated by coupled OEM
from the truth in one batch.  The AR(1) output-noise Monte Carlo of test_uncertainty.py cannot see
this case: there the colour is added to the outputs, here it goes through the dynamics, and the
estimate absorbs the part of it that looks like the model's sensitivities (three quarters of the
noise's energy).  The corrected bounds take the noise as the model's response to process noise,
fitted to the residuals (ped_jax._results._residuals.model_noise_information).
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
    assert all(r.residual_diagnostics.coloured for r in rs)
    classical, corrected = _z(rs, "std"), _z(rs, "std_corrected")
    rms = lambda z: float(np.sqrt(np.mean(z ** 2)))  # noqa: E731
    # measured over these 16 seeds: classical 32.2; corrected 1.14, 8.9 % beyond 2 corrected std,
    # |mean| <= 0.50 (the all-lags projection term gave 2.16, 31 %, 1.49; the all-lags sum alone
    # 3.26, 43 %, 2.47); corrected / classical std 2.9 to 91, median 22
    assert rms(classical) > 10.0, rms(classical)
    assert rms(corrected) < 1.25, rms(corrected)
    assert np.mean(np.abs(corrected) > 2.0) < 0.10, np.mean(np.abs(corrected) > 2.0)
    assert np.abs(corrected.mean(axis=0)).max() < 0.8, corrected.mean(axis=0)
    ratio = np.array([[r.std_corrected[k] / r.std[k] for k in TRUTH] for r in rs])
    assert ratio.min() > 2.5 and np.median(ratio) > 15.0, (ratio.min(), np.median(ratio))


def test_corrected_bounds_cover_the_errors_under_turbulence(results):
    """The issue's target: rms of (estimate - truth) / std_corrected in 0.75-1.3, <= 10 % beyond 2.
    (Seeds 100-115, not used here: 1.06 and 6.3 %; 200-215: 1.31, 11.5 %; 300-315: 1.16, 9.4 %;
    all 64: 1.17, 9.0 %.)"""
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


def test_model_noise_terms_are_the_dense_expectations():
    """model_noise_information's columns against dense matrices on a short record: E m(k) of
    (I - P) v for each source (stationary and from rest) and Y = J^T Sigma J."""
    from ped_jax._results._residuals import _noise_terms, noise_responses

    rng = np.random.default_rng(5)
    N, ny, n, K, dt = 60, 2, 3, 6, 0.1
    F, H = np.array([[-2.0, 1.0], [-3.0, -2.5]]), np.array([[1.0, 0.0], [0.3, 1.0]])
    W = np.array([[2.0, 0.0], [0.5, 1.5]])
    J, r = rng.standard_normal((N, ny, n)), rng.standard_normal((N, ny))
    Jf = J.reshape(N * ny, n)
    cov = np.linalg.inv(Jf.T @ Jf)
    g, O, P = noise_responses(F, H, W, dt, N)
    (A, b), Y = _noise_terms(J, r, cov, (g, O, P), K)
    I_P = np.eye(N * ny) - Jf @ cov @ Jf.T

    def sigma(gj, first):  # the noise of samples first ... N-1 through the causal response gj
        G = np.zeros((N * ny, N - first))
        for t in range(N):
            for s in range(max(first, t - N + 1), min(t, N - 1) + 1):
                G[t * ny:(t + 1) * ny, s - first] = gj[t - s]
        return G @ G.T

    def moments(S):
        Rr = I_P @ S @ I_P
        return np.array([sum(Rr[(t + k) * ny:(t + k + 1) * ny, t * ny:(t + 1) * ny] for t in range(N - k)) / (N - k)
                         for k in range(K + 1)]).ravel()

    nx = F.shape[0]
    cases = [(j, sigma(g[j], -N)) for j in range(len(g))] + [(len(g) + j, sigma(g[j], 0)) for j in range(nx)]
    for col, S in cases:
        want = moments(S)
        # exact but for the O(k/N) edge terms of tr S_k P Sigma (measured 1.2e-3 here)
        assert np.abs(A[:, col] - want).max() < 5e-3 * np.abs(want).max(), col
        # stationary: exact; from rest: but for the noise built up more than N samples before (Phi^N)
        tol = 1e-10 if col < len(g) else 1e-5
        assert np.abs(Y[col] - Jf.T @ S @ Jf).max() < tol * np.abs(Y[col]).max(), col
    m = [sum(r[t + k, a] * r[t, c] for t in range(N - k)) / (N - k) for k in range(K + 1) for a in range(ny) for c in range(ny)]
    np.testing.assert_allclose(b, m, atol=1e-12)
