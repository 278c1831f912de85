"""Cramér-Rao bounds against the scatter of estimates over noise realisations."""

import numpy as np

import ped_jax as pj
import helpers as H

N_REAL = 120
NOISE = {"alpha": 5e-4, "q": 1e-3}


def test_cr_bounds_match_monte_carlo_scatter():
    model = H.stable_model()
    clean = H.stable_maneuver(n=500, dt=0.02, amplitude=0.03)
    ms = [H.with_noise(clean, NOISE, seed=1000 + k) for k in range(N_REAL)]
    results = pj.estimate_batch(model, ms, start=H.offsets(H.STABLE_TRUTH, {k: 30.0 for k in H.STABLE_TRUTH}),
                                schedule=[("coupled", 15)])
    assert len(results) == N_REAL
    assert all(r.status is pj.Status.CONVERGED for r in results)
    white = np.mean([all(r.residual_diagnostics.white.values()) for r in results])
    assert white > 0.9, f"only {white:.0%} of white-noise residuals pass the whiteness test"
    for name in H.STABLE_TRUTH:
        est = np.array([r.params[name] for r in results])
        cr = np.mean([r.std[name] for r in results])
        sample_std = est.std(ddof=1)
        assert abs(sample_std / cr - 1.0) < 0.25, (name, sample_std, cr)
        # white residuals: the bound corrected for their colour agrees too (coloured: test_uncertainty.py)
        corrected = np.mean([r.std_corrected[name] for r in results])
        assert abs(sample_std / corrected - 1.0) < 0.25, (name, sample_std, corrected)
        # unbiased within the Monte-Carlo error of the mean
        assert abs(est.mean() - H.STABLE_TRUTH[name]) < 4 * sample_std / np.sqrt(N_REAL)


def test_batch_equals_one_by_one():
    model = H.stable_model()
    clean = H.stable_maneuver()
    ms = [H.with_noise(clean, NOISE, seed=k) for k in range(3)]
    start = H.offsets(H.STABLE_TRUTH, {k: 30.0 for k in H.STABLE_TRUTH})
    batch = pj.estimate_batch(model, ms, start=start, schedule=[("coupled", 15)])
    for m, rb in zip(ms, batch):
        r = pj.estimate(model, m, start=start, schedule=[("coupled", 15)])
        assert rb.maneuvers == (m.name,)
        for k in H.STABLE_TRUTH:
            assert rb.params[k] == np.float64(r.params[k]) or abs(rb.params[k] / r.params[k] - 1) < 1e-10
            assert abs(rb.std[k] / r.std[k] - 1) < 1e-8
        assert rb.iterations == r.iterations
