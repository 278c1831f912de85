"""The filter error method on the paper's unstable aircraft: coupled, from Table 1's start offsets.

Preissler & Schaeufele's experiment (``ped_jax.experiments.paper1990``): the nonlinear 6-DoF
closed-loop truth (open-loop time to double 0.2 s), a 3211 on the pitch stick, 236 samples
with white noise, and the paper's linear kinematic estimation model with six free
derivatives. Coupled output error runs away from these start values (Fig. 3); the filter
corrects the unstable pitch equation at every sample, so the coupled estimation converges.
"""

import math

import numpy as np
import pytest

import ped_jax as pj
import ped_jax.aircraft as ac
from ped_jax.experiments.paper1990 import paper, runs

# Compile-bound: about 200 s with an empty compile cache on 2 shared cores, about 30 s with it warm
# (the FEM program of the linear kinematic model alone takes about 60 s to compile).
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def case():
    return runs.truth(seed=0)


def test_coupled_output_error_diverges_from_the_papers_start(case):
    r = pj.estimate(case.linear, case.maneuver, start=case.start, schedule=[("coupled", 10)])
    assert r.status is pj.Status.DIVERGED, r.message
    assert "'q'" in r.message, r.message  # the unstable pitch equation runs away


def test_coupled_filter_error_converges_from_the_papers_start(case):
    start_off = paper.offsets_pct(case.start, case.reference, ac.ESTIMATED)
    assert min(abs(v) for v in start_off.values()) > 45.0  # Table 1's offsets, 47-125 %
    # Process noise in the pitch equation only: what the filter needs to hold the unstable mode.
    r = pj.estimate_fem(case.linear, case.maneuver, start=case.start, process_noise=["q"])
    assert r.status is pj.Status.CONVERGED, r.message
    assert r.coupling == "filter error" and "floor" not in r.message, r.message
    f = r.filter
    assert max(f.spectral_radius) < 1.0 and max(f.riccati_error) < 1e-8 and max(f.kc_max) < 1.0
    for n in ac.ESTIMATED:
        ref, sd = case.reference[n], r.std[n]
        assert math.isfinite(sd) and sd > 0, n
        # against the data set's trim derivatives: the model error of the linear kinematics included
        assert abs(r.params[n] - ref) < 3.0 * sd, (n, r.params[n], ref, sd)
    # the record has no turbulence: the process noise found is within 3 CR std of none
    assert 0.0 <= r.params["F_q"] < 3.0 * r.std["F_q"], (r.params["F_q"], r.std["F_q"])
    assert np.all(np.isfinite(r.residuals[0]))
