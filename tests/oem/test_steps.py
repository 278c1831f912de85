"""What the iterations did (issue 27 item 6): a step that raised the cost or was rejected is in the
history (an integer code per row, recorded inside the compiled program) and in the summary."""

import json

import numpy as np
import pytest

import helpers as H
import ped_jax as pj
from ped_jax import _seam

# From these starts the first Gauss-Newton step raises the ML cost (R relaxed at the new point), and
# Levenberg-Marquardt rejects trial steps before its first accepted one.
ROSE = {"Za": -1.59, "Zde": 0.108, "Ma": -11.92, "Mq": -5.275, "Mde": -14.5}
BOTH = {"Za": -3.0, "Zde": -0.024, "Ma": -7.52, "Mq": -7.3, "Mde": -28.5}  # LM: rejected, then the cost rose


@pytest.fixture(scope="module")
def maneuver():
    return H.with_noise(H.stable_maneuver(n=200), {"alpha": 2e-4, "q": 5e-4}, seed=7)


def test_a_step_that_raised_the_cost_is_in_the_history_and_the_summary(maneuver):
    r = pj.estimate(H.stable_model(), maneuver, start=ROSE, schedule=[("coupled", 30)])
    assert r.converged, r.summary()
    h = r.history
    rose = [k for k in range(1, len(h)) if h.cost[k] > h.cost[k - 1]]
    assert rose == [1]
    assert h.outcome.tolist() == [0, 2] + [1] * (len(h) - 2) and h.rejected.tolist() == [0] * len(h)
    line = f"iteration 1 (coupled): cost rose ({h.cost[0]:.7g} -> {h.cost[1]:.7g}); step accepted"
    assert h.steps() == [line]
    summary = r.summary().splitlines()
    assert summary[summary.index(line) - 1].startswith("schedule: coupled")
    assert [row["outcome"] for row in h.rows()[:3]] == ["start", "cost rose", "cost fell"]
    back = pj.EstimationResult.from_json(r.to_json())
    assert back.history.steps() == [line] and back.summary() == r.summary()
    np.testing.assert_array_equal(back.history.outcome, h.outcome)


def test_rejected_trial_steps_are_counted_on_the_row_of_the_step_accepted_after_them(maneuver):
    """Levenberg-Marquardt: the rows plus the rejected trials are the passes the loop made (counted apart)."""
    for start, expected in ((ROSE, "iteration 1 (coupled): step rejected twice (the cost did not fall as "
                                   "predicted), damping raised; then step accepted"),
                            (BOTH, "iteration 1 (coupled): step rejected twice (the cost did not fall as "
                                   "predicted), damping raised; cost rose (")):
        (r,), stats = _seam.estimate_batch_rounds(H.stable_model(), [maneuver], start=start, method="lm",
                                                  schedule=[("coupled", 30)], passes_per_round=None)
        h = r.history
        assert r.converged and h.rejected[1] == 2 and h.rejected.sum() == 2, h.rejected
        assert stats["member_passes"] == len(h) + h.rejected.sum()
        assert h.steps()[0].startswith(expected) and h.steps()[0] in r.summary()
        single = pj.estimate(H.stable_model(), maneuver, start=start, method="lm", schedule=[("coupled", 30)])
        assert single.history.rows() == h.rows()


def test_the_summary_prints_eight_step_notes_and_counts_the_rest(maneuver):
    start = {"Za": -1.215, "Zde": 0.092, "Ma": -4.88, "Mq": 0.475, "Mde": -0.5}
    r = pj.estimate(H.stable_model(), maneuver, start=start, method="lm", schedule=[("coupled", 30)])
    assert len(r.history) == 11 and r.history.rejected.tolist() == [0, 0, 2] + [0] * 8
    d = json.loads(r.to_json())
    d["history"]["outcome"] = [0] + [2] * 10  # as if every step had raised the cost
    many = pj.EstimationResult.from_json(json.dumps(d))
    notes = many.history.steps()
    assert len(notes) == 10 and notes[1].startswith("iteration 2 (coupled): step rejected twice")
    text = many.summary()
    assert all(line in text for line in notes[:8]) and notes[8] not in text and notes[9] not in text
    assert "... and 2 more (result.history.steps())" in text


def test_an_estimation_whose_steps_all_lowered_the_cost_has_no_notes(maneuver):
    r = pj.estimate(H.stable_model(), maneuver, schedule=[("decoupled", 3), ("coupled", 10)])
    h = r.history
    assert h.outcome[0] == 0 and h.steps() == [] and "step accepted" not in r.summary()
    assert [h.outcome[k] == 0 for k in range(len(h))] == [k == 0 or h.stage[k] != h.stage[k - 1]
                                                          for k in range(len(h))]  # each stage's first row
    d = json.loads(r.to_json())
    del d["history"]["outcome"], d["history"]["rejected"]  # a document written before they were recorded
    old = pj.EstimationResult.from_json(json.dumps(d))
    assert old.history.outcome is None and old.history.steps() == [] and "outcome" not in old.history.rows()[0]


# -- the det R rule (det_R_rtol) ------------------------------------------------------------------
DET_R_MESSAGE = ("converged: det R changed by at most det_R_rtol = 0.0001 (relative) from one iteration to "
                 "the next")


@pytest.fixture(scope="module")
def unstable():
    from ped_jax.examples import unstable_linear_maneuver, unstable_linear_model

    man = unstable_linear_maneuver(noise={"alpha": 2e-4, "q": 5e-4, "theta": 1e-4}, seed=1)
    kw = dict(start={"Za": -1.9, "Zeta": -0.23, "Ma": 41.0, "Mq": -3.0, "Meta": 27.0},
              schedule=[("decoupled", 3), ("q decoupled", 6)])
    return unstable_linear_model(), man, kw


def test_the_det_R_rule_stops_earlier_than_the_default_and_says_so(unstable):
    model, man, kw = unstable
    default = pj.estimate(model, man, **kw)
    toolbox = pj.estimate(model, man, det_R_rtol=1e-4, **kw)
    assert default.converged and toolbox.converged
    assert [s.iterations for s in default.stages] == [3, 3] and [s.iterations for s in toolbox.stages] == [3, 2]
    assert default.message == pj.Status.CONVERGED.message and DET_R_MESSAGE not in default.summary()
    assert toolbox.message == toolbox.stages[1].message == DET_R_MESSAGE and DET_R_MESSAGE in toolbox.summary()
    h, n = toolbox.history, len(toolbox.history)
    change = np.abs(np.diff(h.det_R)) / h.det_R[1:]
    assert change[-1] <= 1e-4 < change[-2]  # the last iteration's change, within a stage (rows 4-6)
    # the same iterations as the default's until the rule stopped them
    np.testing.assert_array_equal(h.cost, default.history.cost[:n])
    np.testing.assert_array_equal(h.det_R, default.history.det_R[:n])


def test_det_R_rtol_is_data_of_the_compiled_program(unstable):
    """A new det_R_rtol (or none) neither traces nor compiles the program again; in a batch neither."""
    model, man, kw = unstable
    pj.estimate(model, man, **kw)
    before = _seam.trace_counts()
    its = {d: pj.estimate(model, man, det_R_rtol=d, **kw).iterations for d in (1e-4, 1e-3, 0.5, None)}
    assert its == {1e-4: 5, 1e-3: 5, 0.5: 4, None: 6}
    assert _seam.trace_counts() == before
    many = [man, man.with_outputs({}, name="again")]
    batch = {d: [r.iterations for r in pj.estimate_batch(model, many, det_R_rtol=d, **kw)] for d in (None, 1e-4)}
    assert batch == {None: [6, 6], 1e-4: [5, 5]}
    after = _seam.trace_counts()
    pj.estimate_batch(model, many, det_R_rtol=1e-3, **kw)
    assert _seam.trace_counts() == after


@pytest.mark.parametrize("value", [0, 1.0, 2e-4j, True, "1e-4", -1e-4])
def test_a_bad_det_R_rtol_names_the_argument(value):
    with pytest.raises(ValueError, match=r"^det_R_rtol: must be a number in \(0, 1\) or None, got "):
        pj.estimate(H.stable_model(), H.stable_maneuver(n=50), det_R_rtol=value)
