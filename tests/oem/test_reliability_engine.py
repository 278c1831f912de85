"""Reliability of the estimator itself: figures that describe the returned estimates, any data
scale, the real cause of a divergence, bounded resources, faults injected mid-iteration."""

import os

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ped_jax as pj
import helpers as H
from ped_jax._seam import trace_counts

UNSTABLE_START = H.offsets(H.UNSTABLE_TRUTH, {"Za": 60.0, "Zeta": 50.0, "Ma": 70.0, "Mq": 100.0, "Meta": 125.0})


def _stable_noisy(scale=1.0):
    man = H.with_noise(H.stable_maneuver(), {"alpha": 1e-3, "q": 2e-3}, 1)
    return pj.Maneuver(man.time, {"de": man.inputs["de"] * scale}, {k: v * scale for k, v in man.outputs.items()})


def _generic_stable(extra=None):
    """The stable short period as a generic (nonlinear-API) model; ``extra`` adds to the q equation."""
    def f(x, u, p):
        qdot = p["Ma"] * x[0] + p["Mq"] * x[1] + p["Mde"] * u[0]
        return jnp.stack([p["Za"] * x[0] + x[1] + p["Zde"] * u[0], qdot + (extra(x, p) if extra else 0.0)])

    return pj.Model(("alpha", "q"), ("de",), ("alpha", "q"), f, lambda x, u, p: x, dict(H.STABLE_TRUTH))


# -- 3. after a fallback every figure describes the returned estimates -------------------------
def test_cost_after_a_fallback_is_the_kept_stage_s():
    model, man = H.unstable_model(), H.unstable_maneuver()
    r = pj.estimate(model, man, start=UNSTABLE_START, schedule=[("decoupled", 1), ("coupled", 5)])
    assert r.fallback and r.stages[1].status == "diverged" and r.final_stage == 0
    kept = r.history.cost[r.history.stage == 0]
    trial = r.history.cost[r.history.stage == 1]
    assert trial.size >= 1  # the diverged trial stays visible in the history
    assert r.cost == kept[-1] and r.cost != trial[-1]
    assert f"cost: {r.cost:.6g}" in r.summary()


# -- 4. any data scale float64 can weigh gives the same estimates ------------------------------
def test_estimates_do_not_depend_on_the_data_scale():
    model = H.stable_model()
    start = H.offsets(H.STABLE_TRUTH, {k: 20.0 for k in H.STABLE_TRUTH})
    runs = {s: pj.estimate(model, _stable_noisy(s), start=start, schedule=[("coupled", 30)])
            for s in (1.0, 1e-100, 1e100)}
    ref = runs[1.0]
    N = ref.residuals[0].shape[0]
    for s, r in runs.items():
        assert r.status is pj.Status.CONVERGED and len(r.history) > 0
        assert np.isfinite(r.cost)
        # ln det R moves by 2 ln(scale) per output; the rest of the cost is scale-free.
        assert r.cost == pytest.approx(ref.cost + N * 2 * np.log(s), rel=1e-9)
        for k in H.STABLE_TRUTH:  # to the convergence tolerance (rtol 1e-6)
            assert r.params[k] == pytest.approx(ref.params[k], rel=1e-6)
            assert r.rel_std_pct[k] == pytest.approx(ref.rel_std_pct[k], rel=1e-5)


@pytest.mark.parametrize("scale", [1e-150, 1e150])
def test_data_outside_float64_s_reach_are_refused_with_the_channel(scale):
    with pytest.raises(ValueError, match=r"channel 'alpha' has an rms of .* rescale it"):
        pj.estimate(H.stable_model(), _stable_noisy(scale))


# -- 6. the real cause of a divergence -----------------------------------------------------------
def test_a_nan_from_the_q_equation_names_q():
    model = _generic_stable(lambda x, p: jnp.sqrt(x[1] - 0.01))  # NaN wherever q < 0.01
    man = H.stable_maneuver()
    sim = pj.simulate(model, man)
    assert sim.diverged and sim.divergence["state"] == "q"
    assert "its equation returned NaN or inf" in sim.message
    r = pj.estimate(model, man, schedule=[("coupled", 5)])
    assert r.status is pj.Status.DIVERGED and "state 'q' (its equation returned NaN or inf)" in r.message


def test_a_runaway_says_so():
    model, man = H.unstable_model(), H.unstable_maneuver()
    r = pj.estimate(model, man, start=UNSTABLE_START, schedule=[("coupled", 5)])
    assert r.status is pj.Status.DIVERGED and "ran away from its measurement" in r.message


def test_a_dead_channel_is_named():
    man = H.stable_maneuver()
    dead = man.with_outputs({"q": np.full(man.n_samples, 0.02)})
    with pytest.raises(ValueError, match=r"channel 'q' is constant .* dead sensor"):
        pj.estimate(H.stable_model(), dead)


# -- start values and names ----------------------------------------------------------------------
def test_numpy_and_jax_scalars_are_start_values():
    model, man = H.stable_model(), H.stable_maneuver()
    start = {"Za": np.float64(-1.2), "Ma": np.array(-7.0), "Mq": jnp.asarray(-2.0)}
    r = pj.estimate(model, man, start=start, schedule=[("coupled", 20)])
    assert r.converged and r.start["Ma"] == -7.0
    with pytest.raises(ValueError, match=r"start\['Za'\]: expected a finite number"):
        pj.estimate(model, man, start={"Za": np.array([1.0, 2.0])})


def test_a_bad_per_maneuver_start_is_named_not_placeholder():
    model, man = H.stable_model(), H.stable_maneuver(name="m1")
    with pytest.raises(ValueError) as err:
        pj.estimate(model, man, initial_states={"q": float("nan")})
    assert str(err.value).startswith("initial_states['q']") and "#" not in str(err.value)


# -- 8, 9. resources ---------------------------------------------------------------------------------
def test_history_is_bounded():
    with pytest.raises(ValueError, match=r"schedule: 4000000 iterations in all; at most"):
        pj.estimate(H.stable_model(), H.stable_maneuver(), schedule=[("coupled", 4 * 10**6)])


def _rss_mib() -> float:
    with open(f"/proc/{os.getpid()}/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="needs /proc")
def test_rebuilt_models_share_programs_and_memory_stays_flat():
    man = H.unstable_maneuver()
    for _ in range(5):  # warm-up: compile, caches
        pj.estimate(pj.examples.unstable_linear_model(), man, start=UNSTABLE_START)
    n, before = trace_counts()["solve"], _rss_mib()
    for _ in range(30):
        r = pj.estimate(pj.examples.unstable_linear_model(), man, start=UNSTABLE_START)
    assert r.converged and trace_counts()["solve"] == n
    assert _rss_mib() - before < 40.0  # was ~19 MiB per call before programs were shared


# -- fault injection -------------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["gauss-newton", "levenberg-marquardt"])
def test_nan_for_some_parameter_values_only(method):
    """The q equation is NaN while Mq is between -2.3 and -2.1: a region the iterations cross."""
    model = _generic_stable(lambda x, p: jnp.where((p["Mq"] > -2.3) & (p["Mq"] < -2.1), jnp.nan, 0.0))
    man = _stable_noisy()
    r = pj.estimate(model, man, start={"Mq": -1.5}, schedule=[("coupled", 20)], method=method)
    assert r.status in (pj.Status.CONVERGED, pj.Status.DIVERGED, pj.Status.SINGULAR, pj.Status.MAX_ITERATIONS)
    assert np.all(np.isfinite(r.history.cost))
    if r.status is pj.Status.CONVERGED:
        assert all(np.isfinite(v) for v in r.params.values()) and all(np.isfinite(v) for v in r.std.values())
    else:
        assert "diverged" in r.message or r.status is not pj.Status.DIVERGED


# -- estimate's keyword arguments, fuzzed --------------------------------------------------------------
FIELDS = ("start", "fixed", "schedule", "method", "covariance", "integrator", "max_iterations", "rtol",
          "divergence_factor", "initial_states", "output_biases", "state_biases", "jacobian", "coupling")
SCHEDULES = st.sampled_from([None, "coupled", "decoupled", [("decoupled", 2), ("coupled", 5)],
                             [("q decoupled", 3)], [], [("coupled", 0)], [("sideways", 3)], [("coupled",)],
                             [(["alpha"], 2)], 7])
KWARGS = st.fixed_dictionaries({}, optional={
    "start": st.sampled_from([{"Ma": -7.0}, {"Ma": float("nan")}, {"nope": 1.0}, {"Ma": "x"}, [1.0]]),
    "fixed": st.sampled_from([("Zde",), "Zde", ("nope",), tuple(H.STABLE_TRUTH)]),
    "schedule": SCHEDULES,
    "method": st.sampled_from(["gauss-newton", "levenberg-marquardt", "newton"]),
    "covariance": st.sampled_from(["diagonal", "full", "round"]),
    "max_iterations": st.sampled_from([5, 0, -1, 2.5, True]),
    "rtol": st.sampled_from([1e-6, 0.0, 2.0, "tight"]),
    "divergence_factor": st.sampled_from([10.0, 0.0, -1.0]),
    "initial_states": st.sampled_from([None, ["q"], ["nope"], {"q": 0.0}]),
    "output_biases": st.sampled_from([None, ["alpha"], ["nope"]]),
    "jacobian": st.sampled_from(["dense", "sparse"]),
})


@pytest.fixture(scope="module")
def short():
    return H.stable_model(), H.with_noise(H.stable_maneuver(n=120), {"alpha": 1e-3, "q": 2e-3}, 2)


@settings(max_examples=40, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(KWARGS)
def test_estimate_keywords_fuzzed(short, kw):
    model, man = short
    try:
        r = pj.estimate(model, man, **kw)
    except (ValueError, TypeError) as err:
        assert str(err).startswith(FIELDS) or "schedule[" in str(err), f"{type(err).__name__}: {err}"
        return
    if r.status is pj.Status.CONVERGED:
        assert all(np.isfinite(v) for v in r.params.values())
        assert all(np.isfinite(v) for v in r.std.values())
        assert np.isfinite(r.cost)
