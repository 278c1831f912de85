"""Modal characteristics: eigenvalues, natural frequency and damping, times to double or half,
with CR bounds propagated from the parameter covariance."""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

import helpers as H
import ped_jax as pj

LN2 = math.log(2.0)


@pytest.fixture(scope="module")
def stable_result():
    man = H.with_noise(H.stable_maneuver(), {"alpha": 2e-4, "q": 5e-4}, seed=1)
    return pj.estimate(H.stable_model(), man, schedule=[("coupled", 20)])


@pytest.fixture(scope="module")
def unstable_result():
    man = pj.examples.unstable_linear_maneuver(noise={"alpha": 2e-4, "q": 5e-4, "theta": 1e-4}, seed=1)
    return pj.estimate(pj.examples.unstable_linear_model(), man, schedule=[("decoupled", 3), ("q decoupled", 6)])


def _short_period(p):
    """ω_n, ζ, damped period, time to half of [[Za, 1], [Ma, Mq]] from its trace and determinant."""
    tr, det = p["Za"] + p["Mq"], p["Za"] * p["Mq"] - p["Ma"]
    wn = math.sqrt(det)
    zeta = -tr / (2 * wn)
    return wn, zeta, 2 * math.pi / (wn * math.sqrt(1 - zeta ** 2)), LN2 / (zeta * wn)


@pytest.mark.parametrize("Ma, Mq", [(-8.0, -2.5), (-20.0, -0.6)])
def test_short_period_frequency_and_damping_by_hand(Ma, Mq):
    p = {**H.STABLE_TRUTH, "Ma": Ma, "Mq": Mq}
    md = pj.modes(H.stable_model(), params={"Ma": Ma, "Mq": Mq})
    assert len(md) == 1 and md[0].kind == "oscillatory" and md[0].stability == "stable"
    wn, zeta, period, t_half = _short_period(p)
    m = md[0]
    assert (m.omega_n, m.zeta, m.period, m.time_to_half) == pytest.approx((wn, zeta, period, t_half), rel=1e-12)
    assert math.isnan(m.time_to_double) and m.eigenvalue.imag > 0
    np.testing.assert_allclose(sorted(md.eigenvalues, key=lambda z: z.imag),
                               [m.eigenvalue.conjugate(), m.eigenvalue], rtol=1e-14)
    assert all(math.isnan(v) for v in m.std.values()) and md.propagated == ()
    assert "no CR bounds" in md.table()


def test_unstable_fighter_time_to_double():
    model = pj.examples.unstable_linear_model()
    md = pj.modes(model)
    p = pj.examples.UNSTABLE_TRUTH
    tr, det = p["Za"] + p["Mq"], p["Za"] * p["Mq"] - p["Ma"]
    roots = ((tr + math.sqrt(tr * tr - 4 * det)) / 2, (tr - math.sqrt(tr * tr - 4 * det)) / 2)
    assert [m.stability for m in md] == ["stable", "unstable", "neutral"]  # fastest first; theta integrates q
    assert all(m.kind == "real" for m in md)
    assert md[1].time_to_double == pytest.approx(LN2 / roots[0], rel=1e-12)
    assert md[1].time_to_double == pytest.approx(0.195, abs=5e-4)
    assert md[0].time_to_half == pytest.approx(-LN2 / roots[1], rel=1e-12)
    assert math.isnan(md[2].time_to_double) and math.isnan(md[2].time_to_half)
    table = md.table()
    assert "time to double [s]" in table and "0.1952" in table


def _fd_std(model, result, step=1e-6):
    """CR std of every mode quantity by central differences in θ, then J C Jᵀ."""
    names = [n for n in result.free if math.isfinite(result.std[n])]
    idx = [result.correlation_names.index(n) for n in names]
    C = result.covariance()[np.ix_(idx, idx)]

    def values(params):
        return np.array([[m.value(q) for q in pj.Mode.QUANTITIES] for m in pj.modes(model, params=params)])

    J = []
    for n in names:
        h = step * abs(result.params[n])
        up, down = (values({**result.params, n: result.params[n] + s * h}) for s in (1.0, -1.0))
        J.append((up - down) / (2 * h))
    J = np.stack(J, axis=-1)  # (modes, quantities, parameters)
    return np.sqrt(np.einsum("mqk,kl,mql->mq", J, C, J)), names


def _check_against_fd(model, result):
    md = pj.modes(model, result)
    fd, names = _fd_std(model, result)
    assert md.propagated == tuple(names)
    checked = 0
    for m, row in zip(md, fd):
        for q, sd in zip(pj.Mode.QUANTITIES, row):
            if math.isfinite(m.value(q)) and sd > 0:
                assert m.std[q] == pytest.approx(sd, rel=1e-6), (m, q)
                checked += 1
    return md, checked


def test_cr_bounds_match_a_finite_difference_propagation(stable_result, unstable_result):
    md, checked = _check_against_fd(H.stable_model(), stable_result)
    assert checked == 6  # real, imag, omega_n, zeta, period, time to half
    assert 0 < md[0].std["zeta"] < 0.01 and 0 < md[0].std["omega_n"] < 0.01
    md, checked = _check_against_fd(pj.examples.unstable_linear_model(), unstable_result)
    assert checked == 4  # the real parts and the times to double and to half
    assert 0 < md[1].std["time_to_double"] < 1e-3
    assert "0.1943 ± 0.00045" in md.table()


def test_parameters_without_a_cr_bound_are_held_at_their_values():
    params = {**H.STABLE_TRUTH, "Mq": pj.Parameter(-1.0, bounds=(-1.5, 0.0))}  # the truth -2.5 lies outside
    model = pj.LinearModel(("alpha", "q"), ("de",), ("alpha", "q"), params,
                           F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zde"], ["Mde"]])
    r = pj.estimate(model, H.with_noise(H.stable_maneuver(), {"alpha": 2e-4, "q": 5e-4}, seed=2),
                    schedule=[("coupled", 30)])
    assert list(r.cr_removed) == ["Mq"]
    md, checked = _check_against_fd(model, r)
    assert "Mq" not in md.propagated and checked == 6


def test_covariance_is_the_one_of_the_std_and_correlation(stable_result):
    r = stable_result
    C = r.covariance()
    std = np.sqrt(np.diag(C))
    np.testing.assert_allclose(std, [r.std[n] for n in r.free], rtol=1e-12)
    np.testing.assert_allclose(C / np.outer(std, std), r.correlation, atol=1e-12)
    np.testing.assert_allclose(C, np.linalg.inv(r.information), rtol=1e-8)


def test_linearised_model_equals_the_linear_model(stable_result):
    def state_fn(x, u, p):
        alpha, q = x
        return jnp.stack([p["Za"] * alpha + q + p["Zde"] * u[0],
                          p["Ma"] * jnp.sin(alpha) + p["Mq"] * q + p["Mde"] * u[0]])

    nonlinear = pj.Model(("alpha", "q"), ("de",), ("alpha", "q"), state_fn, lambda x, u, p: x,
                         dict(H.STABLE_TRUTH))
    linear = H.stable_model()
    a = pj.modes(linear, stable_result)
    b = pj.modes(nonlinear, stable_result, x={"alpha": 0.0, "q": 0.1}, u=[0.02])
    np.testing.assert_allclose(b.A, a.A, rtol=1e-15)
    np.testing.assert_allclose(b.eigenvalues, a.eigenvalues, rtol=1e-13)
    for q in ("omega_n", "zeta", "period", "time_to_half"):
        assert b[0].std[q] == pytest.approx(a[0].std[q], rel=1e-10)
    assert b.point == {"x": {"alpha": 0.0, "q": 0.1}, "u": {"de": 0.02}} and a.point is None
    # at alpha = 0.3 the jacobian has Ma cos(0.3): the linear model with that F
    c = pj.modes(nonlinear, stable_result, x=[0.3, 0.0])
    tilted = pj.LinearModel(("alpha", "q"), ("de",), ("alpha", "q"), dict(H.STABLE_TRUTH),
                            F=lambda p: jnp.array([[p["Za"], 1.0], [p["Ma"] * jnp.cos(0.3), p["Mq"]]]))
    d = pj.modes(tilted, stable_result)
    np.testing.assert_allclose(c.A, d.A, rtol=1e-14)
    assert c[0].std["zeta"] == pytest.approx(d[0].std["zeta"], rel=1e-10)
    assert "linearised at alpha = 0.3, q = 0, de = 0" in c.table()


def test_one_modes_program_per_model_structure(stable_result):
    """New parameter values, a new point and a rebuilt model reuse the program (it was traced on
    every call)."""
    from ped_jax._seam import trace_counts

    def nonlinear():
        return pj.Model(("alpha", "q"), ("de",), ("alpha", "q"), _sine_state_fn, lambda x, u, p: x,
                        dict(H.STABLE_TRUTH))

    pj.modes(H.stable_model(), stable_result)
    pj.modes(nonlinear(), stable_result, x=[0.1, 0.0])
    pj.modes(H.stable_model(), params={"Ma": -7.0, "Mq": -3.0})  # no result: nothing propagated
    n = trace_counts()["modes"]
    a = pj.modes(H.stable_model().with_parameters({"Ma": -6.0}), stable_result)
    b = pj.modes(nonlinear(), stable_result, x=[0.3, 0.1], u=[0.01])
    c = pj.modes(H.stable_model(), params={"Ma": -6.0})
    assert trace_counts()["modes"] == n
    assert a.A[1, 0] == stable_result.params["Ma"] and c.A[1, 0] == -6.0
    assert b.point["x"] == {"alpha": 0.3, "q": 0.1}


def _sine_state_fn(x, u, p):
    return jnp.stack([p["Za"] * x[0] + x[1] + p["Zde"] * u[0],
                      p["Ma"] * jnp.sin(x[0]) + p["Mq"] * x[1] + p["Mde"] * u[0]])


def test_modes_in_the_summary_and_the_json(stable_result):
    r, model = stable_result, H.stable_model()
    md = pj.modes(model, r)
    text = r.summary(modes=model)
    assert text == r.summary() + "\n\n" + md.table()
    assert r.summary(modes=md) == text
    assert "modes" not in json.loads(r.to_json())
    d = json.loads(r.to_json(modes=model))
    assert d["modes"]["modes"][0]["omega_n"] == md[0].omega_n
    assert d["modes"]["modes"][0]["time_to_double"] is None  # not a number: null, as elsewhere
    back = pj.EstimationResult.from_json(r.to_json(modes=model))
    assert back.modes.table() == md.table() and back.summary() == text
    assert back.to_json() == r.to_json(modes=model)
    np.testing.assert_array_equal(back.modes.eigenvalues, md.eigenvalues)


def test_bad_arguments_name_the_argument(stable_result):
    nonlinear = pj.Model(("alpha", "q"), ("de",), ("alpha", "q"),
                         lambda x, u, p: jnp.stack([p["a"] * x[0] + x[1], -x[0] + u[0]]), lambda x, u, p: x,
                         {"a": -1.0})
    for kw in ({}, {"x": [1.0]}, {"x": {"alpha": 0.0, "r": 0.0}}):
        with pytest.raises(ValueError, match="^x: "):
            pj.modes(nonlinear, **kw)
    with pytest.raises(ValueError, match="^u: "):
        pj.modes(nonlinear, x=[0.0, 0.0], u=[1.0, 2.0])
    with pytest.raises(ValueError, match="^params: "):
        pj.modes(H.stable_model(), stable_result, params={"Ma": -3.0})
    with pytest.raises(ValueError, match="^params: 'Xa' is not a parameter"):
        pj.modes(H.stable_model(), params={"Xa": -3.0})
    with pytest.raises(ValueError, match="^result: .* another model"):
        pj.modes(pj.examples.unstable_linear_model(), stable_result)
    with pytest.raises(TypeError, match="^model: "):
        pj.modes("model")
    with pytest.raises(TypeError, match="^modes: "):
        stable_result.summary(modes="short period")
