"""The filter error method: the output error method at F = 0, process noise, unstable aircraft."""

import helpers as H
import numpy as np
import pytest
import scipy.linalg as sl

import ped_jax as pj
from ped_jax import examples

estimate_fem = pj.estimate_fem

START_30 = H.offsets(H.STABLE_TRUTH, {k: 30.0 for k in H.STABLE_TRUTH})
UNSTABLE_OFFSETS = {"Za": 60.0, "Zeta": 50.0, "Ma": 70.0, "Mq": 100.0, "Meta": 125.0}
F_TRUE = {"alpha": 0.004, "q": 0.02}  # rad/s/√Hz, rad/s²/√Hz
NOISE = {"alpha": 5e-4, "q": 1e-3}
N_SEEDS = 16


def _turbulent_maneuver(seed, n=500, dt=0.02, F=None):
    """The stable short period driven by process noise F w (exact discretisation, Van Loan), with
    sensor noise; the deterministic part by the estimator's RK4 step, inputs linear between samples.
    ``F``: the (2, 2) distribution matrix, default diag(F_TRUE); zero: no process noise.
    NumPy only: no program of its own to compile."""
    A, B, _, _ = H.stable_model().matrices()
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    de = H.multistep_3211(t, t_start=0.5, unit=0.5, amplitude=0.02)
    F = np.diag([F_TRUE["alpha"], F_TRUE["q"]]) if F is None else np.asarray(F)
    Q = F @ F.T
    E = sl.expm(np.block([[-A, Q], [np.zeros((2, 2)), A.T]]) * dt)
    Qd = E[2:, 2:].T @ E[:2, 2:]
    Lq = np.linalg.cholesky(0.5 * (Qd + Qd.T)) if np.any(F) else np.zeros((2, 2))  # F = 0: sensor noise only

    def f(x, u):
        return A @ x + B @ u

    X = np.zeros((n, 2))
    for k in range(n - 1):
        x, u0, u1 = X[k], de[k:k + 1], de[k + 1:k + 2]
        um = 0.5 * (u0 + u1)
        k1 = f(x, u0)
        k2 = f(x + dt / 2 * k1, um)
        k3 = f(x + dt / 2 * k2, um)
        k4 = f(x + dt * k3, u1)
        X[k + 1] = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4) + Lq @ rng.standard_normal(2)
    out = {s: X[:, i] + NOISE[s] * rng.standard_normal(n) for i, s in enumerate(("alpha", "q"))}
    return pj.Maneuver(t, {"de": de}, out, name=f"turbulence {seed}", initial_state={"alpha": 0.0, "q": 0.0})


def test_without_process_noise_it_is_the_output_error_method():
    model = H.stable_model()
    # The model's own response with sensor noise alone: the records of the other tests here without
    # their process noise (their shapes, so the output error program is the one they compile).
    man = _turbulent_maneuver(3, F=np.zeros((2, 2)))
    oem = pj.estimate(model, man, start=START_30, schedule=[("coupled", 20)], rtol=1e-12)
    oem = pj.estimate(model, man, start=oem.estimates, schedule=[("coupled", 20)], rtol=1e-12)  # polished
    fem = estimate_fem(model, man, start=START_30, process_noise={"alpha": 0.0, "q": 0.0},
                       fixed=("F_alpha", "F_q"), rtol=1e-12)
    r = fem
    assert r.status is pj.Status.CONVERGED, r.message
    assert oem.status is pj.Status.CONVERGED
    for k in H.STABLE_TRUTH:
        assert abs(r.params[k] / oem.params[k] - 1) < 1e-8, k
        assert abs(r.std[k] / oem.std[k] - 1) < 1e-6, k
    np.testing.assert_allclose(np.diag(r.R), np.diag(oem.R), rtol=1e-6)
    assert np.all(fem.filter.gain[0] == 0.0) and fem.params["F_alpha"] == 0.0 and fem.params["F_q"] == 0.0
    np.testing.assert_allclose(fem.residuals[0], oem.residuals[0], atol=1e-9)


def test_process_noise_estimates_within_cr_bounds():
    model = H.stable_model()
    truth = {**H.STABLE_TRUTH, "F_alpha": F_TRUE["alpha"], "F_q": F_TRUE["q"]}
    z, iterations = [], []
    for seed in range(N_SEEDS):
        fem = estimate_fem(model, _turbulent_maneuver(seed), start=START_30, process_noise=["alpha", "q"])
        r = fem
        assert r.status is pj.Status.CONVERGED, (seed, r.message)
        assert max(fem.filter.spectral_radius) < 1.0 and max(fem.filter.riccati_error) < 1e-8
        z.append([(r.params[k] - truth[k]) / r.std[k] for k in truth])
        iterations.append(r.iterations)
    z = np.array(z)
    # 112 draws of a standard normal: none beyond 4, at most 2 beyond 3 (expected 0.3).
    assert np.abs(z).max() < 4.0, np.abs(z).max(axis=0)
    assert np.sum(np.abs(z) > 3.0) <= 2, np.abs(z).max(axis=0)
    # The CR std match the spread: rms of the standardised errors per parameter near 1.
    rms = np.sqrt(np.mean(z ** 2, axis=0))
    assert np.all((rms > 0.6) & (rms < 1.6)), rms
    assert max(iterations) <= 25


def test_output_error_is_biased_by_the_same_process_noise():
    """The data of the test above carry process noise that the output error method cannot model."""
    model, man = H.stable_model(), _turbulent_maneuver(0)
    oem = pj.estimate(model, man, start=START_30, schedule=[("coupled", 20)])
    fem = estimate_fem(model, man, start=START_30, process_noise=["alpha", "q"])
    off = {k: abs(oem.params[k] - v) / oem.std[k] for k, v in H.STABLE_TRUTH.items()}
    assert max(off.values()) > 5.0, off
    assert max(abs(fem.params[k] - v) / fem.std[k] for k, v in H.STABLE_TRUTH.items()) < 3.0


def test_unstable_fighter_converges_coupled_where_output_error_diverges():
    model = H.unstable_model()
    man = examples.unstable_linear_maneuver(noise={"alpha": 2e-4, "q": 5e-4, "theta": 1e-4}, seed=1)
    start = H.offsets(H.UNSTABLE_TRUTH, UNSTABLE_OFFSETS)
    oem = pj.estimate(model, man, start=start, schedule=[("coupled", 10)])
    assert oem.status is pj.Status.DIVERGED
    # Process noise in the unstable pitch equation is what the filter needs to stay stable.
    fem = estimate_fem(model, man, start=start, process_noise=["q"], max_iterations=40)
    r = fem
    assert r.status is pj.Status.CONVERGED, r.message
    assert "floor" not in r.message, r.message
    assert max(fem.filter.spectral_radius) < 1.0
    for k, v in H.UNSTABLE_TRUTH.items():
        assert abs(r.params[k] - v) < 3.0 * r.std[k], (k, r.params[k], r.std[k])
    assert fem.params["F_q"] < 1e-3  # the data have no process noise: its estimate falls towards 0
    assert "F_q" in r.summary()


def test_a_filter_that_cannot_be_stabilised_is_reported():
    """Without process noise the unstable airframe's filter is the open-loop simulation."""
    model = H.unstable_model()
    man = examples.unstable_linear_maneuver(noise={"alpha": 2e-4, "q": 5e-4, "theta": 1e-4}, seed=1)
    fem = estimate_fem(model, man, start=H.offsets(H.UNSTABLE_TRUTH, UNSTABLE_OFFSETS),
                       process_noise={s: 0.0 for s in model.states}, fixed=[f"F_{s}" for s in model.states])
    r = fem
    assert r.status in (pj.Status.DIVERGED, pj.Status.SINGULAR)
    assert "Riccati" in r.message or "stabilise" in r.message, r.message
    assert r.iterations == 0 and all(np.isnan(v) for v in r.std.values())


@pytest.mark.parametrize("kwargs, match", [
    ({"process_noise": ["beta"]}, "process_noise: \\['beta'\\] are not states"),
    ({"process_noise": {"q": -1.0}}, "process_noise\\['q'\\]: F must be >= 0"),
    ({"process_noise": {"q": 0.0}}, "start\\['F_q'\\]: a free noise entry needs a start > 0"),
    ({"method": "newton"}, "method: 'newton' is not one of"),
    ({"fixed": ["F_x"]}, "fixed: \\['F_x'\\] are not parameters"),
])
def test_bad_input_names_the_field(kwargs, match):
    model = H.stable_model()
    with pytest.raises(ValueError, match=match):
        estimate_fem(model, _turbulent_maneuver(0, n=50), **kwargs)  # NumPy data: nothing to compile


def test_gain_is_the_steady_state_kalman_gain_of_the_discretised_model():
    """Φ = exp(AΔt); Q_d = P∞ - Φ P∞ Φᵀ from the continuous Lyapunov equation; P from SciPy's DARE."""
    model, man = H.stable_model(), _turbulent_maneuver(1)
    fem = estimate_fem(model, man, start=START_30, process_noise=["alpha", "q"])
    r = fem
    A, _, C, _ = model.matrices(r.params)
    Phi = sl.expm(A * man.dt)
    Pinf = sl.solve_continuous_lyapunov(A, -np.diag([fem.params["F_alpha"] ** 2, fem.params["F_q"] ** 2]))
    Qd = Pinf - Phi @ Pinf @ Phi.T
    P = sl.solve_discrete_are(Phi.T, C.T, Qd, r.R)
    K = P @ C.T @ np.linalg.inv(C @ P @ C.T + r.R)
    np.testing.assert_allclose(fem.filter.prediction_covariance[0], P, rtol=1e-7)
    np.testing.assert_allclose(fem.filter.gain[0], K, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(fem.filter.innovation_covariance[0], C @ P @ C.T + r.R, rtol=1e-7)
    assert 0.0 < fem.filter.kc_max[0] <= 1.0 and fem.filter.spectral_radius[0] < 1.0


def test_gradient_through_the_implicit_riccati_derivative_matches_central_differences():
    """The innovations' gradient (forward mode, the Riccati solution differentiated implicitly)."""
    from ped_jax._seam import fem_functions

    import jax

    z0, cost, gradient = fem_functions(H.stable_model(), _turbulent_maneuver(2, n=200), start=START_30,
                                       process_noise=["alpha", "q"])
    z0 = np.asarray(z0)
    n = z0.shape[0]
    h = 1e-5 * np.maximum(1.0, np.abs(z0))
    steps = np.diag(h)
    points = np.concatenate([z0 + steps, z0 - steps])  # every parameter's central difference, as before
    # One compiled program (the gradient and the cost at all 2n points, one after another in a
    # lax.map: each cost the same program as alone) instead of the likelihood eagerly, op by op.
    g, c = jax.jit(lambda z, pts: (gradient(z), jax.lax.map(cost, pts)))(z0, points)
    g, c = np.asarray(g), np.asarray(c)
    for i in range(n):
        fd = (float(c[i]) - float(c[n + i])) / (2 * h[i])
        assert abs(fd - g[i]) <= 1e-7 * max(abs(g[i]), 1e-3 * np.max(np.abs(g))), (i, fd, g[i])


def test_a_full_process_noise_matrix_is_estimated():
    """Correlated process noise (Q = F Fᵀ, F lower triangular) over 16 records in one vmapped program."""
    F = np.array([[0.004, 0.0], [0.012, 0.016]])
    records = [_turbulent_maneuver(500 + s, F=F) for s in range(16)]
    results = pj.estimate_fem_batch(H.stable_model(), records, start=START_30, process_noise=["alpha", "q"],
                                    process_noise_form="full")
    assert all(r.status is pj.Status.CONVERGED for r in results), {r.message for r in results}
    truth = {**H.STABLE_TRUTH, "F_alpha": F[0, 0], "F_q": F[1, 1], "F_q__alpha": F[1, 0]}
    z = np.array([[(r.params[k] - v) / r.std[k] for k, v in truth.items()] for r in results])
    assert np.all(np.abs(z.mean(axis=0)) < 0.75), dict(zip(truth, z.mean(axis=0)))  # the mean of 16: std 0.25
    rms = np.sqrt(np.mean(z ** 2, axis=0))
    assert np.all((rms > 0.5) & (rms < 1.6)), dict(zip(truth, rms))
    Fi = results[0].filter.F
    assert Fi[0, 1] == 0.0 and Fi[1, 0] == results[0].params["F_q__alpha"]
    assert "F_q__alpha" in results[0].summary()


def test_the_extended_filter_of_a_linear_model_is_the_steady_state_filter():
    # 500 samples, as the other records here: the steady-state program is theirs (compiled once)
    model, man = H.stable_model(), _turbulent_maneuver(4)
    kw = dict(start=START_30, process_noise=["alpha", "q"], rtol=1e-10, max_iterations=40)
    steady = estimate_fem(model, man, **kw)
    extended = estimate_fem(model, man, filter_form="extended", **kw)
    assert steady.status is extended.status is pj.Status.CONVERGED, (steady.message, extended.message)
    assert extended.filter.form == "extended"
    for k in steady.params:
        assert abs(extended.params[k] / steady.params[k] - 1) < 1e-7, k
    np.testing.assert_allclose(extended.residuals[0], steady.residuals[0], atol=1e-9)


def test_the_extended_filter_without_process_noise_is_the_output_error_method_on_a_nonlinear_model():
    from ped_jax.models import hfb320

    model = hfb320.model()
    t = np.arange(0, 15, 0.1)
    de = -0.05 + pj.inputs.multistep_3211(0.02, 1.0, t=t, t_start=2.0)[1]
    blank = pj.Maneuver(t, {"delta_e": de, "F_e": np.full(t.size, 2000.0)}, {}, initial_state=hfb320.INITIAL_STATE)
    sim = pj.simulate(model, blank)
    rng = np.random.default_rng(0)
    noise = {"V": 0.1, "alpha": 1e-3, "theta": 1e-3, "q": 1e-3, "qdot": 5e-3, "a_x": 0.02, "a_z": 0.05}
    out = {o: sim.output(o) + noise[o] * rng.standard_normal(t.size) for o in model.outputs}
    man = pj.Maneuver(t, blank.inputs, out, initial_state=hfb320.INITIAL_STATE, name="simulated")
    start = {k: 1.1 * v for k, v in hfb320.START.items()}
    oem = pj.estimate(model, man, start=start, schedule=[("coupled", 30)], rtol=1e-10)
    fem = estimate_fem(model, man, start=start, process_noise={"alpha": 0.0, "q": 0.0}, fixed=("F_alpha", "F_q"),
                       filter_form="extended", rtol=1e-10, max_iterations=40)
    assert oem.status is fem.status is pj.Status.CONVERGED, fem.message
    # The same estimates, up to where each stopped (CD0 is the least determined: 2e-7 relative).
    for k in hfb320.START:
        assert abs(fem.params[k] - oem.params[k]) < 1e-4 * oem.std[k], (k, (fem.params[k] - oem.params[k]) / oem.std[k])
        assert abs(fem.std[k] / oem.std[k] - 1) < 1e-4, k


def test_levenberg_marquardt_reaches_the_gauss_newton_estimates():
    model, man = H.stable_model(), _turbulent_maneuver(5)
    kw = dict(start=START_30, process_noise=["alpha", "q"], rtol=1e-9, max_iterations=60)
    gn = estimate_fem(model, man, **kw)
    lm = estimate_fem(model, man, method="lm", **kw)
    assert gn.status is lm.status is pj.Status.CONVERGED, (gn.message, lm.message)
    for k in gn.params:
        assert abs(lm.params[k] - gn.params[k]) < 1e-3 * gn.std.get(k, np.inf), k
