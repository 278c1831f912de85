"""Bad input gives a ValueError / TypeError that names the field."""

import json
import re

import jax.numpy as jnp
import numpy as np
import pytest

import ped_jax as pj
import helpers as H

T = np.arange(50) * 0.02


def _man(**kw):
    base = dict(time=T, inputs={"de": np.zeros(50)}, outputs={"alpha": np.zeros(50), "q": np.zeros(50)})
    base.update(kw)
    return pj.Maneuver(**base)


def test_mismatched_lengths():
    with pytest.raises(ValueError, match=r"outputs\['q'\]: has 49 samples but time has 50"):
        _man(outputs={"alpha": np.zeros(50), "q": np.zeros(49)})


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_data(bad):
    q = np.zeros(50)
    q[17] = bad
    with pytest.raises(ValueError, match=r"outputs\['q'\]: non-finite value .* at sample 17"):
        _man(outputs={"alpha": np.zeros(50), "q": q})
    t = T.copy()
    t[3] = bad
    with pytest.raises(ValueError, match=r"time: non-finite"):
        _man(time=t)


def test_time_must_be_uniform_and_increasing():
    t = T.copy()
    t[10] = t[9]
    with pytest.raises(ValueError, match=r"time: not strictly increasing at sample 10"):
        _man(time=t)
    t = T.copy()
    t[10] += 0.005
    with pytest.raises(ValueError, match=r"time: non-uniform sampling at sample 10"):
        _man(time=t)


def test_unknown_names():
    model, man = H.stable_model(), H.stable_maneuver()
    with pytest.raises(ValueError, match=r"start: 'Zq' is not a parameter"):
        pj.estimate(model, man, start={"Zq": 1.0})
    with pytest.raises(ValueError, match=r"fixed: 'Zq' is not a parameter"):
        pj.estimate(model, man, fixed=["Zq"])
    with pytest.raises(ValueError, match=r"unknown state 'w'"):
        pj.estimate(model, man, schedule=[([["alpha", "w"]], 3)])
    with pytest.raises(TypeError, match=r"each group must be a list of state names"):
        pj.estimate(model, man, schedule=[(["alpha", "q"], 3)])
    with pytest.raises(ValueError, match=r"missing outputs channels \['q'\]"):
        pj.estimate(model, pj.Maneuver(man.time, man.inputs, {"alpha": man.outputs["alpha"]}))
    with pytest.raises(ValueError, match=r"missing inputs channels \['de'\]"):
        pj.estimate(model, pj.Maneuver(man.time, {"dx": man.inputs["de"]}, man.outputs))
    with pytest.raises(ValueError, match=r"params: 'Zq' is not a parameter"):
        pj.simulate(model, man, params={"Zq": 1.0})
    with pytest.raises(ValueError, match=r"measured_states: unknown state 'w'"):
        pj.Model(("a",), (), ("a",), lambda x, u, p: x, lambda x, u, p: x, {"k": 1.0}, measured_states={"w": "a"})
    with pytest.raises(KeyError, match="no channel 'zz'"):
        man["zz"]


def test_wrong_shapes_from_model_functions():
    with pytest.raises(ValueError, match=r"state_fn: returns shape \(3,\), expected \(2,\)"):
        pj.Model(("a", "b"), ("u",), ("a",), lambda x, u, p: jnp.zeros(3), lambda x, u, p: x[:1], {"k": 1.0})
    with pytest.raises(ValueError, match=r"output_fn: returns shape \(2,\), expected \(1,\)"):
        pj.Model(("a", "b"), ("u",), ("a",), lambda x, u, p: x, lambda x, u, p: x, {"k": 1.0})
    with pytest.raises(ValueError, match=r"state_fn: uses parameter 'nope'"):
        pj.Model(("a",), (), ("a",), lambda x, u, p: x * p["nope"], lambda x, u, p: x, {"k": 1.0})
    with pytest.raises(ValueError, match=r"F: expected a 2x2 matrix"):
        pj.LinearModel(("a", "b"), ("u",), ("a",), {"k": 1.0}, F=[["k"]])
    with pytest.raises(ValueError, match=r"F: entry 'kk' is not a parameter"):
        pj.LinearModel(("a",), ("u",), ("a",), {"k": 1.0}, F=[["kk"]])


def _fn_of(shape):
    return lambda x, u, p: jnp.zeros(shape)


def test_wrong_shapes_are_found_in_every_rebuild(monkeypatch):
    """A rebuilt model skips the shape traces of a structure checked before, never a failed one."""
    import jax

    traces = []
    real = jax.eval_shape
    monkeypatch.setattr(jax, "eval_shape", lambda *a, **k: traces.append(1) or real(*a, **k))
    for n in range(2):
        with pytest.raises(ValueError, match=r"state_fn: returns shape \(3,\), expected \(2,\)"):
            pj.Model(("a", "b"), ("u",), ("a",), _fn_of(3), lambda x, u, p: x[:1], {"k": 1.0})
        assert len(traces) == n + 1
    good = lambda: pj.Model(("a", "b"), ("u",), ("a",), _fn_of(2), lambda x, u, p: x[:1], {"k": 1.0})  # noqa: E731
    good(), good()
    assert len(traces) == 4  # two traces for the first good model, none for its rebuild
    with pytest.raises(ValueError, match=r"state_fn: returns shape \(3,\)"):  # the user's key vouches for nothing
        pj.Model(("a", "b"), ("u",), ("a",), _fn_of(3), lambda x, u, p: x[:1], {"k": 1.0}, key="same")
    with pytest.raises(ValueError, match=r"output_fn: returns shape \(2,\), expected \(1,\)"):  # same names, other code
        pj.Model(("a", "b"), ("u",), ("a",), _fn_of(2), lambda x, u, p: x, {"k": 1.0})


def test_invalid_ko_and_schedule():
    model, man = H.stable_model(), H.stable_maneuver()
    with pytest.raises(ValueError, match=r"rule \(2c\)"):
        pj.Coupling.from_matrix(model.states, [[0, 0], [0, 1]])
    with pytest.raises(ValueError, match=r"schedule\[0\]: iterations must be an integer >= 1"):
        pj.estimate(model, man, schedule=[("coupled", 0)])
    with pytest.raises(ValueError, match=r"coupling: 'sideways' is not"):
        pj.estimate(model, man, schedule=[("sideways", 3)])
    other = pj.Coupling.coupled(("x", "y"))
    with pytest.raises(ValueError, match=r"coupling: built for states"):
        pj.estimate(model, man, schedule=[(other, 3)])
    with pytest.raises(ValueError, match=r"method: 'newton' is not one of"):
        pj.estimate(model, man, method="newton")
    with pytest.raises(ValueError, match=r"integrator: 'rk45' is not one of"):
        pj.estimate(model, man, integrator="rk45")
    with pytest.raises(ValueError, match=r"covariance: 'banded' is not one of"):
        pj.estimate(model, man, covariance="banded")


def test_decoupling_an_unmeasured_state():
    model, man = H.stable_model(), H.stable_maneuver()
    only_alpha = pj.Maneuver(man.time, man.inputs, {"alpha": man.outputs["alpha"], "q_meas": man.outputs["q"]},
                             initial_state={"q": 0.0})
    m2 = pj.LinearModel(("alpha", "q"), ("de",), ("alpha",), dict(H.STABLE_TRUTH),
                        F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zde"], ["Mde"]])
    with pytest.raises(ValueError, match=r"state 'q' is not measured in maneuver .*decoupled only if it is measured"):
        pj.estimate(m2, only_alpha, schedule=[("decoupled", 3)])
    # mapped explicitly, it works
    m3 = pj.LinearModel(("alpha", "q"), ("de",), ("alpha",), dict(H.STABLE_TRUTH),
                        F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zde"], ["Mde"]], measured_states={"q": "q_meas"})
    r = pj.estimate(m3, only_alpha, schedule=[("decoupled", 3)])
    assert r.stages[0].coupling == "decoupled"
    # the default schedule stays coupled when a state is not measured
    r = pj.estimate(m2, only_alpha, max_iterations=3)
    assert [s.coupling for s in r.stages] == ["coupled"]


def test_type_errors():
    model, man = H.stable_model(), H.stable_maneuver()
    with pytest.raises(TypeError, match="model: expected a ped_jax.Model"):
        pj.estimate("model", man)
    with pytest.raises(TypeError, match="maneuvers: expected a Maneuver"):
        pj.estimate(model, {"alpha": 1})
    with pytest.raises(TypeError, match=r"inputs: expected a mapping"):
        pj.Maneuver(T, [1, 2], {})
    with pytest.raises(ValueError, match=r"start\['Za'\]: expected a finite number"):
        pj.estimate(model, man, start={"Za": float("nan")})
    with pytest.raises(ValueError, match=r"parameter value 2.0 is not inside its bounds"):
        pj.Parameter(2.0, bounds=(0, 1))
    with pytest.raises(ValueError, match=r"parameters\['k'\]: parameter value 2.0 is not inside its bounds"):
        pj.Model(("a",), (), ("a",), lambda x, u, p: x, lambda x, u, p: x, {"k": (2.0, (0, 1))})


def test_maneuver_fields_named():
    with pytest.raises(TypeError, match=r"initial_state\['q'\]: expected a real number, got 'a'"):
        _man(initial_state={"q": "a"})
    with pytest.raises(TypeError, match=r"initial_state: expected a mapping"):
        _man(initial_state=[("q", 1.0, 2.0)])
    with pytest.raises(TypeError, match=r"units: expected a mapping"):
        _man(units="rad")
    with pytest.raises(TypeError, match=r"units\['q'\]: a unit must be a string, got 1"):
        _man(units={"q": 1})
    with pytest.raises(TypeError, match=r"outputs\['q'\]: complex values are not allowed"):
        _man(outputs={"alpha": np.zeros(50), "q": np.zeros(50) + 1e-3j})
    with pytest.raises(TypeError, match=r"inputs\['de'\]: expected numbers, got <U1 values"):
        _man(inputs={"de": ["a"] * 50})
    with pytest.raises(TypeError, match=r"arrays 'maneuver': data: complex values"):
        pj.from_arrays(T, np.zeros((50, 1), complex), ["q"], inputs=[], outputs=["q"])


def test_parameter_fields_named():
    with pytest.raises(ValueError, match=r"parameter bounds: expected \(lower, upper\), got \(0,\)"):
        pj.Parameter(1.0, bounds=(0,))
    with pytest.raises(TypeError, match=r"parameter bounds: the upper bound: expected a real number, got .10."):
        pj.Parameter(1.0, bounds=(0, "10"))
    with pytest.raises(TypeError, match=r"parameter free: expected True or False, got 'no'"):
        pj.Parameter(1.0, free="no")
    with pytest.raises(TypeError, match=r"parameters\['k'\]: parameter value: expected a real number, got 'a'"):
        pj.Model(("a",), (), ("a",), lambda x, u, p: x, lambda x, u, p: x, {"k": "a"})
    assert pj.Parameter(jnp.float64(2.0), bounds=(0, np.inf)).value == 2.0  # a JAX scalar becomes a float


def test_model_function_errors_say_which_function_and_why():
    def branchy(x, u, p):
        if x[0] > 0:  # a Python if on a traced value
            return x
        return -x

    cases = [
        (lambda x, u, p: [x[0], x[1], x[2]], TypeError, r"state_fn: must return a JAX array of shape \(3,\) "
                                                        r"for the 3 states, got list"),
        (lambda x, u, p: None, TypeError, r"state_fn: must return a JAX array of shape \(3,\) .* got None"),
        (branchy, TypeError, r"state_fn: must be traceable by JAX: .*Python if"),
        (lambda x, u, p: np.sin(x), TypeError, r"state_fn: must be pure JAX: .*use jax.numpy"),
        (lambda x, u, p: x @ jnp.ones((4, 4)), ValueError, r"state_fn: failed when called as state_fn\(x, u, p\) "
                                                          r"with x of shape \(3,\)"),
    ]
    for fn, kind, message in cases:
        with pytest.raises(kind, match=message):
            pj.Model(("a", "b", "c"), (), ("a",), fn, lambda x, u, p: x[:1], {"k": 1.0})
    with pytest.raises(ValueError, match=r"F: the callable returns shape \(2, 2\) \(4 entries\), expected a 3x3"):
        pj.LinearModel(("a", "b", "c"), ("u",), ("a",), {"k": 1.0}, F=lambda p: jnp.eye(2))
    with pytest.raises(ValueError, match=r"G: the callable must return a real 3x1 array, got NoneType"):
        pj.LinearModel(("a", "b", "c"), ("u",), ("a",), {"k": 1.0}, F=lambda p: jnp.eye(3), G=lambda p: None)
    with pytest.raises(TypeError, match=r"F\[0\]\[1\]: expected a real number, got None"):
        pj.LinearModel(("a", "b"), ("u",), ("a",), {"k": 1.0}, F=[["k", None], [0, 1]])
    with pytest.raises(ValueError, match=r"F: entry '--k' is not a parameter name"):
        pj.LinearModel(("a", "b"), ("u",), ("a",), {"k": 1.0}, F=[["k", "--k"], [0, 1]])


@pytest.fixture(scope="module")
def good_json():
    """A real document from to_json (both from_json tests read it)."""
    man = H.stable_maneuver(n=50)
    return pj.estimate(H.stable_model(), man, schedule=[("coupled", 2)]).to_json()


def test_from_json_on_broken_files_names_the_file(tmp_path, good_json):
    good = good_json
    d = json.loads(good)
    del d["history"]
    files = {
        "truncated.json": (good[: len(good) // 2], r"is truncated \(line \d+"),
        "text.json": ("these are not the results you are looking for", r"is not valid JSON"),
        "incomplete.json": (json.dumps(d), r"is incomplete: missing key 'history'"),
        "other.json": ('{"format": "something else"}', r"is not a ped_jax EstimationResult document"),
        "binary.json": (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe", r"is not a text file"),
    }
    for name, (content, problem) in files.items():
        path = tmp_path / name
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
        with pytest.raises(ValueError, match=rf"from_json: file '{re.escape(str(path))}' {problem}"):
            pj.EstimationResult.from_json(path)
    with pytest.raises(ValueError, match=r"from_json: the JSON text is truncated"):
        pj.EstimationResult.from_json(good[:100])
    with pytest.raises(ValueError, match=r"from_json: 'hello' is neither JSON text .* nor an existing file"):
        pj.EstimationResult.from_json("hello")
    with pytest.raises(FileNotFoundError, match=r"from_json: file '.*none.json' not found"):
        pj.EstimationResult.from_json(tmp_path / "none.json")


def _json_cuts(good):
    """Where to cut ``good``: a spread over the whole text, and inside each kind of token."""
    cuts = set(np.linspace(1, len(good) - 1, 200).astype(int).tolist())
    for pattern, offsets in [
        (r"-?\d+\.\d+e-\d+", (1, 2, 5, -4, -3, -2, -1)),  # in the digits, after "e", after "e-"
        (r"-\d", (1,)),  # just after a "-"
        (r'"[a-z_]{4,}"', (1, 2, -1)),  # inside a key or string, before its closing quote
        (r"true|null", (1, 2, 3)),  # inside a literal
        (r": ", (1, 2)),  # after a colon, before the value
        (r",\n", (1, 2)),  # after a comma, before the next entry
        (r"\[\n\s*\[", (1, 2, 4)),  # inside nested arrays
    ]:
        found = list(re.finditer(pattern, good))
        assert found, pattern
        for m in found[:3] + found[-3:]:
            cuts.update(m.start() + k if k > 0 else m.end() + k for k in offsets)
    return sorted(cuts)


def test_from_json_says_truncated_wherever_the_text_ends(good_json):
    """Issue 23: "truncated" did not depend on where the cut falls (in a number, a literal, ...)."""
    good = good_json
    for k in _json_cuts(good):
        with pytest.raises(ValueError, match=r"from_json: the JSON text is truncated \(line \d+, column \d+: "):
            pj.EstimationResult.from_json(good[:k])
    escaped = json.dumps({"message": "α\n\"β\"", "x": [-1.5e-3, True, False, None, [], {}]}, indent=1)
    assert "\\u03b1" in escaped
    for k in range(1, len(escaped)):  # every cut, an escape's ("\u03") included
        with pytest.raises(ValueError, match=r"from_json: the JSON text is truncated"):
            pj.EstimationResult.from_json(escaped[:k])
    broken = [
        good.replace(":", " =", 1)[: len(good) // 2],  # an error early, then cut off
        good.replace(",\n", ",\n}", 1)[: len(good) // 2],
        '{"a": [1.5e]',
        '{"a": tru, "b"',
        '{"a": [01, 2',
        '{"a" 1',
        '{"a": [1, 2,]',
        '{"a": "\\x',
        '{"a": "\\u12g4',
        '{"a": "tab\tin a string',
        '{"a": [-, 1',
        '{"a": 1}, {"b"',
        '{"a": 1}\n}',
        '{1: 2',
    ]
    for text in broken:
        with pytest.raises(ValueError, match=r"from_json: the JSON text is not valid JSON \(line \d+, column \d+: "):
            pj.EstimationResult.from_json(text)
