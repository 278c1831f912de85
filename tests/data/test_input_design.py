"""ped_jax.inputs.design: Fisher-optimal inputs (small models, few harmonics, few BFGS steps)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import STABLE_TRUTH, stable_model

import ped_jax as pj
from ped_jax import examples, inputs
from ped_jax._seam import trace_counts

NOISE = {"alpha": 2e-4, "q": 5e-4}
# one structure for the open-loop multisine tests: they share one compiled program
BASE = dict(noise=NOISE, amplitude=0.02, duration=6.0, dt=0.05, t_start=0.5, f_min=0.2, f_max=1.0,
            excursions={"alpha": 0.01}, step_3211=0.5, starts=2, max_steps=25)


@pytest.fixture(scope="module")
def designed():
    return inputs.design(stable_model(), **BASE)


def _information_by_differences(model, design, which="designed", rel=1e-6):
    """M = Σ Sᵀ R⁻¹ S with S by central differences of pj.simulate (the check, not the method)."""
    m = design.maneuver(which)
    names = design.parameters
    S = []
    for n in names:
        h = rel * abs(design.values[n])
        up = pj.simulate(model, m, params={n: design.values[n] + h}).outputs
        dn = pj.simulate(model, m, params={n: design.values[n] - h}).outputs
        S.append((up - dn) / (2 * h))
    S = np.stack(S, axis=-1)  # (N, ny, n)
    w = np.array([NOISE[o] ** -2 for o in model.outputs])
    return np.einsum("nyi,y,nyj->ij", S, w, S)


def test_limits_hold_and_the_design_beats_the_multisine_of_its_band(designed):
    d = designed
    assert d.u.shape == (d.t.size, 1) and d.input_names == ("de",) and d.family == "multisine"
    assert np.abs(d.u).max() <= 0.02 * (1 + 1e-12)
    for name, c in d.candidates.items():
        assert np.abs(c.v).max() <= 0.02 * (1 + 1e-12), name
        assert np.abs(c.X[:, 0]).max() <= 0.01 * (1 + 1e-9), name  # |Δα| (the base response is 0)
        assert all(x <= 1 + 1e-9 for x in c.ratios["excursion"].values()), name
    assert d.active and all(a.startswith(("peak", "excursion")) for a in d.active)
    assert d.active == d.designed.active
    # the input is zero before t_start and after the period, a sum of the band's harmonics within
    assert np.all(d.u[d.t < 0.5 - 1e-9] == 0) and np.all(d.u[d.t > 5.5 + 1e-9] == 0)
    assert [list(np.round(f * 5.0)) for f in d.frequencies] == [[1.0, 2.0, 3.0, 4.0, 5.0]]
    tau = d.t - 0.5
    inside = (tau >= 0) & (tau <= 5.0)
    recon = sum(a * np.cos(2 * np.pi * f * tau + p) for a, f, p in zip(d.amplitudes[0], d.frequencies[0], d.phases[0]))
    np.testing.assert_allclose(d.u[inside, 0], recon[inside], atol=1e-12)
    assert d.designed.worst < d.candidates["multisine"].worst
    assert d.designed.worst == max(d.designed.rel_std.values())
    text = d.table()
    assert "designed %" in text and "3211 %" in text and "multisine %" in text and "open loop" in text


def test_information_is_the_estimators(designed):
    model = stable_model()
    for which in ("designed", "3211"):
        M = designed.candidates[which].information
        np.testing.assert_allclose(M, _information_by_differences(model, designed, which), rtol=1e-5)
    # the estimator's own CR bounds on a maneuver with the noise: the same within its R estimate
    m = designed.maneuver(noise=NOISE, seed=3)
    result = pj.estimate(model, m, schedule="coupled")
    for n in designed.parameters:
        assert result.std[n] == pytest.approx(designed.designed.std[n], rel=0.15), n


def test_monte_carlo_spread_matches_the_predicted_bounds(designed):
    """32 noise seeds, each estimated by pj.estimate (the program test_information_is_the_estimators
    compiled; the benchmark's Monte Carlo runs pj.estimate_batch)."""
    model = stable_model()
    ms = [designed.maneuver(noise=NOISE, seed=100 + k, name=f"m{k}") for k in range(32)]
    results = [pj.estimate(model, m, schedule="coupled") for m in ms]
    assert all(r.status.name == "CONVERGED" for r in results)
    est = np.array([[r.params[n] for n in designed.parameters] for r in results])
    ratio = est.std(axis=0, ddof=1) / np.array([designed.designed.std[n] for n in designed.parameters])
    assert np.all((ratio > 0.6) & (ratio < 1.5)), ratio
    assert 0.8 < ratio.mean() < 1.25, ratio


def test_one_program_per_structure(designed):
    """Other noise, limits, prior values, criterion and seed: nothing is traced again."""
    before = trace_counts()
    assert before["design"] > 0 and before["design_assess"] > 0  # the fixture's design traced them
    model = stable_model().with_parameters({"Ma": -7.0})
    other = inputs.design(model, **{**BASE, "noise": {"alpha": 1e-4, "q": 1e-3}, "amplitude": 0.03,
                                    "excursions": {"alpha": 0.02}, "criterion": "D", "seed": 5})
    after = trace_counts()
    assert (after["design"], after["design_assess"]) == (before["design"], before["design_assess"])
    assert other.criterion == "D" and other.active and np.abs(other.u).max() <= 0.03 * (1 + 1e-12)


def test_criteria_d_and_a_improve_on_the_multisine():
    model = stable_model()
    for criterion in ("D", "A"):
        d = inputs.design(model, **{**BASE, "criterion": criterion, "weights": {"Zde": 4.0}})
        c, ms = d.designed, d.candidates["multisine"]
        if criterion == "D":
            assert np.linalg.slogdet(c.information)[1] > np.linalg.slogdet(ms.information)[1]
        else:
            a = lambda k: sum((4.0 if n == "Zde" else 1.0) * k.rel_std[n] ** 2 for n in d.parameters)  # noqa: E731
            assert a(c) < a(ms)


def test_closed_loop_steps_design_of_the_unstable_airframe_decoupled():
    """The linear unstable fighter flown through alpha/q feedback: the stick is designed (the steps
    family: free levels on the switching grid), the canard the loop moves is the estimation model's
    input, the information the decoupled one's.  One design serves both features (one compile)."""
    model = examples.unstable_linear_model()
    ka, kq = examples.FEEDBACK["k_alpha"], examples.FEEDBACK["k_q"]

    def closed_loop(v, p):
        F = jnp.array([[p["Za"], 1.0, 0.0], [p["Ma"], p["Mq"], 0.0], [0.0, 1.0, 0.0]])
        G = jnp.array([p["Zeta"], p["Meta"], 0.0])
        K = jnp.array([-ka, -kq, 0.0])
        Fc, h = F + jnp.outer(G, K), 0.0125

        def step(x, s):  # RK4, the stick held over the sample
            f = lambda x: Fc @ x + G * s  # noqa: E731
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            x1 = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + f(x + h * k3))
            return x1, x1

        _, X = jax.lax.scan(step, jnp.zeros(3), v[:-1, 0])
        X = jnp.concatenate([jnp.zeros((1, 3)), X])
        return (X @ K + v[:, 0])[:, None], X

    noise = {"alpha": 1e-3, "q": 2e-3, "theta": 1e-3}
    d = inputs.design(model, noise=noise, amplitude=0.02, duration=1.5, dt=0.0125, t_start=0.1, period=1.2,
                      inputs=("stick",), closed_loop=closed_loop, coupling="decoupled", f_max=4.0,
                      family="steps", step=0.15, excursions={"alpha": 0.05}, step_3211=0.15, starts=2,
                      max_steps=15)
    assert "closed loop" in d.how and "decoupled" in d.how
    assert d.input_names == ("stick",) and d.model_inputs == ("eta",)
    # the steps family: 8 levels of 0.15 s (12 samples) from t_start = 0.1 s (sample 8), zero elsewhere
    assert d.family == "steps" and d.step == pytest.approx(0.15) and d.levels.shape == (1, 8)
    k = np.round(d.t / 0.0125).astype(int)
    inside = (k >= 8) & (k < 8 + 8 * 12)
    np.testing.assert_allclose(d.u[inside, 0], d.levels[0][(k[inside] - 8) // 12], atol=1e-15)
    assert np.all(d.u[~inside, 0] == 0)
    c = d.designed
    X = np.asarray(c.X)
    np.testing.assert_allclose(c.U[:, 0], -ka * X[:, 0] - kq * X[:, 1] + c.v[:, 0], atol=1e-12)
    assert np.abs(c.v).max() <= 0.02 * (1 + 1e-12) and np.abs(X[:, 0]).max() <= 0.05 * (1 + 1e-9)
    assert d.designed.worst < d.candidates["multisine"].worst
    m = d.maneuver(noise=noise, seed=1)
    assert set(m.inputs) == {"eta"} and set(m.outputs) == {"alpha", "q", "theta"}


@pytest.mark.parametrize("change, field", [
    ({"noise": {"alpha": 2e-4}}, "noise"),
    ({"inputs": ("dx",)}, "inputs"),
    ({"family": "chirp"}, "family"),
    ({"criterion": "E"}, "criterion"),
    ({"family": "steps", "step": 0.07}, "step"),
    ({"f_max": 30.0}, "f_max"),
    ({"excursions": {"beta": 0.1}}, "excursions"),
    ({"amplitude": -1.0}, "amplitude"),
    ({"period": 9.0}, "period"),
    ({"parameters": ("Za", "nope")}, "parameters"),
])
def test_bad_arguments_name_the_field(change, field):
    with pytest.raises((ValueError, TypeError), match=field):
        inputs.design(stable_model(), **{**BASE, **change})


def test_a_target_at_zero_has_no_relative_bound():
    model = stable_model().with_parameters({"Zde": 0.0})
    with pytest.raises(ValueError, match="targets"):
        inputs.design(model, **BASE)
    assert STABLE_TRUTH["Zde"] != 0.0
