"""The summary table: reference columns, and alignment with long parameter and maneuver names."""

import json
import re

import numpy as np
import pytest

import helpers as H
import ped_jax as pj

LONG = {"Za": "Z_alpha_per_rad_long", "Zde": "Z_delta_e_per_rad", "Ma": "M_alpha_per_s2_long",
        "Mq": "M_q_per_s", "Mde": "M_delta_e_per_s2"}
PARAMETER_COLUMNS = ("start", "estimate", "CR std", "std %", "corrected", "reference", "offset %", "offset/std")
MANEUVER_COLUMNS = PARAMETER_COLUMNS  # per-maneuver parameters: the same columns (issue 27, item 4)


@pytest.fixture(scope="module")
def long_names():
    """Parameter and maneuver names longer than the old 14-character columns, per-maneuver parameters too."""
    model = pj.LinearModel(("alpha", "q"), ("de",), ("alpha", "q"), {LONG[k]: v for k, v in H.STABLE_TRUTH.items()},
                           F=[[LONG["Za"], 1.0], [LONG["Ma"], LONG["Mq"]]], G=[[LONG["Zde"]], [LONG["Mde"]]],
                           name="long names")
    maneuvers = [H.with_noise(H.stable_maneuver(name=n), {"alpha": 2e-4, "q": 5e-4}, seed=s)
                 for s, n in enumerate(["flight 42 run 3 elevator 3211", "m2"])]
    return pj.estimate(model, maneuvers, initial_states=["q"], output_biases=["alpha"], schedule=[("coupled", 20)])


def _block(text, first_label):
    """The header, rule and rows of the table whose header starts with ``first_label``."""
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith(first_label))
    end = next((i for i in range(k, len(lines)) if not lines[i].strip()), len(lines))
    return lines[k], lines[k + 1], [ln for ln in lines[k + 2:end] if not ln.startswith("offset: ")]


def _check_aligned(header, rule, rows, left, right):
    """Left columns start where their label starts; every other cell ends where a label ends."""
    assert set(rule) == {"-"} and len(rule) >= len(header)
    starts = [header.index(label) for label in left]
    ends = {header.index(label, starts[-1]) + len(label) for label in right if label in header}
    for row, names in rows:
        pos = 0
        for start, name in zip(starts, names):
            assert row[start:].startswith(name) and not row[pos:start].strip(), (row, name)
            pos = start + len(name)
        assert row[pos] == " "
        cell_ends = {m.end() + pos for m in re.finditer(r"\S+", row[pos:])}
        assert cell_ends <= ends and len(cell_ends) >= 2, (row, sorted(cell_ends), sorted(ends))


@pytest.mark.parametrize("with_reference", [False, True])
def test_long_names_keep_the_tables_aligned(long_names, with_reference):
    r = long_names
    reference = {LONG["Ma"]: -8.0, LONG["Zde"]: -0.2, "x0_q": 0.0, "bias_alpha[m2 seed 1]": 0.0}
    text = r.summary(reference=reference if with_reference else None)
    header, rule, rows = _block(text, "parameter")
    _check_aligned(header, rule, list(zip(rows, [(n,) for n in r.free])), ["parameter"], PARAMETER_COLUMNS)
    header, rule, rows = _block(text, "maneuver")
    names = [(m, n) for m, vals in r.maneuver_params.items() for n in vals]
    assert len(max(r.maneuvers, key=len)) > 14 and len(rows) == len(names) == 4
    _check_aligned(header, rule, list(zip(rows, names)), ["maneuver", "parameter"], MANEUVER_COLUMNS)
    assert ("reference" in text) == with_reference


def test_per_maneuver_rows_give_start_std_pct_and_corrected_std(long_names):
    """Initial states and output biases are reported like any parameter (issue 27, item 4)."""
    r = long_names
    header, _, rows = _block(r.summary(), "maneuver")
    assert header.split() == ["maneuver", "parameter", "start", "estimate", "CR", "std", "std", "%", "corrected"]
    names = [(m, n) for m, vals in r.maneuver_params.items() for n in vals]
    assert sorted(f"{n}[{m}]" for m, n in names) == sorted(r.maneuver_free)
    for (m, n), row in zip(names, rows):
        cells = row[row.index(n, len(m)) + len(n):].split()
        v, sd = r.maneuver_params[m][n], r.maneuver_std[m][n]
        start = r.maneuver_start[m][n]
        assert cells == [f"{start:.6g}", f"{v:.6g}", f"{sd:.4g}", f"{100 * sd / abs(v):.3g}",
                         f"{r.maneuver_std_corrected[m][n]:.4g}"], (m, n, row)
    # x0_q starts at the first measured q of its maneuver; biases at 0
    first = {m: r.maneuver_start[m]["x0_q"] for m in r.maneuvers}
    assert all(np.isfinite(list(first.values()))) and len(set(first.values())) == 2
    assert all(r.maneuver_start[m]["bias_alpha"] == 0.0 for m in r.maneuvers)


def test_per_maneuver_start_and_history_survive_json(long_names):
    r = long_names
    back = pj.EstimationResult.from_json(r.to_json())
    assert back.maneuver_start == r.maneuver_start and back.summary() == r.summary()
    assert list(back.history.maneuver_params) == list(r.maneuver_free)
    for q in r.maneuver_free:
        np.testing.assert_array_equal(back.history.maneuver_params[q], r.history.maneuver_params[q])
    # a document written before the start values were kept: start n/a, the rest as before
    d = json.loads(r.to_json())
    del d["maneuver_start"], d["history"]["maneuver_params"]
    old = pj.EstimationResult.from_json(json.dumps(d))
    _, _, rows = _block(old.summary(), "maneuver")
    assert all(row.split()[-5] == "n/a" for row in rows) and old.history.maneuver_params == {}


@pytest.fixture(scope="module")
def stable_result():
    man = H.with_noise(H.stable_maneuver(), {"alpha": 2e-4, "q": 5e-4}, seed=1)
    return pj.estimate(H.stable_model(), man, schedule=[("coupled", 20)])


def test_reference_columns_show_the_offsets(stable_result):
    r = stable_result
    truth = {k: v for k, v in H.STABLE_TRUTH.items() if k != "Zde"}
    text = r.summary(reference=truth)
    header, _, rows = _block(text, "parameter")
    assert header.endswith("reference   offset %  offset/std")
    for n, row in zip(r.free, rows):
        cells = row.split()
        assert cells[0] == n
        if n not in truth:
            assert len(cells) == 6  # no reference: the columns stay blank
            continue
        assert cells[6:] == [f"{truth[n]:.6g}", f"{100 * (r.params[n] - truth[n]) / abs(truth[n]):+.3g}",
                             f"{(r.params[n] - truth[n]) / r.std[n]:+.3g}"]
    assert "offset: estimate - reference, in % of |reference| and in classical CR std" in text
    # without a reference the summary is the one of old
    assert r.summary(reference=None) == r.summary() and "reference" not in r.summary()


def test_bad_reference_names_the_argument(stable_result):
    with pytest.raises(ValueError, match=r"^reference: 'Xa' is not a parameter of this result"):
        stable_result.summary(reference={"Xa": 1.0})
    with pytest.raises(TypeError, match=r"^reference\['Ma'\]: expected a real number"):
        stable_result.summary(reference={"Ma": "-8"})
    with pytest.raises(TypeError, match=r"^reference: expected a mapping"):
        stable_result.summary(reference=[("Ma", -8.0)])


def _maneuver_references(text, r):
    """(maneuver, name) -> the reference cell of the per-maneuver table (None: blank)."""
    _, _, rows = _block(text, "maneuver")
    names = [(m, n) for m, vals in r.maneuver_params.items() for n in vals]
    cells = {(m, n): row[row.index(n, len(m)) + len(n):].split() for (m, n), row in zip(names, rows)}
    return {k: (c[5] if len(c) > 5 else None) for k, c in cells.items()}


def test_reference_names_per_maneuver_parameters_as_start_does(long_names):
    """Plain for every maneuver, qualified for one (the qualified name wins, in any order), as start=."""
    r = long_names
    m1, m2 = r.maneuvers
    plain = r.summary(reference={"x0_q": 0.001})
    assert plain == r.summary(reference={f"x0_q[{m1}]": 0.001, f"x0_q[{m2}]": 0.001})
    assert _maneuver_references(plain, r) == {(m1, "x0_q"): "0.001", (m1, "bias_alpha"): None,
                                              (m2, "x0_q"): "0.001", (m2, "bias_alpha"): None}
    for ref in ({f"x0_q[{m2}]": 0.002, "x0_q": 0.001}, {"x0_q": 0.001, f"x0_q[{m2}]": 0.002}):
        refs = _maneuver_references(r.summary(reference=ref), r)
        assert (refs[(m1, "x0_q")], refs[(m2, "x0_q")]) == ("0.001", "0.002"), ref
    # the names start= takes, in one dict: a model parameter, per-maneuver ones plain and qualified
    refs = _maneuver_references(r.summary(reference={"M_q_per_s": -2.5, "bias_alpha": 0.0, f"x0_q[{m2}]": 0.0}), r)
    assert refs == {(m1, "x0_q"): None, (m1, "bias_alpha"): "0", (m2, "x0_q"): "0", (m2, "bias_alpha"): "0"}
    with pytest.raises(ValueError, match=r"^reference: 'x0_alpha' is not a parameter of this result \(parameters: "
                                         r".*, x0_q, bias_alpha; a per-maneuver one plain, or qualified: "):
        r.summary(reference={"x0_alpha": 0.0})


def test_reference_by_the_old_name_of_a_state_bias_says_the_new_one():
    man = H.with_noise(H.stable_maneuver(n=60, name="m1"), {"alpha": 2e-4, "q": 5e-4}, seed=3)
    r = pj.estimate(H.stable_model(), man, state_biases=["q"], schedule=[("coupled", 3)])
    assert "reference" in r.summary(reference={"dot_bias_q": 0.0, "dot_bias_q[m1 seed 3]": 0.0})
    with pytest.raises(ValueError, match=r"^reference: 'bias_q_dot\[m1 seed 3\]' is the old name of the bias of "
                                         r"state 'q'\'s equation; it is now 'dot_bias_q\[m1 seed 3\]'$"):
        r.summary(reference={"bias_q_dot[m1 seed 3]": 0.0})
