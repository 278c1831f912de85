"""Truth simulator (ped_jax.aircraft): trim, stability, reference derivatives, the 3211 record."""

import math

import equinox as eqx
import jax
import numpy as np
import pytest

import ped_jax as pj
import ped_jax.aircraft as ac
from ped_jax.aircraft import _aero
from ped_jax.experiments.paper1990 import paper

D2R = math.pi / 180.0
_rhs = eqx.filter_jit(ac.closed_loop_rhs)


@pytest.fixture(scope="module")
def record():
    return ac.simulate_3211(seed=0, noise=True)


@pytest.fixture(scope="module")
def trim_point(record):
    return record.trim


def test_float64(record):
    assert record.clean.alpha.dtype == np.float64
    assert record.noisy.q.dtype == np.float64


def test_isa_5000m():
    temp, p, rho, a = ac.isa(5000.0)
    assert float(temp) == pytest.approx(255.65, abs=1e-9)
    assert float(p) == pytest.approx(54019.9, rel=1e-4)
    assert float(rho) == pytest.approx(0.73612, rel=1e-4)
    assert float(a) == pytest.approx(320.53, rel=1e-4)


def test_trim_residual(trim_point):
    assert float(trim_point.residual) < 1e-8
    # the full closed-loop derivative at trim, recomputed independently
    xdot, aux = _rhs(ac.default_aircraft(), trim_point.x0, 0.0, trim_point.alpha,
                     trim_point.delta_pitch, trim_point.thrust)
    xdot = np.asarray(xdot)
    keep = [i for i, n in enumerate(ac.STATE_NAMES) if n not in ("psi", "x_n", "y_e")]
    assert np.max(np.abs(xdot[keep])) < 1e-8
    # straight and level: theta = alpha, body-axis nz = cos(alpha), Mach as requested
    assert float(trim_point.theta) == float(trim_point.alpha)
    assert float(-aux["az"] / 9.80665) == pytest.approx(math.cos(float(trim_point.alpha)), abs=1e-9)
    assert float(trim_point.mach) == pytest.approx(0.55, abs=1e-12)
    assert 0.0 < float(trim_point.alpha) < 10 * D2R
    assert float(trim_point.thrust) > 0.0


def test_trim_coefficients(record):
    c0 = ac.trim_coefficients(record)
    const = record.constants
    # lift balances weight (thrust along body x tilted by alpha also carries a little)
    cn_weight = (const.mass * const.g - float(const.thrust) * math.sin(float(const.alpha0))) / (
        float(const.qbar0) * const.S * math.cos(float(const.alpha0)))
    assert c0["CN0"] == pytest.approx(cn_weight, rel=5e-3)
    assert abs(c0["Cm0"]) < 1e-12
    assert c0["CT0"] < 0.0  # aerodynamic drag along x, thrust balances it


def test_open_loop_time_to_double(trim_point):
    ev = ac.open_loop_eigenvalues(trim_point)
    unstable = ev[ev.real > 0]
    assert len(unstable) == 1 and abs(unstable[0].imag) < 1e-12  # real divergence
    t2 = ac.time_to_double(trim_point)
    assert 0.15 <= t2 <= 0.3


def test_closed_loop_stable(trim_point):
    ev = ac.closed_loop_eigenvalues(trim_point)
    assert ev.shape == (16,)
    assert np.all(ev.real < 0.0)


def test_closed_loop_3211_bounded(record):
    c = record.clean
    a0 = float(record.trim.alpha)
    assert np.all(np.abs(np.asarray(c.alpha) - a0) < 5 * D2R)
    assert np.all(np.abs(np.asarray(c.q)) < 30 * D2R)
    assert np.all(np.abs(np.asarray(c.nz) - 1.0) < 2.0)
    # the response is decaying after the stick returns to centre
    n_end = round(record.maneuver.t_end / record.maneuver.dt)
    q = np.abs(np.asarray(c.q))
    assert q[-24:].max() < q[:n_end].max()
    # the symmetric manoeuvre stays wings level
    for name in ("beta", "p", "r", "phi"):
        assert np.max(np.abs(np.asarray(getattr(c, name)))) < 1e-10


def test_surfaces_coordinated(record):
    c = record.clean
    # symmetric trailing edges
    np.testing.assert_allclose(c.eta1, c.eta4, rtol=0, atol=1e-14)
    np.testing.assert_allclose(c.eta2, c.eta3, rtol=0, atol=1e-14)
    # canard and trailing edges move together, highly (negatively) correlated, not identical
    r = np.corrcoef(np.asarray(c.eta_can), np.asarray(c.eta2))[0, 1]
    assert -0.999 < r < -0.9
    # the surfaces moved within their limits
    act = ac.FCS().actuators
    pos = np.asarray(record.states[:, 12:19])
    assert np.all(pos >= np.asarray(act.pos_min) - 1e-12) and np.all(pos <= np.asarray(act.pos_max) + 1e-12)


def test_reference_derivatives_match_central_differences(trim_point):
    ref = ac.reference_derivatives(trim_point)
    assert tuple(ref) == ac.REFERENCE_NAMES
    assert all(math.isfinite(v) for v in ref.values())
    z0 = np.asarray(ac.reference_point(trim_point))
    f = jax.jit(ac.longitudinal_aero)
    h = 1e-6
    rows = {"CT": 0, "CN": 1, "Cm": 2}
    for name, value in ref.items():
        coeff, var = name.split("_", 1)
        k = ac.REFERENCE_INPUTS.index(var)
        e = np.zeros_like(z0)
        e[k] = h
        fd = (float(f(z0 + e)[rows[coeff]]) - float(f(z0 - e)[rows[coeff]])) / (2 * h)
        assert value == pytest.approx(fd, rel=1e-6, abs=1e-9), name


def test_reference_derivatives_signs(trim_point):
    ref = ac.reference_derivatives(trim_point)
    assert ref["CN_alpha"] > 0 and ref["Cm_alpha"] > 0  # statically unstable
    assert ref["Cm_q"] < 0 and ref["Cm_alphadot"] < 0
    assert ref["Cm_eta_can"] > 0 and ref["CN_eta_can"] > 0  # canard ahead of the CG
    for i in range(1, 5):
        assert ref[f"Cm_eta{i}"] < 0 < ref[f"CN_eta{i}"]  # flaperons aft of the CG


def test_the_data_set_is_locally_described_by_its_trim_derivatives(record):
    """The paper's kind of data set: the least-squares linear fit of the true coefficients along
    the maneuver lies within FIT_TOLERANCE_PCT of the trim derivatives, for each estimated one."""
    ref = ac.reference_derivatives(record)
    fit = ac.linear_fit(record, ac.ESTIMATED)
    assert tuple(fit) == ac.ESTIMATED
    for n in ac.ESTIMATED:
        assert abs(fit[n] / ref[n] - 1.0) * 100.0 <= paper.FIT_TOLERANCE_PCT, (n, fit[n], ref[n])
    # the fit is a real fit: a data set with the trim derivatives scaled fits back to those
    scaled = {**ref, "CN_q": 2.0 * ref["CN_q"]}
    assert ac.linear_fit(record, ["CN_q"], scaled)["CN_q"] != pytest.approx(scaled["CN_q"], rel=0.2)
    with pytest.raises(ValueError, match="not reference derivatives of CN or Cm"):
        ac.linear_fit(record, ["CN_foo"])


@jax.jit
def _coefficients(alpha, mach, surfaces):
    """The data set's coefficients in symmetric flight without rates (angles in rad)."""
    return ac.aero_coefficients(ac.default_aero_data(), alpha, 0.0, mach, 0.0, 0.0, 0.0, 0.0, 0.0, surfaces)


def test_the_data_set_is_nonlinear_where_real_data_are():
    """Lift-curve break at high alpha, canard stall and flaperon saturation at large deflections;
    straight inside the flown envelope (alpha 3-7 deg, deflections within 12 deg)."""
    def coeffs(alpha, surfaces):
        return np.asarray(_coefficients(alpha * D2R, 0.55, np.asarray(surfaces) * D2R))

    def slope(alpha, k=2, surface=None, defl=0.0):
        s = np.zeros(7)
        if surface is None:
            return (coeffs(alpha + 0.01, s)[k] - coeffs(alpha - 0.01, s)[k]) / (0.02 * D2R)
        hi, lo = s.copy(), s.copy()
        hi[surface], lo[surface] = defl + 0.01, defl - 0.01
        return (coeffs(alpha, hi)[k] - coeffs(alpha, lo)[k]) / (0.02 * D2R)

    cn_a = slope(4.0)
    assert slope(3.0) == pytest.approx(cn_a, rel=2e-3) and slope(7.0) == pytest.approx(cn_a, rel=2e-3)
    assert slope(30.0) < 0.5 * cn_a  # past the lift-curve break
    for surface, large in ((0, 25.0), (1, 24.0)):  # canard, outboard flaperon
        small = slope(4.0, surface=surface, defl=0.0)
        assert slope(4.0, surface=surface, defl=8.0) == pytest.approx(small, rel=2e-3)
        assert slope(4.0, surface=surface, defl=large) / small < 0.6  # stalled, saturated


def test_splines_have_the_full_slope_at_breakpoints():
    """The interpolation's slope at a breakpoint itself is the spline's, not half of it."""
    grad = jax.jit(jax.grad(lambda a: _coefficients(a, 0.55, jax.numpy.zeros(7))[2]))
    on, off = float(grad(5.0 * D2R)), float(grad(5.0 * D2R + 1e-7))
    assert on == pytest.approx(off, rel=1e-5)


def test_tables_are_splines_through_the_tabulated_values():
    data = ac.default_aero_data()
    design = _aero.AeroDesign()
    a = np.asarray(data.alpha_bp)
    tab = _aero._basic_tables(a[:, None], np.asarray(data.mach_bp)[None, :], design)
    np.testing.assert_allclose(np.asarray(data.basic[0]), tab, rtol=0, atol=0)
    k = int(np.searchsorted(a, 6 * D2R))
    value = _coefficients(a[k], 0.5, jax.numpy.zeros(7))
    surf0 = np.asarray(data.controls[0, :, :, k, 15]).sum(axis=0)  # zero deflection: breakpoint 15
    np.testing.assert_allclose(float(value[2]), tab[1, k, 3] + surf0[2], rtol=0, atol=1e-14)


def test_channels_and_noise_are_one_table():
    assert len(ac.CHANNELS) == 34 and tuple(ac.CHANNEL_UNITS) == ac.CHANNELS
    lv = ac.NoiseLevels(alpha=1e-3)
    assert lv.alpha == 1e-3 and lv.q == ac.NoiseLevels().q and len(lv.sigma) == 34
    with pytest.raises(ValueError, match="not channels"):
        ac.NoiseLevels(alfa=1e-3)
    ch = ac.Channels.from_dict({n: np.full(3, float(i)) for i, n in enumerate(ac.CHANNELS)})
    assert float(ch.nz[0]) == ac.CHANNELS.index("nz") and ch.stack(("q", "V")).shape == (3, 2)
    with pytest.raises(AttributeError):
        ch.alfa


def test_linearisation_leaves_model_error(record):
    lin = ac.linearised_coefficients(record)
    for c in ("CN", "Cm"):
        true = np.asarray(record.coefficients[c])
        err = np.asarray(lin[c]) - true
        assert np.abs(err[0]) < 1e-9  # exact at trim
        # not along the manoeuvre, but small: the flown envelope is where the data set is straight
        assert 1e-6 * np.std(true) < np.sqrt(np.mean(err**2)) < 1e-2 * np.std(true)


def test_3211_shape_and_timing(record):
    m = record.maneuver
    dt = m.dt
    assert m.t_end == pytest.approx(m.t_start + 7 * m.unit) and m.t_end <= (record.n_samples - 1) * dt
    stick = np.asarray(record.clean.stick)
    k0, ku = round(m.t_start / dt), round(m.unit / dt)
    assert np.all(stick[:k0] == 0.0)
    levels, k = [], k0
    for n_units, sign in zip((3, 2, 1, 1), (1, -1, 1, -1)):
        seg = stick[k:k + n_units * ku]
        assert np.all(seg == sign * m.amplitude)
        levels.append(np.sign(seg[0]))
        k += n_units * ku
    assert levels == [1, -1, 1, -1]
    assert np.all(stick[k:] == 0.0)
    # the package's one 3211 generator made it: held over each sample interval
    np.testing.assert_array_equal(m.stick(np.asarray(record.t) + 0.5 * dt), stick)
    np.testing.assert_array_equal(stick, pj.examples.multistep_3211(
        np.arange(record.n_samples) * dt + 0.5 * dt, m.t_start, m.unit, m.amplitude))


def test_record_layout(record):
    assert record.n_samples == 236
    t = np.asarray(record.t)
    np.testing.assert_allclose(np.diff(t), 0.0125, rtol=0, atol=1e-12)
    assert t[0] == 0.0
    for ch in (record.clean, record.noisy):
        for name in ac.CHANNELS:
            x = np.asarray(getattr(ch, name))
            assert x.shape == (236,), name
            assert np.all(np.isfinite(x)), name
    assert record.states.shape == (236, ac.N_STATES)
    assert record.inputs().shape == (236, 6)
    np.testing.assert_allclose(record.clean.nz, -np.asarray(record.clean.az) / record.constants.g)


def test_noise_is_seeded(record):
    same = ac.simulate_3211(seed=0)
    other = ac.simulate_3211(seed=1)
    clean = ac.simulate_3211(seed=0, noise=False)
    np.testing.assert_array_equal(same.noisy.alpha, record.noisy.alpha)
    np.testing.assert_array_equal(same.noisy.nz, record.noisy.nz)
    assert not np.allclose(other.noisy.alpha, record.noisy.alpha)
    np.testing.assert_array_equal(other.clean.alpha, record.clean.alpha)
    np.testing.assert_array_equal(clean.noisy.q, clean.clean.q)
    # noise at the documented levels
    lv = record.noise_levels
    for name in ("alpha", "q", "theta", "V", "nz"):
        res = np.asarray(getattr(record.noisy, name)) - np.asarray(getattr(record.clean, name))
        assert np.std(res) == pytest.approx(getattr(lv, name), rel=0.25), name
    # inputs left clean by default
    np.testing.assert_array_equal(record.noisy.eta_can, record.clean.eta_can)


def test_implicit_rate_terms_consistent(record):
    """The alphadot / qdot aero terms are solved exactly: the outputs satisfy the EOM."""
    k = 60  # mid-manoeuvre
    tp, af = record.trim, ac.Airframe()
    x = record.states[k]
    xdot, aux = _rhs(ac.default_aircraft(), x, record.clean.stick[k], tp.alpha, tp.delta_pitch, tp.thrust)
    u, w, q, theta = (float(x[i]) for i in (0, 2, 4, 7))
    udot, wdot, qdot = (float(xdot[i]) for i in (0, 2, 4))
    qs = float(aux["qbar"]) * af.S
    assert float(aux["alphadot"]) == pytest.approx((u * wdot - w * udot) / (u * u + w * w), rel=1e-10)
    assert abs(float(aux["alphadot"])) > 1e-3 and abs(qdot) > 1e-3
    assert af.Iy * qdot == pytest.approx(qs * af.cbar * float(aux["Cm"]), rel=1e-10)
    assert wdot - q * u - af.g * math.cos(theta) == pytest.approx(-qs * float(aux["CN"]) / af.mass, rel=1e-10)
    assert float(record.clean.qdot[k]) == pytest.approx(qdot, rel=1e-13)  # two compiled programs
