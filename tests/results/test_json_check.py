"""A result document that contradicts itself is refused by from_json, naming the field (issue 28).

Each case takes a document written by to_json and changes one thing that to_json can never
write: a parameter's value not a finite number, a negative CR std, a parameter missing or extra
relative to the ``free`` and ``fixed`` lists the document declares, residuals of the wrong shape,
no maneuver at all, a filter gain of the wrong shape.  Documents from to_json read back.
"""

import json
import re

import pytest

import helpers as H
import ped_jax as pj

BIG = "__a number too large for a float__"


@pytest.fixture(scope="module")
def oem_json():
    """The structure and shapes of test_bad_input's document (one compiled program for both)."""
    r = pj.estimate(H.stable_model(), H.stable_maneuver(n=50), schedule=[("coupled", 2)])
    return r.to_json()


@pytest.fixture(scope="module")
def fem_json():
    """A filter error document: the model and shapes of test_fem_results (its compiled program)."""
    man = H.with_noise(H.stable_maneuver(n=200), {"alpha": 5e-4, "q": 2e-3}, seed=4)
    r = pj.estimate_fem(H.stable_model(), man, process_noise=["q"])
    assert r.filter is not None and r.filter.gain[0].shape == (2, 2)
    return r.to_json()


def _set(d, path, value):
    *head, last = path
    for k in head:
        d = d[k]
    d[last] = value


def _delete(d, path):
    *head, last = path
    for k in head:
        d = d[k]
    del d[last]


def _text(d) -> str:
    """The document as JSON; the value BIG written as 1e999 (json.loads reads it as inf)."""
    return json.dumps(d, indent=1).replace(f'"{BIG}"', "1e999")


# (id, document, change, the field the message names, what it says is wrong)
CASES = [
    ("nan parameter", "oem", lambda d: _set(d, ["params", "Ma"], float("nan")),
     "params.Ma", "not a finite number"),
    ("null parameter", "oem", lambda d: _set(d, ["params", "Ma"], None),
     "params.Ma", "null"),
    ("overflowing parameter", "oem", lambda d: _set(d, ["params", "Ma"], BIG),
     "params.Ma", "not a finite number"),
    ("null start", "oem", lambda d: _set(d, ["start", "Mq"], None),
     "start.Mq", "null"),
    ("negative std", "oem", lambda d: _set(d, ["std", "Ma"], -0.01),
     "std.Ma", "negative"),
    ("null std", "oem", lambda d: _set(d, ["std", "Ma"], None),
     "std.Ma", "null"),
    ("std of no free parameter", "oem", lambda d: _set(d, ["std", "Xu"], 0.1),
     "std.Xu", "not a free parameter"),
    ("std neither given nor missing", "oem", lambda d: _delete(d, ["std", "Mq"]),
     "std.Mq", "std_missing does not name 'Mq'"),
    ("missing parameter", "oem", lambda d: _delete(d, ["params", "Ma"]),
     "params.Ma", "missing"),
    ("extra parameter", "oem", lambda d: _set(d, ["params", "Xu"], 1.0),
     "params.Xu", "neither free nor fixed"),
    ("missing start", "oem", lambda d: _delete(d, ["start", "Ma"]),
     "start.Ma", "missing"),
    ("free and fixed", "oem", lambda d: d["fixed"].append("Ma"),
     "fixed[0]", "'Ma' is in free too"),
    ("residuals of the wrong shape", "oem", lambda d: _set(d, ["residuals", 0], [row[:1] for row in d["residuals"][0]]),
     "residuals[0]", "(50, 1)"),
    ("ragged residuals", "oem", lambda d: d["residuals"][0][3].pop(),
     "residuals[0][3]", "shape (1,), but residuals[0][0] has shape (2,)"),
    ("residuals of one maneuver too few", "oem", lambda d: d["residuals"].pop(),
     "residuals", "0 arrays for 1 maneuver"),
    ("model outputs of the wrong shape", "oem", lambda d: d["model_outputs"][0].pop(),
     "model_outputs[0]", "(49, 2)"),
    ("no maneuver", "oem", lambda d: _set(d, ["maneuvers"], []),
     "maneuvers", "empty"),
    ("null per-maneuver value", "oem", lambda d: _set(d, ["maneuver_params", "stable", "x0_q"], None),
     "maneuver_params.stable.x0_q", "null"),
    ("per-maneuver std of no free one", "oem", lambda d: _set(d, ["maneuver_std", "stable", "x0_q"], 0.1),
     "maneuver_std.stable.x0_q", "not in maneuver_free"),
    ("R of the wrong shape", "oem", lambda d: _set(d, ["R"], d["R"][:1]),
     "R", "(1, 2)"),
    ("correlation of the wrong shape", "oem", lambda d: _set(d, ["correlation"], d["correlation"][:3]),
     "correlation", "(3, 5)"),
    ("corrected covariance of the wrong shape", "oem",
     lambda d: _set(d, ["covariance_corrected"], [row[:4] for row in d["covariance_corrected"]]),
     "covariance_corrected", "(5, 4)"),
    ("history params of another length", "oem", lambda d: d["history"]["params"]["Ma"].pop(),
     "history.params.Ma", "entries"),
    ("history step outcome of another length", "oem", lambda d: d["history"]["outcome"].pop(),
     "history.outcome", "entries"),
    ("history step outcome no code", "oem", lambda d: _set(d, ["history", "outcome", 1], 3),
     "history.outcome[1]", "expected 0 (start), 1 (cost fell) or 2 (cost rose)"),
    ("history rejected steps negative", "oem", lambda d: _set(d, ["history", "rejected", 0], -1),
     "history.rejected[0]", "a count of rejected trial steps"),
    ("fem gain of the wrong shape", "fem", lambda d: _set(d, ["filter", "gain", 0], d["filter"]["gain"][0][:1]),
     "filter.gain[0]", "(1, 2)"),
    ("fem gain of no maneuver", "fem", lambda d: _set(d, ["filter", "gain"], []),
     "filter.gain", "0 entries"),
]


@pytest.mark.parametrize("kind,change,field,what", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_a_document_that_contradicts_itself_is_refused_naming_the_field(kind, change, field, what, request,
                                                                      tmp_path):
    good = request.getfixturevalue(f"{kind}_json")
    d = json.loads(good)
    change(d)
    path = tmp_path / "tampered.json"
    path.write_text(_text(d))
    with pytest.raises(ValueError) as err:
        pj.EstimationResult.from_json(path).summary()
    message = str(err.value)
    assert message.startswith(f"from_json: file {str(path)!r}"), message
    assert re.search(rf"(^|\s){re.escape(field)}:? ", message), message
    assert what in message, message


@pytest.mark.parametrize("kind", ["oem", "fem"])
def test_the_documents_to_json_writes_still_read(kind, request):
    good = request.getfixturevalue(f"{kind}_json")
    back = pj.EstimationResult.from_json(good)
    assert back.to_json() == good
    back.summary()


def test_a_number_python_cannot_read_names_the_file(tmp_path):
    path = tmp_path / "huge.json"
    path.write_text('{"format": 1, "params": {"Ma": ' + "9" * 5000 + "}}")
    with pytest.raises(ValueError, match=r"from_json: file '.*huge\.json' is not a ped_jax EstimationResult document"):
        pj.EstimationResult.from_json(path)
