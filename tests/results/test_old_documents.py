"""Result documents written by earlier versions: a state's bias was ``bias_<state>_dot``, now ``dot_bias_<state>``."""

import json
from pathlib import Path

import numpy as np
import pytest

import helpers as H
import ped_jax as pj

# written by ped_jax at d9789b5 (before the rename) from the estimate of _estimate below
OLD = Path(__file__).parent / "data" / "result_old_bias_names.json"


def _estimate():
    ms = [H.with_noise(H.stable_maneuver(n=40, name=n), {"alpha": 2e-4, "q": 5e-4}, seed=s)
          for s, n in enumerate(["m1", "m2"])]
    return pj.estimate(H.stable_model(), ms, initial_states=["q"], output_biases=["alpha"], state_biases=["q"],
                       schedule=[("coupled", 10)])


@pytest.fixture(scope="module")
def old_and_new():
    return pj.EstimationResult.from_json(OLD), _estimate()


def test_an_old_document_reads_with_the_new_names(old_and_new):
    old, new = old_and_new
    assert "bias_q_dot" in OLD.read_text() and "dot_bias_q" not in OLD.read_text()
    assert old.maneuver_free == new.maneuver_free == (
        "x0_q[m1 seed 0]", "bias_alpha[m1 seed 0]", "dot_bias_q[m1 seed 0]",
        "x0_q[m2 seed 1]", "bias_alpha[m2 seed 1]", "dot_bias_q[m2 seed 1]")
    for field in ("maneuver_params", "maneuver_start", "maneuver_std", "maneuver_std_corrected"):
        a, b = getattr(old, field), getattr(new, field)
        assert {m: list(v) for m, v in a.items()} == {m: list(v) for m, v in b.items()}, field
    assert list(old.history.maneuver_params) == list(new.maneuver_free)
    assert "dot_bias_q" in old.summary() and "bias_q_dot" not in old.summary()
    again = json.loads(old.to_json())  # written back with the new names
    assert "bias_q_dot" not in json.dumps(again) and again["maneuver_free"] == list(new.maneuver_free)


def test_todays_estimate_equals_the_old_document(old_and_new):
    """The rename changes names only: the estimate of today equals the one written at d9789b5."""
    old, new = old_and_new
    assert new.params == pytest.approx(old.params, rel=1e-12, abs=1e-15)
    for m in new.maneuvers:
        for n, v in new.maneuver_params[m].items():
            assert v == pytest.approx(old.maneuver_params[m][n], rel=1e-12, abs=1e-15), (m, n)
            assert new.maneuver_std[m][n] == pytest.approx(old.maneuver_std[m][n], rel=1e-12), (m, n)
    assert new.std == pytest.approx(old.std, rel=1e-12)
    np.testing.assert_allclose(new.correlation, old.correlation, rtol=1e-12, atol=1e-12)


def test_an_output_named_like_an_old_state_bias_keeps_its_name(old_and_new):
    """bias_<rest> with <rest> an output is that output's bias, then as now; new documents read unchanged."""
    _, new = old_and_new
    d = json.loads(new.to_json())
    assert pj.EstimationResult.from_json(json.dumps(d)).to_json() == new.to_json()
    text = json.dumps(d).replace("dot_bias_q", "bias_q_dot")
    d = json.loads(text)
    d["outputs"] = ["alpha", "q_dot"]  # an output q_dot: its bias was, and is, bias_q_dot
    d["residual_diagnostics"] = None
    kept = pj.EstimationResult.from_json(json.dumps(d))
    assert "bias_q_dot[m1 seed 0]" in kept.maneuver_free and "dot_bias_q" not in kept.to_json()
