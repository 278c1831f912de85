"""No silent side effects, no misleading numbers: the caller's data, name clashes, n/a, determinism."""

import json
import re

import numpy as np
import pytest

import ped_jax as pj
import helpers as H
from ped_jax.examples import unstable_linear_maneuver, unstable_linear_model

UNSTABLE_START = {"Za": -1.9, "Zeta": -0.23, "Ma": 41.0, "Mq": -3.0, "Meta": 27.0}


# -- the caller's data ---------------------------------------------------------------------
def test_maneuver_copies_the_callers_arrays():
    t, u, y = np.arange(20) * 0.1, np.zeros(20), np.ones(20)
    m = pj.Maneuver(t, {"u": u}, {"y": y})
    y += 1.0  # was: ValueError, the caller's array had been made read-only
    u[3], t[0] = 5.0, -1.0
    assert m["y"][0] == 1.0 and m["u"][3] == 0.0 and m.time[0] == 0.0
    assert not np.shares_memory(m["y"], y)
    with pytest.raises(ValueError, match="read-only"):
        m["y"][0] = 2.0  # its own copy stays read-only


def test_from_arrays_keeps_no_view_of_the_callers_array():
    data = np.stack([np.arange(10) * 0.1, np.zeros(10), np.ones(10)], axis=1)
    m = pj.from_arrays("t", data, ["t", "u", "y"], inputs=["u"], outputs=["y"])
    data[3, 2] = 999.0
    assert m["y"][3] == 1.0


# -- per-maneuver parameters that clash with model parameters ---------------------------------
@pytest.mark.parametrize("kw,name", [
    ({"initial_states": ["q"]}, "x0_q"),
    ({"output_biases": ["alpha"]}, "bias_alpha"),
    ({"state_biases": ["q"]}, "dot_bias_q"),
])
def test_model_parameter_named_like_a_per_maneuver_one_is_refused(kw, name):
    field, target = next(iter(kw.items()))
    model = pj.LinearModel(("alpha", "q"), ("de",), ("alpha", "q"), {**H.STABLE_TRUTH, name: 0.0},
                           F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zde"], ["Mde"]])
    with pytest.raises(ValueError, match=rf"{field}: '{target[0]}' creates the per-maneuver parameter "
                                         rf"'{name}', but model .* has a parameter '{name}'"):
        pj.estimate(model, H.stable_maneuver(n=50), fixed=[name], **kw)


# -- results without CR bounds --------------------------------------------------------------------
@pytest.fixture(scope="module")
def diverged():
    maneuver = unstable_linear_maneuver(noise={"alpha": 2e-4, "q": 5e-4, "theta": 1e-4}, seed=1)
    r = pj.estimate(unstable_linear_model(), maneuver, start=UNSTABLE_START, schedule=[("coupled", 3)],
                    initial_states=["q"])
    assert r.status is pj.Status.DIVERGED
    return r


def _no_nan_constants(text):
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"JSON holds {c}"))


def test_diverged_summary_says_not_available_instead_of_nan(diverged):
    text = diverged.summary()
    assert not re.search(r"\bnan\b", text, re.IGNORECASE), text
    rows = [ln for ln in text.splitlines() if ln.split()[:1] and ln.split()[0] in diverged.free]
    assert len(rows) == 5 and all(ln.split()[-2:] == ["n/a", "n/a"] for ln in rows)
    assert "CR std not available for every parameter (diverged" in text
    assert "correlations: not available" in text
    assert re.search(r"x0_q\s+\S+\s+\S+\s+n/a", text)  # start, estimate, then no CR std


def test_diverged_json_names_what_is_missing_and_round_trips(diverged, tmp_path):
    d = _no_nan_constants(diverged.to_json())
    names = list(diverged.free) + ["x0_q[3211]"]
    assert d["std"] == {} and d["rel_std_pct"] == {} and d["maneuver_std"] == {"3211": {}}
    assert list(d["std_missing"]) == names and all(v.startswith("diverged") for v in d["std_missing"].values())
    assert d["correlation"] is None and d["information"] is None
    back = pj.EstimationResult.from_json(diverged.to_json(tmp_path / "r.json"))
    assert back.to_json() == diverged.to_json() and back.summary() == diverged.summary()
    assert all(np.isnan(back.std[n]) for n in diverged.free) and np.isnan(back.maneuver_std["3211"]["x0_q"])
    np.testing.assert_array_equal(back.correlation, diverged.correlation)


def test_singular_parameter_is_not_available_the_others_are(tmp_path):
    model = pj.LinearModel(("alpha", "q"), ("de",), ("alpha", "q"), {**H.STABLE_TRUTH, "k": 1.0},
                           F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zde"], ["Mde"]])  # k enters nothing
    man = H.with_noise(H.stable_maneuver(n=200), {"alpha": 2e-4, "q": 5e-4}, seed=4)
    r = pj.estimate(model, man, schedule=[("coupled", 4)])
    assert r.status is pj.Status.SINGULAR and np.isnan(r.std["k"]) and np.isfinite(r.std["Ma"])
    text = r.summary()
    assert not re.search(r"\bnan\b", text, re.IGNORECASE), text
    assert "CR std not available for k (singular" in text
    # the others' bounds (classical and corrected) are conditional on k, and the result says so
    assert list(r.cr_removed) == ["k"] and "conditional on these held at their values" in r.message
    assert "the other CR std are conditional on k held at the values above" in text
    assert np.isnan(r.std_corrected["k"]) and all(np.isfinite(r.std_corrected[n]) for n in r.free if n != "k")
    d = _no_nan_constants(r.to_json())
    assert list(d["std_missing"]) == ["k"] and "k" not in d["std"] and "Ma" in d["std"]
    k = r.free.index("k")
    assert d["correlation"][k][0] is None and d["correlation"][k][k] == 1.0
    back = pj.EstimationResult.from_json(r.to_json())
    assert back.to_json() == r.to_json() and back.summary() == text


# -- determinism -----------------------------------------------------------------------------------
def test_the_same_estimate_twice_is_bit_identical():
    man = H.with_noise(H.stable_maneuver(n=200), {"alpha": 2e-4, "q": 5e-4}, seed=7)
    start = H.offsets(H.STABLE_TRUTH, {"Za": 30.0, "Zde": -20.0, "Ma": 25.0, "Mq": -30.0, "Mde": 20.0})
    a, b = (pj.estimate(H.stable_model(), man, start=start) for _ in range(2))
    assert a.to_json() == b.to_json()  # repr of every float: bit for bit
    np.testing.assert_array_equal(a.residuals[0], b.residuals[0])


def test_an_output_bias_and_a_state_bias_never_share_a_name():
    """Output q_dot's bias and state q's were both 'bias_q_dot' (refused); now bias_q_dot and dot_bias_q."""
    model = pj.LinearModel(("alpha", "q"), ("de",), ("alpha", "q_dot"), dict(H.STABLE_TRUTH),
                           F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zde"], ["Mde"]], H=[[1.0, 0.0], [0.0, 1.0]])
    man = H.stable_maneuver(n=50)
    man = pj.Maneuver(man.time, man.inputs, {**man.outputs, "q_dot": man["q"]})
    r = pj.estimate(model, man, output_biases=["q_dot"], state_biases=["q"], schedule=[("coupled", 2)],
                    start={"bias_q_dot": 1e-3, "dot_bias_q": -1e-3})
    assert set(r.maneuver_start[r.maneuvers[0]]) == {"bias_q_dot", "dot_bias_q"}
    assert r.maneuver_start[r.maneuvers[0]] == {"bias_q_dot": 1e-3, "dot_bias_q": -1e-3}
    assert set(r.maneuver_free) == {f"bias_q_dot[{r.maneuvers[0]}]", f"dot_bias_q[{r.maneuvers[0]}]"}


def test_a_state_bias_given_by_its_old_name_is_refused_with_the_new_one():
    man = H.stable_maneuver(n=50)
    with pytest.raises(ValueError, match=r"^start: 'bias_q_dot' is the old name of the bias of state 'q'\'s "
                                         r"equation; it is now 'dot_bias_q'$"):
        pj.estimate(H.stable_model(), man, state_biases=["q"], start={"bias_q_dot": 0.0})
    with pytest.raises(ValueError, match=r"^fixed: 'bias_q_dot\[m1\]' is the old name .* now 'dot_bias_q\[m1\]' "
                                         r"\(with state_biases=\['q'\]\)$"):
        pj.estimate(H.stable_model(), man.with_outputs({}, name="m1"), fixed=["bias_q_dot[m1]"])


def test_importing_ped_jax_limits_openblas_to_one_thread_unless_the_user_chose():
    """Batched LAPACK on XLA's pool with a multithreaded OpenBLAS can corrupt the heap (jax-ml/jax#39292)."""
    import os
    import subprocess
    import sys

    code = "import ped_jax, os; print(os.environ['OPENBLAS_NUM_THREADS'])"
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"} | {"PED_JAX_CACHE_DIR": "off"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"
    out = subprocess.run([sys.executable, "-c", code], env=env | {"OPENBLAS_NUM_THREADS": "3"},
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "3"
