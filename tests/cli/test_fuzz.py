"""Property-based: for any input, construction succeeds or raises a ValueError / TypeError
whose message starts with the offending field -- never another exception type.

Each example starts from valid arguments and spoils some of them (wrong type, value,
length, name), so that the checks deep inside are reached too.  Derandomized with a
modest number of examples, so that CI is stable and quick.
"""

import copy
import textwrap
import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import ped_jax as pj
from ped_jax._cli import _cli
import helpers as H

FUZZ = settings(max_examples=100, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def check(call, *fields):
    """``call()`` succeeds, or fails with ValueError / TypeError naming one of ``fields`` first."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            out = call()
        except (ValueError, TypeError) as err:
            msg = str(err)
            assert msg.startswith(fields), f"{type(err).__name__} names no field of {fields}: {msg}"
            event(f"refused: {msg.split(':')[0][:40]}")
            return None
    event("accepted")
    return out


SPOIL = st.sampled_from([False] * 5 + [True])  # (False first: hypothesis favours the first)


def spoil(draw, good: dict, bad: dict) -> dict:
    """``good`` with each field replaced by a draw of ``bad[field]`` with probability 1/6."""
    out = dict(good)
    for k, strategy in bad.items():
        if draw(SPOIL):
            out[k] = draw(strategy)
    return out


# -- building blocks -----------------------------------------------------------------------------
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10, 10), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=4), st.complex_numbers(max_magnitude=10))
junk = st.recursive(scalars, lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=3), c, max_size=2),
                    max_leaves=5)
names = st.text(alphabet="abqxy_0", min_size=0, max_size=3)
finite = st.floats(-1e3, 1e3)


def good_series(n):
    return st.lists(finite, min_size=n, max_size=n).map(np.array)


def bad_series(n):
    return st.one_of(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=n, max_size=n),
                     st.lists(finite, min_size=max(n - 1, 0), max_size=n + 1),
                     st.lists(st.complex_numbers(max_magnitude=10), min_size=n, max_size=n).map(np.array),
                     st.lists(st.text(max_size=2), min_size=n, max_size=n), st.just(np.zeros((n, 2))), junk)


@st.composite
def sample_times(draw, n):
    dt = draw(st.sampled_from([0.1, 0.0125, 1e-9, 1e3]))
    jitter = draw(st.sampled_from([0.0, 1e-5, 5e-4, 1e-2]))
    noise = np.array(draw(st.lists(st.floats(-1, 1), min_size=n, max_size=n)))
    return (np.arange(n) + jitter * noise) * dt


# -- Maneuver ---------------------------------------------------------------------------------
@st.composite
def maneuver_args(draw):
    n = draw(st.integers(2, 8))
    good = dict(time=draw(sample_times(n)), inputs={"u": draw(good_series(n))},
                outputs={"y": draw(good_series(n)), "q": draw(good_series(n))},
                initial_state={"q": 0.1}, units={"y": "rad", "t": "s"}, time_tolerance=1e-3)
    channels = st.dictionaries(st.one_of(names, st.integers()), st.one_of(good_series(n), bad_series(n)), max_size=2)
    return spoil(draw, good, dict(
        time=st.one_of(st.just(good["time"][::-1]), st.lists(finite, max_size=3), bad_series(n)),
        inputs=st.one_of(channels, st.just({"y": np.zeros(n)}), junk),
        outputs=st.one_of(channels, junk),
        initial_state=st.one_of(st.dictionaries(names, st.one_of(finite, scalars), max_size=2), junk),
        units=st.one_of(st.dictionaries(st.one_of(names, st.integers()), st.one_of(names, scalars), max_size=2), junk),
        time_tolerance=st.one_of(st.sampled_from([0.0, 0.5, 1.0, -1.0]), scalars),
    ))


@FUZZ
@given(maneuver_args())
def test_maneuver(kw):
    m = check(lambda: pj.Maneuver(**kw), "time", "inputs", "outputs", "channels", "initial_state", "units")
    if m is not None:
        assert all(not v.flags.writeable for v in (m.time, *m.inputs.values(), *m.outputs.values()))
        assert np.all(np.diff(m.time) > 0)
        assert not any(np.shares_memory(m[c], kw[s][c]) for s in ("inputs", "outputs") for c in kw[s])


# -- Parameter, Model, LinearModel ---------------------------------------------------------------
@st.composite
def parameter_args(draw):
    wide = st.tuples(st.floats(-1e5, -1e3), st.floats(1e3, 1e5))
    good = dict(value=draw(finite), free=draw(st.booleans()),
                bounds=draw(st.one_of(st.just((-np.inf, np.inf)), wide)))
    return spoil(draw, good, dict(
        value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), scalars, junk),
        free=scalars,
        bounds=st.one_of(st.lists(finite, max_size=3), st.tuples(st.floats(allow_nan=True), st.floats(allow_nan=True)),
                         st.tuples(scalars, scalars), junk),
    ))


@FUZZ
@given(parameter_args())
def test_parameter(kw):
    p = check(lambda: pj.Parameter(**kw), "parameter ")
    if p is not None:
        assert isinstance(p.value, float) and p.bounds[0] < p.value < p.bounds[1] and p.free in (True, False)


def _branchy(x, u, p):
    if x[0] > 0:  # a Python if on a traced value
        return x
    return x


def good_functions(n):
    return st.sampled_from([lambda x, u, p: jnp.zeros(n) + jnp.sum(x) + jnp.sum(u),
                            lambda x, u, p: jnp.zeros(n) + sum(p.values(), 0.0)])


def bad_functions(n):
    return st.sampled_from([
        lambda x, u, p: [x[0]] * n, lambda x, u, p: None, lambda x, u, p: jnp.zeros(n + 1),
        lambda x, u, p: jnp.zeros(n) * p["nope"], lambda x, u, p: np.sin(x), _branchy,
        lambda x, u, p: jnp.zeros(n, complex), lambda x, u, p: x @ jnp.ones((7, 7)), lambda x, u, p: 1 / 0,
        lambda x: x, 5,
    ])


parameter_specs = st.dictionaries(
    st.one_of(names, st.integers()),
    st.one_of(finite, st.tuples(finite, st.tuples(finite, finite)), st.builds(pj.Parameter, st.just(0.5)), scalars),
    max_size=3,
)
name_lists = st.one_of(st.lists(names, max_size=3), st.just(["a", "a"]), st.just("ab"), junk)
MODEL_FIELDS = ("states", "inputs", "outputs", "state_fn", "output_fn", "parameters", "measured_states",
                "state_limits")


@st.composite
def model_args(draw):
    nx, ny = draw(st.integers(1, 3)), draw(st.integers(1, 3))
    states = ("a", "b", "c")[:nx]
    good = dict(states=states, inputs=("u",), outputs=("y1", "y2", "y3")[:ny], state_fn=draw(good_functions(nx)),
                output_fn=draw(good_functions(ny)), parameters={"k": 1.0, "m": pj.Parameter(0.5, False)},
                measured_states={"a": "a_meas"}, state_limits={"a": 10.0})
    return spoil(draw, good, dict(
        states=name_lists, inputs=name_lists, outputs=name_lists,
        state_fn=bad_functions(nx), output_fn=bad_functions(ny), parameters=st.one_of(parameter_specs, junk),
        measured_states=st.one_of(st.dictionaries(st.one_of(names, st.sampled_from(states)), st.one_of(names, scalars),
                                                  max_size=2), junk),
        state_limits=st.one_of(st.dictionaries(st.sampled_from(states + ("z",)), st.one_of(finite, scalars),
                                               max_size=2), junk),
    ))


@FUZZ
@given(model_args())
def test_model(kw):
    check(lambda: pj.Model(**kw), *MODEL_FIELDS)


def good_matrix(r, c, params):
    return st.lists(st.lists(st.one_of(finite, st.sampled_from(params + ["-" + p for p in params])),
                             min_size=c, max_size=c), min_size=r, max_size=r)


def bad_matrix(r, c, params):
    entry = st.one_of(finite, st.sampled_from(params + ["nope", "-", "--k"]), scalars)
    return st.one_of(
        st.lists(st.lists(entry, min_size=c, max_size=c), min_size=r, max_size=r),
        st.lists(st.lists(finite, min_size=c + 1, max_size=c + 1), min_size=r, max_size=r),
        st.sampled_from([lambda p: jnp.eye(r, c), lambda p: jnp.ones(r * c), lambda p: jnp.eye(r + 1),
                         lambda p: None, lambda p: [[1.0] * c] * r, lambda p: jnp.eye(r, c) * 1j]),
        junk,
    )


@FUZZ
@given(st.data())
def test_linear_model(data):
    nx, nu = data.draw(st.integers(1, 3)), data.draw(st.integers(0, 2))
    states = tuple(f"x{k}" for k in range(nx))
    params = ["k", "m"]
    good = dict(states=states, inputs=tuple(f"u{k}" for k in range(nu)), outputs=states[:1],
                parameters={"k": -1.0, "m": 0.5}, F=data.draw(good_matrix(nx, nx, params)),
                G=data.draw(good_matrix(nx, nu, params)) if nu else None)
    kw = spoil(data.draw, good, dict(
        outputs=st.one_of(st.just(("y",)), name_lists), parameters=st.one_of(parameter_specs, junk),
        F=bad_matrix(nx, nx, params), G=bad_matrix(nx, max(nu, 1), params),
        H=bad_matrix(1, nx, params), D=bad_matrix(1, max(nu, 1), params),
    ))
    check(lambda: pj.LinearModel(**kw), *MODEL_FIELDS, "F", "G", "H", "D")


# -- Coupling ---------------------------------------------------------------------------------------
STATES = ("a", "b", "c")
state_lists = st.one_of(st.just(STATES), st.just(STATES), st.lists(st.sampled_from(["a", "b", "c", "d"]), max_size=4),
                        junk)
groups = st.lists(st.lists(st.one_of(st.sampled_from(["a", "b", "c", "z"]), st.integers(0, 3)), max_size=3),
                  max_size=3)
zero_one = st.lists(st.lists(st.one_of(st.sampled_from([0, 1]), st.sampled_from([0, 1]), scalars),
                             min_size=3, max_size=3), min_size=3, max_size=3)
COUPLING_FIELDS = ("states", "coupling groups", "decoupled states", "KO", "KOI")


@FUZZ
@given(state_lists, st.sampled_from(["coupled", "decoupled", "decouple", "from_groups", "from_matrix"]), st.data())
def test_coupling(states, how, data):
    if how in ("coupled", "decoupled"):
        call = lambda: getattr(pj.Coupling, how)(states)  # noqa: E731
    elif how == "decouple":
        which = data.draw(st.one_of(st.sampled_from(["a", "b", "z"]), st.lists(st.sampled_from(["a", "b", "z"]))))
        call = lambda: pj.Coupling.decouple(states, which)  # noqa: E731
    elif how == "from_groups":
        g = data.draw(groups)
        call = lambda: pj.Coupling.from_groups(states, g)  # noqa: E731
    else:
        ko = data.draw(st.one_of(zero_one, st.just(np.eye(3, dtype=int)), st.just(np.ones((3, 3))),
                                 st.just(np.eye(2))))
        koi = data.draw(st.one_of(st.none(), zero_one, st.just(1 - np.eye(3))))
        call = lambda: pj.Coupling.from_matrix(states, ko, koi)  # noqa: E731
    c = check(call, *COUPLING_FIELDS)
    if c is not None:
        assert sorted(i for g in c.groups for i in g) == list(range(len(c.states)))
        np.testing.assert_array_equal(c.KO + c.KOI, np.ones_like(c.KO))


@pytest.mark.parametrize("call", [
    lambda: pj.Coupling.from_groups(STATES, 5),
    lambda: pj.Coupling.decouple(STATES, 5),
    lambda: pj.Coupling.from_matrix(STATES, [[1, 0, 0], [1], [0, 0, 1]]),
    lambda: pj.Coupling.from_matrix(STATES, np.eye(3), KOI=[[0, 1, 1], [1], [1, 1, 0]]),
], ids=["groups not iterable", "decoupled not iterable", "ragged KO", "ragged KOI"])
def test_coupling_junk_types_name_the_field(call):
    with pytest.raises((ValueError, TypeError)) as err:
        call()
    assert str(err.value).startswith(COUPLING_FIELDS), str(err.value)


# -- loaders ----------------------------------------------------------------------------------------
LOADER_FIELDS = ("arrays ", "file ", "names", "inputs", "outputs", "time")
channel_names = st.sampled_from(["t", "u", "y", "alpha", "q"])


def loader_options(draw, n_time: float) -> dict:
    good = dict(units={"alpha": "rad"}, t_start=0.0, t_end=n_time, initial_state={"q": 0.0},
                scale={"u": 2.0}, time_tolerance=1e-3)
    kw = spoil(draw, good, dict(
        units=st.one_of(st.dictionaries(channel_names, st.one_of(names, scalars), max_size=2), junk),
        t_start=st.one_of(st.floats(-1, 2), scalars), t_end=st.one_of(st.floats(-1, 2), scalars),
        initial_state=st.one_of(st.dictionaries(names, st.one_of(finite, scalars), max_size=1), junk),
        scale=st.one_of(st.dictionaries(channel_names, st.one_of(finite, scalars), max_size=2), junk),
        time_tolerance=st.one_of(st.sampled_from([0.0, 2.0]), scalars),
    ))
    return {k: v for k, v in kw.items() if draw(st.integers(0, 2))}  # and leave some out


@FUZZ
@given(st.data())
def test_from_arrays(data):
    n = data.draw(st.integers(2, 8))
    cols = ["t", "u", "y", "alpha"]
    arr = np.column_stack([data.draw(sample_times(n))] + [data.draw(good_series(n)) for _ in cols[1:]])
    good = dict(time="t", data=arr, names=cols, inputs=["u"], outputs=["y", "alpha"])
    kw = spoil(data.draw, good, dict(
        time=st.one_of(st.just(arr[:, 0]), st.just(arr[:-1, 0]), channel_names, junk),
        data=st.one_of(st.just(arr[:, :2]), st.just(arr.astype(complex)), st.just(arr.astype(str)),
                       st.lists(st.lists(st.one_of(finite, scalars), min_size=4, max_size=4), min_size=n,
                                max_size=n), junk),
        names=st.one_of(st.lists(channel_names, min_size=4, max_size=4), name_lists),
        inputs=st.one_of(st.lists(channel_names, max_size=2), junk),
        outputs=st.one_of(st.lists(channel_names, max_size=2), junk),
    ))
    opts = loader_options(data.draw, float(arr[-1, 0]))
    time, values = kw.pop("time"), kw.pop("data")
    check(lambda: pj.from_arrays(time, values, **kw, **opts), *LOADER_FIELDS)


@pytest.fixture(scope="module")
def text_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz_text")


bad_cell = st.sampled_from(["", "nan", "inf", "abc", "1.0D-03", '"1"', " 2 ", "1,5", "1e999"])


@FUZZ
@given(st.data())
def test_load_csv(text_dir, data):
    good_header = st.just(["t", "u", "y [rad]", "alpha [deg]"])
    header = data.draw(st.one_of(good_header, good_header, good_header,
                                 st.lists(st.sampled_from(["t", "u", "y [rad]", "alpha [deg]", "", "t [s"]),
                                          min_size=1, max_size=5)))
    n = data.draw(st.one_of(st.integers(2, 6), st.integers(0, 1)))
    rows = [[f"{k * 0.1:.5f}"] + [repr(data.draw(finite)) for _ in header[1:]] for k in range(n)]
    for _ in range(data.draw(st.sampled_from([0, 0, 0, 1, 2]))):  # spoil a few cells or rows
        if rows:
            r = rows[data.draw(st.integers(0, n - 1))]
            if data.draw(st.booleans()):
                r[data.draw(st.integers(0, len(r) - 1))] = data.draw(bad_cell)
            else:
                r.append("1.0")
    lines = ["# flight 7", ",".join(header)] + [",".join(r) for r in rows]
    path = text_dir / "f.csv"
    path.write_text("\n".join(lines) + "\n")
    good = dict(inputs=["u"], outputs=["y", "alpha"], time="t")
    kw = spoil(data.draw, good, dict(
        inputs=st.one_of(st.lists(channel_names, max_size=2), junk),
        outputs=st.one_of(st.lists(channel_names, max_size=2), junk),
        time=st.one_of(channel_names, st.integers(-1, 5), scalars),
        columns=st.one_of(st.dictionaries(channel_names, st.one_of(st.integers(-1, 5), names, scalars), max_size=2),
                          junk),
        delimiter=st.one_of(st.sampled_from([";", "", ",,"]), scalars),
        comment=st.one_of(st.sampled_from(["%", ""]), scalars),
    ))
    opts = loader_options(data.draw, 0.1 * max(n - 1, 0))
    check(lambda: pj.load_csv(path, **kw, **opts), *LOADER_FIELDS, "delimiter", "comment")


# -- the command line's configuration ------------------------------------------------------------------
@pytest.fixture(scope="module")
def config_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz_cli")
    man = H.stable_maneuver(n=60)
    rows = np.stack([man.time, man["de"], man["alpha"], man["q"]], axis=1)
    np.savetxt(d / "flight.csv", rows, delimiter=",", header="t,de,alpha,q", comments="", fmt="%.17g")
    (d / "badmodel.py").write_text(textwrap.dedent("""
        def boom():
            raise RuntimeError("no wings")
    """))
    return d


BASE = {
    "model": {"function": "helpers:stable_model", "options": {}},
    "data": {"file": "flight.csv", "loader": "csv", "time": "t", "inputs": ["de"], "outputs": ["alpha", "q"],
             "units": {"alpha": "rad"}, "t_end": 1.0},
    "parameters": {"Za": -1.0, "Mq": {"start": -2.0, "bounds": [-10.0, 0.0]}, "Mde": {"fixed": True}},
    "estimation": {"schedule": [["decoupled", 2], ["coupled", 5]], "method": "gauss-newton", "rtol": 1e-6},
    "output": {"dir": "out", "plots": False, "reference": {"Za": -1.5}},
}
EXTRA_KEYS = [("data", "t_start"), ("data", "scale"), ("data", "columns"), ("data", "initial_state"),
              ("data", "time_tolerance"), ("data", "delimiter"), ("data", "skip_rows"), ("data", "name"),
              ("data", "comment"), ("estimation", "max_iterations"), ("estimation", "initial_states"),
              ("estimation", "divergence_factor"), ("estimation", "R_per_maneuver"), ("parameters", "Ma"),
              ("parameters", "Mq", "fixed"), ("output", "compare_start"), ("data", "nonsense"), ("nonsense",)]
MODEL_FUNCTIONS = ["helpers:stable_model", "helpers:nope", "no_such_module_xyz:f", "helpers", "", ":",
                   "badmodel.py:boom", "missing.py:f", "helpers:stable_maneuver"]


def _paths(d, prefix=()):
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))


toml_values = st.recursive(
    st.one_of(st.booleans(), st.integers(-5, 100), st.floats(allow_nan=True), st.text(max_size=6)),
    lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(alphabet="abt_", max_size=3), c, max_size=2),
    max_leaves=5,
)


@st.composite
def configs(draw):
    """The valid BASE with one or two keys set to any TOML value, or deleted: (config, sections changed)."""
    cfg, changed = copy.deepcopy(BASE), set()
    for _ in range(draw(st.integers(1, 2))):
        key = draw(st.sampled_from(list(_paths(BASE)) + EXTRA_KEYS))
        parent = cfg
        for k in key[:-1]:
            parent = parent.setdefault(k, {}) if isinstance(parent, dict) else None
        if not isinstance(parent, dict):
            continue
        if draw(st.integers(0, 4)) == 0:
            parent.pop(key[-1], None)
        elif key == ("model", "function"):  # arbitrary text there would import arbitrary modules
            parent[key[-1]] = draw(st.one_of(st.sampled_from(MODEL_FUNCTIONS), st.integers(), st.lists(st.booleans())))
        else:
            parent[key[-1]] = draw(toml_values)
        changed.add(key[0])
    return cfg, changed


@FUZZ
@given(configs())
def test_cli_config(config_dir, case):
    cfg, changed = case
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            _cli.prepare_config(cfg, config_dir)
        except _cli.ConfigError as err:
            msg = str(err)
            assert msg.startswith(tuple(changed) + ("config",)), msg
            event(f"refused: {msg.split(':')[0][:40]}")
            return
    event("accepted")


def test_cli_config_base_is_valid(config_dir):
    model, maneuvers, opts, out = _cli.prepare_config(copy.deepcopy(BASE), config_dir)
    assert maneuvers[0].n_samples == 51 and opts["rtol"] == 1e-6 and model.parameters["Mde"].free is False
