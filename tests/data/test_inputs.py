"""Input design: multisteps and orthogonal multisines (SIDPAC's mkmsswp)."""

import numpy as np
import pytest

import ped_jax as pj
from ped_jax import inputs


def _old_multistep_3211(t, t_start=0.2, unit=0.3, amplitude=1.0):
    """examples.multistep_3211 as it was before it used ped_jax.inputs."""
    t = np.asarray(t, dtype=np.float64)
    edges = t_start + unit * np.cumsum([0, 3, 2, 1, 1])
    u = np.zeros_like(t)
    for k, level in enumerate((1.0, -1.0, 1.0, -1.0)):
        u[(t >= edges[k]) & (t < edges[k + 1])] = amplitude * level
    return u


def _runs(u):
    """(value, number of samples) of each run of equal samples."""
    cut = np.flatnonzero(np.diff(u)) + 1
    return [(float(seg[0]), seg.size) for seg in np.split(u, cut)]


@pytest.mark.parametrize("grid", [(236, 0.0125, 0.2, 0.3, 0.02), (400, 0.02, 0.5, 0.5, 1.0),
                                  (500, 0.013, 0.7, 0.33, -0.01), (3000, 0.001, 0.123, 0.1, 2.0)])
def test_examples_multistep_3211_is_unchanged(grid):
    n, dt, t_start, unit, amplitude = grid
    for t in (np.arange(n) * dt, (np.arange(n) + 0.5) * dt):
        np.testing.assert_array_equal(pj.examples.multistep_3211(t, t_start, unit, amplitude),
                                      _old_multistep_3211(t, t_start, unit, amplitude))


@pytest.mark.parametrize("fn, pattern", [(inputs.multistep_3211, (3, 2, 1, 1)), (inputs.multistep_211, (2, 1, 1)),
                                         (inputs.doublet, (1, 1)), (inputs.pulse, (1,))])
def test_multistep_step_lengths_and_amplitudes(fn, pattern):
    dt, step, t_start, amplitude = 0.01, 0.3, 1.0, 0.05
    t, u = fn(amplitude, step, dt=dt, t_start=t_start)
    length = sum(pattern) * step
    assert t.shape == u.shape and t[0] == 0.0 and np.allclose(np.diff(t), dt, rtol=0, atol=1e-12)
    assert t[-1] == pytest.approx(t_start + 2 * length)  # default: the free response as long as the input
    expected = [(0.0, 100)] + [(amplitude * (-1) ** k, round(n * step / dt)) for k, n in enumerate(pattern)]
    expected.append((0.0, t.size - sum(c for _, c in expected)))
    assert _runs(u) == expected
    pj.Maneuver(t, {"de": u}, {})  # ready for a maneuver


def test_multistep_patterns_timing_and_given_times():
    dt = 0.02
    t, u = inputs.multistep("3211", -1.0, 0.5, dt=dt, t_start=0.0, duration=10.0)
    assert t[-1] == pytest.approx(10.0) and t.size == 501
    for same in ("3-2-1-1", (3, 2, 1, 1), [3.0, 2.0, 1.0, 1.0]):
        np.testing.assert_array_equal(inputs.multistep(same, -1.0, 0.5, dt=dt, t_start=0.0, duration=10.0)[1], u)
    assert _runs(u)[:4] == [(-1.0, 75), (1.0, 50), (-1.0, 25), (1.0, 25)]
    given = np.linspace(0.0, 5.0, 11)
    t2, u2 = inputs.multistep_211(2.0, 1.0, t=given, t_start=0.5)
    assert t2 is not given and np.array_equal(t2, given)
    np.testing.assert_array_equal(u2, [0, 2, 2, 2, 2, -2, -2, 2, 2, 0, 0])


@pytest.mark.parametrize("call, field", [
    (lambda: inputs.multistep("", 1.0, 0.3, dt=0.01), "pattern"),
    (lambda: inputs.multistep("32a1", 1.0, 0.3, dt=0.01), "pattern"),
    (lambda: inputs.multistep((3, 0, 1), 1.0, 0.3, dt=0.01), r"pattern\[1\]"),
    (lambda: inputs.multistep_3211(1.0, 0.0, dt=0.01), "step"),
    (lambda: inputs.multistep_3211(1.0, 0.3), "dt"),
    (lambda: inputs.multistep_3211(1.0, 0.3, dt=0.5), "dt"),
    (lambda: inputs.multistep_3211(1.0, 0.3, dt=-0.01), "dt"),
    (lambda: inputs.multistep_3211(1.0, 0.3, dt=0.01, t_start=-1.0), "t_start"),
    (lambda: inputs.multistep_3211(1.0, 0.3, dt=0.01, duration=2.0), "duration"),
    (lambda: inputs.multistep_3211(1.0, 0.3, dt=0.01, t=np.arange(10.0)), "t"),
    (lambda: inputs.multistep_3211(float("nan"), 0.3, dt=0.01), "amplitude"),
    (lambda: inputs.pulse(1.0, -0.2, dt=0.01), "width"),
])
def test_bad_multistep_arguments_name_the_argument(call, field):
    with pytest.raises(ValueError, match=rf"^{field}: "):
        call()


@pytest.fixture(scope="module")
def design():
    return inputs.multisine(3, [0.05, 0.1, 0.02], f_min=0.1, f_max=1.5, period=20.0, dt=0.02, t_start=1.0)


def _period(d):
    k0, N = round(d.t_start / 0.02), round(d.period / 0.02)
    return k0, N, d.u[k0:k0 + N]


def test_multisine_inputs_are_mutually_orthogonal(design):
    _, _, P = _period(design)
    G = P.T @ P
    norms = np.sqrt(np.diag(G))
    off = G / np.outer(norms, norms) - np.eye(3)
    assert np.abs(off).max() < 1e-10


def test_multisine_power_lies_at_the_assigned_harmonics_only(design):
    P = _period(design)[2]
    all_k = np.sort(np.concatenate(design.harmonics))
    np.testing.assert_array_equal(all_k, np.arange(2, 31))  # 0.1-1.5 Hz in steps of 1/T = 0.05 Hz
    for j, k in enumerate(design.harmonics):
        np.testing.assert_array_equal(k, all_k[j::3])  # dealt in turn
        np.testing.assert_allclose(design.frequencies[j], k / 20.0)
        power = np.abs(np.fft.rfft(P[:, j])) ** 2
        assert power[k].min() > 0.5 * power[k].max()  # a flat spectrum
        outside = np.delete(power, k).sum() / power.sum()
        assert outside < 1e-20


def test_multisine_peak_factor_is_low_and_lower_than_schroeder(design):
    # Morelli reports 1.0-1.1 after optimisation; with 9-10 components per input, as here,
    # 1.2 bounds what the optimiser must reach (Schroeder's phases give 1.3-1.7 here).
    P = _period(design)[2]
    rpf = inputs.relative_peak_factor(P)
    np.testing.assert_allclose(rpf, design.relative_peak_factor, rtol=1e-12)
    assert np.all(rpf < 1.2), rpf
    assert np.all(rpf < design.schroeder_peak_factor - 0.1), (rpf, design.schroeder_peak_factor)


def test_multisine_timing_amplitude_and_zero_ends(design):
    k0, N, _ = _period(design)
    u, t = design.u, design.t
    assert t[-1] == pytest.approx(22.0) and np.allclose(np.diff(t), 0.02, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.abs(u).max(axis=0), [0.05, 0.1, 0.02], rtol=1e-12)
    assert np.all(u[:k0] == 0) and np.all(u[k0 + N + 1:] == 0)
    assert np.abs(u[k0]).max() < 1e-12 and np.abs(u[k0 + N]).max() < 1e-12  # starts and ends at zero
    m = pj.Maneuver(t, design.inputs(["de", "da", "dr"]), {})
    np.testing.assert_array_equal(m["da"], u[:, 1])
    again = inputs.multisine(3, [0.05, 0.1, 0.02], f_min=0.1, f_max=1.5, period=20.0, dt=0.02, t_start=1.0)
    np.testing.assert_array_equal(again.u, u)  # deterministic


def test_relative_peak_factor_of_known_signals():
    x = 2 * np.pi * np.arange(400) / 400
    assert inputs.relative_peak_factor(3 * np.sin(x)) == pytest.approx(1.0, rel=1e-12)
    assert inputs.relative_peak_factor(np.sign(np.sin(x) + 1e-9)) == pytest.approx(1 / np.sqrt(2), rel=1e-12)
    np.testing.assert_allclose(inputs.relative_peak_factor(np.stack([np.cos(x), np.sin(x) + 5.0], 1))[0], 1.0)
    with pytest.raises(ValueError, match="^u: "):
        inputs.relative_peak_factor(np.zeros(10))


@pytest.mark.parametrize("kw, field", [
    (dict(f_max=30.0), "f_max"),  # Nyquist 25 Hz
    (dict(f_min=1.0, f_max=0.5), "f_max"),
    (dict(period=10.01), "period"),
    (dict(n_inputs=0), "n_inputs"),
    (dict(n_inputs=40), "f_max"),  # 29 harmonics for 40 inputs
    (dict(amplitude=[1.0, 2.0, 3.0]), "amplitude"),
    (dict(dt=0.0), "dt"),
])
def test_bad_multisine_arguments_name_the_argument(kw, field):
    args = dict(n_inputs=2, amplitude=1.0, f_min=0.1, f_max=1.5, period=20.0, dt=0.02) | kw
    with pytest.raises(ValueError, match=rf"^{field}: "):
        inputs.multisine(**args)


SHAPES = [(inputs.multistep_3211, "3211"), (inputs.multistep_211, "211"), (inputs.doublet, "doublet"),
          (inputs.pulse, "pulse"), (lambda a, s, **kw: inputs.multistep((2, 3), a, s, **kw), "multistep")]


@pytest.mark.parametrize("fn, name", SHAPES)
def test_given_times_that_cut_the_input_short_are_refused(fn, name):
    t = np.arange(50) * 0.1  # 0 ... 4.9 s; the same requests with duration= are refused
    with pytest.raises(ValueError, match=r"^t: the times end at 4\.9 s, before the input does \(at \d"):
        fn(1.0, 0.5, t=t, t_start=10.0)  # was: zeros, the input starts after the last sample
    with pytest.raises(ValueError, match=r"^t: the times end at 4\.9 s, before the input does \(at \d"):
        fn(1.0, 0.5, t=t, t_start=4.5)  # was: cut at the end
    with pytest.raises(ValueError, match=r"^t: the times start at 10 s, after the input begins \(t_start = 1 s\)"):
        fn(1.0, 0.5, t=t + 10.0, t_start=1.0)  # was: zeros, the input is over before the first time
    with pytest.raises(ValueError, match=r"^t: no time falls in the step of pattern\[0\] \(1 s <= t < [\d.]+ s\): the "
                                         r"times are too sparse"):
        fn(1.0, 0.5, t=np.array([0.0, 0.9, 9.0]), t_start=1.0)  # was: that step missing
    whole = np.arange(101) * 0.05  # up to 5 s: an input that ends on the last time fits
    _, u = fn(1.0, 0.5, t=whole, t_start=5.0 - 0.5 * {"3211": 7, "211": 4, "doublet": 2, "pulse": 1,
                                                         "multistep": 5}[name])
    assert u[0] == 0.0 and u[-1] == 0.0 and np.abs(u).max() == 1.0
    # examples.multistep_3211 samples a short record of a longer input, cut as it always was
    np.testing.assert_array_equal(pj.examples.multistep_3211(t, 4.5, 0.5), _old_multistep_3211(t, 4.5, 0.5))


def test_the_gust_record_refuses_a_duration_that_cuts_its_inputs():
    with pytest.raises(ValueError, match=r"duration: must be >= 16 s, got 14 s.*rudder doublet"):
        pj.examples.lateral_gust_maneuver(duration=14.0)
