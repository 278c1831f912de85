"""The filter error method over a Monte-Carlo set: unbiased, with CR bounds that match the spread.

100 records of the stable short period in process noise (tests/fem/test_fem.py's simulation),
estimated in one vmapped program by ``estimate_fem_batch``.
"""

import helpers as H
import numpy as np
import pytest
from test_fem import F_TRUE, START_30, _turbulent_maneuver

import ped_jax as pj
from ped_jax._seam import trace_counts

N_SEEDS = 100
TRUTH = {**H.STABLE_TRUTH, "F_alpha": F_TRUE["alpha"], "F_q": F_TRUE["q"]}


@pytest.fixture(scope="module")
def monte_carlo():
    records = [_turbulent_maneuver(1000 + s) for s in range(N_SEEDS)]
    results = pj.estimate_fem_batch(H.stable_model(), records, start=START_30, process_noise=["alpha", "q"])
    return records, results


def test_every_member_converges_with_a_stable_filter(monte_carlo):
    _, results = monte_carlo
    assert all(r.status is pj.Status.CONVERGED for r in results), {r.message for r in results}
    assert max(max(r.filter.spectral_radius) for r in results) < 1.0
    assert max(max(r.filter.riccati_error) for r in results) < 1e-8
    assert max(r.iterations for r in results) <= 25


def test_estimates_within_cr_bounds_and_cr_std_match_the_spread(monte_carlo):
    _, results = monte_carlo
    est = np.array([[r.params[k] for k in TRUTH] for r in results])
    std = np.array([[r.std[k] for k in TRUTH] for r in results])
    z = (est - np.array(list(TRUTH.values()))) / std
    # The mean error is a small part of one estimate's CR std (the mean of 100 has std 0.1 of it).
    assert np.all(np.abs(z.mean(axis=0)) < 0.5), dict(zip(TRUTH, z.mean(axis=0)))
    # Within 2 CR std: 95 % expected; 85 % is four binomial std below it.
    assert np.all(np.mean(np.abs(z) <= 2.0, axis=0) >= 0.85), dict(zip(TRUTH, np.mean(np.abs(z) <= 2, axis=0)))
    # The CR std within 25 % of the sample spread (a ratio of 100 draws has about 7 % sampling error).
    ratio = est.std(axis=0, ddof=1) / std.mean(axis=0)
    assert np.all(np.abs(ratio - 1.0) <= 0.25), dict(zip(TRUTH, ratio))


def test_a_member_of_the_batch_is_the_estimate_alone(monte_carlo):
    records, results = monte_carlo
    alone = pj.estimate_fem(H.stable_model(), records[3], start=START_30, process_noise=["alpha", "q"])
    # Rounding differs between the vmapped and the single program, so the stop (rtol 1e-6 on the
    # parameter change) may come one iteration apart: they agree to the convergence tolerance.
    assert abs(alone.iterations - results[3].iterations) <= 1
    for k in TRUTH:
        assert abs(alone.params[k] / results[3].params[k] - 1) < 1e-5, k
        assert abs(alone.std[k] / results[3].std[k] - 1) < 1e-5, k


def test_new_data_start_values_and_a_rebuilt_model_do_not_recompile(monte_carlo):
    before = trace_counts()
    for seed in (7, 8):
        start = {**START_30, "Ma": START_30["Ma"] * (1 + 0.01 * seed)}
        r = pj.estimate_fem(H.stable_model(), _turbulent_maneuver(seed), start=start, process_noise=["alpha", "q"])
        assert r.status is pj.Status.CONVERGED
    assert trace_counts()["fem"] - before["fem"] <= 1  # the first call may trace (once)
    traced = trace_counts()["fem"]
    pj.estimate_fem(H.stable_model(), _turbulent_maneuver(9), start=START_30, process_noise=["alpha", "q"],
                    max_iterations=40, rtol=1e-7)
    assert trace_counts()["fem"] == traced
