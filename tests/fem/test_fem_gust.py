"""A business jet in a 0.3° rms side gust: the output error method is biased, the filter error method is not."""

import math

import numpy as np
import pytest

import ped_jax as pj
from ped_jax import examples

TRUTH = examples.LATERAL_TRUTH
SEEDS = (0, 1, 2)
# Start 30 % off the truth, alternately high and low.
START = {k: v * (1.3 if i % 2 == 0 else 0.7) for i, (k, v) in enumerate(TRUTH.items())}
F_GUST = math.radians(0.3) * math.sqrt(2.0 / 1.0)  # √(2σ²/τ): the white noise driving β_g
CHI2_12_999 = 32.91  # the 99.9 % quantile of χ² with 12 degrees of freedom


@pytest.fixture(scope="module")
def maneuvers():
    return {s: (examples.lateral_gust_maneuver(s), examples.lateral_gust_maneuver(s, gust_state=True))
            for s in SEEDS}


def _z(result) -> np.ndarray:
    return np.array([(result.params[k] - v) / result.std[k] for k, v in TRUTH.items()])


def test_output_error_misses_by_many_cr_bounds(maneuvers):
    model = examples.lateral_model()
    for seed in SEEDS:
        oem = pj.estimate(model, maneuvers[seed][0], start=START)  # decoupled, then coupled
        assert oem.status is pj.Status.CONVERGED, (seed, oem.message)
        # measured: 86, 84, 89 CR std (Nda, Nda, Nb); every seed has several derivatives beyond 10
        z = np.abs(_z(oem))
        assert z.max() > 30.0 and np.sum(z > 10.0) >= 4, (seed, z)


def test_filter_error_estimates_within_cr_bounds(maneuvers):
    """The gust as a state (its shaping filter) driven by white process noise: the model is exact."""
    model = examples.lateral_model(gust=True)
    zs = []
    for seed in SEEDS:
        fem = pj.estimate_fem(model, maneuvers[seed][1], start=START, process_noise=["beta_g"])
        assert fem.status is pj.Status.CONVERGED, (seed, fem.message)
        assert "floor" not in fem.message, fem.message
        assert max(fem.filter.spectral_radius) < 1.0 and max(fem.filter.riccati_error) < 1e-8
        assert fem.iterations <= 25
        z = _z(fem)
        # The errors against the full CR covariance: χ²(12) for an unbiased estimate with true bounds.
        ix = [fem.free.index(k) for k in TRUTH]
        cov = fem.correlation[np.ix_(ix, ix)] * np.outer(*2 * [[fem.std[k] for k in TRUTH]])
        e = np.array([fem.params[k] - v for k, v in TRUTH.items()])
        assert e @ np.linalg.solve(cov, e) < CHI2_12_999, (seed, z)
        assert abs(fem.params["F_beta_g"] - F_GUST) < 3.0 * fem.std["F_beta_g"], (seed, fem.params["F_beta_g"])
        zs.append(z)
    z = np.abs(np.array(zs))
    # 36 draws, measured: max 2.49 (seed 2, Lp), 4 beyond 2 (Lp, Lr, Np, Nr of seed 2, correlated)
    assert z.max() < 3.0, z.max(axis=0)
    assert np.sum(z > 2.0) <= 4, z
    assert 0.6 < np.sqrt(np.mean(z ** 2)) < 1.6, np.sqrt(np.mean(z ** 2))


def test_white_process_noise_in_the_sideslip_equation_is_enough():
    """Without the gust state: the vane's β - β_g is driven by -β_g', white above 1/τ, below the Dutch roll."""
    model, man = examples.lateral_model(), examples.lateral_gust_maneuver(3)
    fem = pj.estimate_fem(model, man, start=START, process_noise=["beta", "p", "r"])
    assert fem.status is pj.Status.CONVERGED, fem.message
    assert max(fem.filter.spectral_radius) < 1.0
    assert np.abs(_z(fem)).max() < 3.0, _z(fem)  # measured 1.59 (Ndr)
    # the data put the process noise in β alone, of the gust's white-noise intensity
    assert abs(fem.params["F_beta"] / F_GUST - 1.0) < 0.15, fem.params["F_beta"]
    assert fem.params["F_p"] < 0.05 * F_GUST and fem.params["F_r"] < 0.05 * F_GUST


def test_maneuver_is_the_model_in_still_air():
    """Without gust and sensor noise the record is the model's own simulation (and the gust state stays 0)."""
    quiet = {k: 0.0 for k in examples.LATERAL_NOISE}
    man = examples.lateral_gust_maneuver(0, rms_deg=0.0, noise=quiet, gust_state=True)
    sim = pj.simulate(examples.lateral_model(ay=True, gust=True), man)
    for ch in ("beta", "p", "r", "phi", "ay"):
        scale = np.abs(man.outputs[ch]).max()
        assert np.abs(sim.output(ch) - man.outputs[ch]).max() < 1e-5 * scale, ch
    assert np.all(sim.state("beta_g") == 0.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"tau": 0.0}, "tau: must be > 0"),
    ({"rms_deg": -0.1}, "rms_deg: must be >= 0"),
    ({"dt": "0.02"}, "dt"),
])
def test_bad_maneuver_input_names_the_field(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        examples.lateral_gust_maneuver(**kwargs)
