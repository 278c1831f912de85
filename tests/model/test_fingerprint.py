"""Structural fingerprints (ped_jax._model._fingerprint): equal iff the trace would be."""

import copy
import dataclasses
import functools
import threading
import types

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ped_jax._model._fingerprint import Fingerprint, fields_except, fingerprint
from ped_jax._model._model import Model
from ped_jax import examples
from ped_jax.models import hfb320


def fp(obj):
    return fingerprint(obj)


# -- plain functions -------------------------------------------------------------------


def _make_affine(a, b=2.0):
    return lambda x: a * x + b


def test_same_lambda_rebuilt_is_equal_and_hashable():
    f1, f2 = _make_affine(1.5), _make_affine(1.5)
    assert f1 is not f2
    k1, k2 = fp(f1), fp(f2)
    assert isinstance(k1, Fingerprint) and len(k1) == 64
    assert k1 == k2 and hash(k1) == hash(k2)
    assert {k1: "program"}[k2] == "program"


def test_constant_in_body_differs():
    def make(which):
        if which:
            return lambda x: x * 2.0
        return lambda x: x * 3.0

    assert fp(make(True)) != fp(make(False))
    assert fp(make(True)) == fp(make(True))


def test_constant_types_differ():
    def make(c):
        return lambda x: x + c

    assert len({fp(make(1)), fp(make(1.0)), fp(make(True)), fp(make(-0.0)), fp(make(0.0))}) == 5


def test_closure_float_differs():
    assert fp(_make_affine(1.5)) != fp(_make_affine(1.25))
    assert fp(_make_affine(1.5, b=1.0)) != fp(_make_affine(1.5))


def test_defaults_and_kwdefaults():
    def make(d):
        def f(x, k=d, *, m=d):
            return x * k * m
        return f

    assert fp(make(1.0)) == fp(make(1.0))
    assert fp(make(1.0)) != fp(make(2.0))


def test_closure_numpy_array():
    def make(arr):
        return lambda x: arr @ x

    a = np.arange(6.0).reshape(2, 3)
    assert fp(make(a)) == fp(make(a.copy()))
    assert fp(make(a)) != fp(make(a + 1.0))
    assert fp(make(a)) != fp(make(a.astype(np.float32)))
    assert fp(make(a)) != fp(make(a.reshape(3, 2)))
    assert fp(make(a)) == fp(make(np.asfortranarray(a)))  # same values, same program


def test_numpy_array_mutated_in_place_is_seen():
    a = np.zeros(3)
    f = lambda x: a + x  # noqa: E731
    before = fp(f)
    a[1] = 1.0
    assert fp(f) != before


def test_closure_jax_array():
    def make(arr):
        return lambda x: arr * x

    a = jnp.arange(3.0)
    assert fp(make(a)) == fp(make(jnp.arange(3.0)))
    assert fp(make(a)) != fp(make(a + 1.0))
    assert fp(make(jnp.asarray(1.0))) != fp(make(jnp.asarray(1.0, dtype=jnp.float64)))  # weak type


def test_line_numbers_do_not_matter():
    src = "def f(x):\n    return x * K\n"
    g1, g2 = {"K": 2.0}, {"K": 2.0}
    exec(compile(src, "<a>", "exec"), g1)
    exec(compile("\n\n\n" + src, "<b>", "exec"), g2)
    assert fp(g1["f"]) == fp(g2["f"])


def test_global_constant_changed_differs():
    src = "def f(x):\n    return x * K + helper(x)\n\ndef helper(x):\n    return x - OFFSET\n"
    g = {"K": 2.0, "OFFSET": 1.0}
    exec(src, g)
    before = fp(g["f"])
    assert fp(g["f"]) == before
    g["K"] = 3.0
    assert fp(g["f"]) != before
    g["K"] = 2.0
    assert fp(g["f"]) == before
    g["OFFSET"] = 0.5  # read by a function the code calls
    assert fp(g["f"]) != before


def test_global_in_nested_code_object():
    src = "def f(xs):\n    return [x * K for x in xs]\n"
    g1, g2 = {"K": 2.0}, {"K": 3.0}
    exec(src, g1)
    exec(src, g2)
    assert fp(g1["f"]) != fp(g2["f"])


def test_unrelated_global_does_not_matter():
    src = "def f(x):\n    return x * K\n"
    g1, g2 = {"K": 2.0, "OTHER": 1.0}, {"K": 2.0, "OTHER": object()}
    exec(src, g1)
    exec(src, g2)
    assert fp(g1["f"]) == fp(g2["f"])


def test_user_module_attribute_followed():
    cfg = types.ModuleType("my_cfg")
    cfg.GAIN = 2.0
    g = {"cfg": cfg}
    exec("def f(x):\n    return cfg.GAIN * x\n", g)
    before = fp(g["f"])
    cfg.GAIN = 4.0  # e.g. importlib.reload of an edited module
    assert fp(g["f"]) != before


def test_library_functions_by_name():
    def make(fn):
        return lambda x: fn(x)

    assert fp(make(jnp.sin)) == fp(make(jnp.sin))
    assert fp(make(jnp.sin)) != fp(make(jnp.cos))
    assert fp(make(np.sin)) != fp(make(jnp.sin))
    assert fp(make(len)) != fp(make(abs))


def test_aliasing_is_part_of_the_fingerprint():
    x = [1.0]

    def make(a, b):
        return lambda: (a is b)

    assert fp(make(x, x)) != fp(make(x, [1.0]))  # `a is b` would trace differently
    y = [1.0]
    assert fp(make(x, x)) == fp(make(y, y))


# -- partial, methods, objects ---------------------------------------------------------


def _scaled(x, k, *, bias=0.0):
    return k * x + bias


def test_partial():
    assert fp(functools.partial(_scaled, k=2.0)) == fp(functools.partial(_scaled, k=2.0))
    assert fp(functools.partial(_scaled, k=2.0)) != fp(functools.partial(_scaled, k=3.0))
    assert fp(functools.partial(_scaled, 1.0)) != fp(functools.partial(_scaled, 2.0))
    assert fp(functools.partial(_scaled, k=2.0, bias=1.0)) != fp(functools.partial(_scaled, k=2.0))


class _Gain:
    def __init__(self, k):
        self.k = k

    def apply(self, x):
        return self.k * x

    def __call__(self, x):
        return self.apply(x)


class _OtherGain(_Gain):
    def apply(self, x):
        return self.k * x * x


def test_bound_method():
    assert fp(_Gain(2.0).apply) == fp(_Gain(2.0).apply)
    assert fp(_Gain(2.0).apply) != fp(_Gain(3.0).apply)
    assert fp(_Gain(2.0).apply) != fp(_Gain(2.0).__call__)


def test_callable_object():
    assert fp(_Gain(2.0)) == fp(_Gain(2.0))
    assert fp(_Gain(2.0)) != fp(_Gain(3.0))
    assert fp(_Gain(2.0)) != fp(_OtherGain(2.0))  # a method called by __call__ differs


class _Slotted:
    __slots__ = ("k",)

    def __init__(self, k):
        self.k = k


def test_slots_object():
    assert fp(_Slotted(1.0)) == fp(_Slotted(1.0))
    assert fp(_Slotted(1.0)) != fp(_Slotted(2.0))


class _Affine(eqx.Module):
    w: jax.Array
    activation: str = eqx.field(static=True)

    def __call__(self, x):
        return jnp.tanh(self.w * x) if self.activation == "tanh" else self.w * x


def test_equinox_module():
    a = _Affine(jnp.arange(3.0), "tanh")
    assert fp(a) == fp(_Affine(jnp.arange(3.0), "tanh"))
    assert fp(a) != fp(_Affine(jnp.arange(3.0), "linear"))  # static field
    assert fp(a) != fp(_Affine(jnp.arange(3.0) + 1, "tanh"))  # dynamic field


@dataclasses.dataclass(frozen=True)
class _Config:
    n: int
    scale: float = 1.0


def test_dataclass():
    assert fp(_Config(2)) == fp(_Config(2, 1.0))
    assert fp(_Config(2)) != fp(_Config(3))
    assert fp(_Config(2)) != fp(_Config(2, 2.0))


class _Linear:
    """Like LinearModel: state_fn closes over self, whose field is state_fn."""

    def __init__(self, a):
        self.a = a

        def state_fn(x):
            return self.a * x

        self.state_fn = state_fn


def test_cycle_terminates():
    m1, m2 = _Linear(2.0), _Linear(2.0)
    assert fp(m1.state_fn) == fp(m2.state_fn)
    assert fp(m1) == fp(m2)
    assert fp(m1.state_fn) != fp(_Linear(3.0).state_fn)
    lst = [1]
    lst.append(lst)
    assert fp(lst) == fp(lst)


def test_very_deep_graph_falls_back_conservatively():
    deep = None
    for _ in range(2000):
        deep = [deep]
    k = fp(deep)
    assert k == fp(deep) and k.pins  # past the depth limit: by id, never wrongly equal
    other = None
    for _ in range(2000):
        other = [other]
    assert fp(other) != k


def test_jitted_function():
    def make(c):
        return jax.jit(lambda x: x * c)

    assert fp(make(2.0)) == fp(make(2.0))
    assert fp(make(2.0)) != fp(make(3.0))
    f = lambda x, n: x * n  # noqa: E731
    assert fp(jax.jit(f, static_argnums=1)) != fp(jax.jit(f))
    assert fp(jax.jit(f, static_argnums=1)) == fp(jax.jit(f, static_argnums=1))


def test_unknown_object_falls_back_to_id():
    for make in (object, threading.Lock):
        a, b = make(), make()
        ka = fp(a)
        assert ka == fp(a)
        assert ka != fp(b)
        assert any(p is a for p in ka.pins)  # kept alive: its id cannot be reused
        assert fp(lambda: a) != fp(lambda: b)
    with open(__file__) as f1, open(__file__) as f2:
        assert fp(f1) != fp(f2)
    assert fp(_make_affine(1.0)).pins == ()


# -- the hook --------------------------------------------------------------------------


class _Hooked:
    """Structure: names and a kind; the start value is excluded by the hook."""

    def __init__(self, names, kind, value):
        self.names, self.kind, self.value = tuple(names), kind, value

        def fn(x):
            return x * len(self.names)

        self.fn = fn

    def __ped_jax_fingerprint__(self):
        return (self.names, self.kind, self.fn)  # raw objects: walked in the same pass


class _HookedCallsFingerprint(_Hooked):
    def __ped_jax_fingerprint__(self):
        return (self.names, self.kind, fingerprint(self.fn))  # nested call, still cycle-safe


@pytest.mark.parametrize("cls", [_Hooked, _HookedCallsFingerprint])
def test_hook_replaces_the_walk(cls):
    a, b = cls(["Ma", "Mq"], "free", 1.0), cls(["Ma", "Mq"], "free", 2.0)
    assert fp(a.fn) == fp(b.fn)  # fn closes over self: the hook decides
    assert fp(a) == fp(b)
    assert fp(a) != fp(cls(["Ma", "Mq"], "fixed", 1.0))
    assert fp(a.fn) != fp(cls(["Ma"], "free", 1.0).fn)


def test_hook_copy_with_other_value_is_the_same_object():
    """Like Model.with_parameters: a shallow copy whose fn still closes over the original."""
    a = _Hooked(["Ma", "Mq"], "free", 1.0)
    b = copy.copy(a)
    b.value = 5.0
    assert fp(b) == fp(a)  # the hook values hold the same objects: one node
    assert fp(b.fn) == fp(a.fn)
    c = copy.copy(a)
    c.kind = "fixed"
    assert fp(c) != fp(a)
    # A hook that calls fingerprint() itself cannot be merged this way (only
    # conservative: a different key), but it terminates.
    d = _HookedCallsFingerprint(["Ma", "Mq"], "free", 1.0)
    e = copy.copy(d)
    assert fp(e.fn) == fp(d.fn) and fp(e) == fp(e)


def test_fields_except():
    @dataclasses.dataclass
    class C:
        a: int
        b: float
        c: str

    assert fields_except(C(1, 2.0, "x"), "b") == (("a", 1), ("c", "x"))


# -- ped_jax models --------------------------------------------------------------------


def test_linear_model_rebuilt_is_equal():
    m1, m2 = examples.unstable_linear_model(), examples.unstable_linear_model()
    assert fp(m1.state_fn) == fp(m2.state_fn)
    assert fp(m1.output_fn) == fp(m2.output_fn)
    assert fp(m1) == fp(m2)
    assert fp(m1.state_fn) != fp(m1.output_fn)


def test_linear_model_structure_change_differs():
    base = examples.unstable_linear_model()
    args = dict(states=examples.STATES, inputs=("eta",), outputs=examples.STATES,
                parameters=examples.UNSTABLE_TRUTH, G=[["Zeta"], ["Meta"], [0.0]],
                name=base.name)
    same = type(base)(F=[["Za", 1.0, 0.0], ["Ma", "Mq", 0.0], [0.0, 1.0, 0.0]], **args)
    other = type(base)(F=[["Za", 1.0, 0.0], ["Ma", "Mq", 0.0], [0.0, 0.5, 0.0]], **args)
    assert fp(base.state_fn) == fp(same.state_fn)
    assert fp(base.state_fn) != fp(other.state_fn)


def test_linear_model_parameter_values_do_not_matter():
    """Needs Model.__ped_jax_fingerprint__ (structure only, no start values)."""
    assert hasattr(Model, "__ped_jax_fingerprint__")
    m = examples.unstable_linear_model()
    assert fp(m.state_fn) == fp(examples.unstable_linear_model({"Ma": 3.0}).state_fn)
    assert fp(m.output_fn) == fp(examples.unstable_linear_model({"Ma": 3.0}).output_fn)
    assert fp(m) == fp(m.with_parameters({"Ma": 3.0}))


def test_hfb320_rebuilt_is_equal():
    m1, m2 = hfb320.model(), hfb320.model()
    assert fp(m1.state_fn) == fp(m2.state_fn)
    assert fp(m1.output_fn) == fp(m2.output_fn)
    assert fp(m1) == fp(m2)
    # module-level functions: they close over nothing, so start values cannot matter
    m3 = hfb320.model({"CD0": 0.01})
    assert fp(m3.state_fn) == fp(m1.state_fn) and fp(m3.output_fn) == fp(m1.output_fn)
    assert fp(m1).pins == ()


def test_hfb320_fingerprint_reads_each_code_object_once(monkeypatch):
    """A model is fingerprinted on every estimate: its code objects are disassembled the first time
    only (what kept it under 10 ms a call; counted here, not timed)."""
    import dis

    m = hfb320.model()
    first = (fingerprint(m.state_fn), fingerprint(m))
    reads = []
    real = dis.get_instructions
    monkeypatch.setattr(dis, "get_instructions", lambda *a, **k: reads.append(a[0]) or real(*a, **k))
    for _ in range(20):
        assert (fingerprint(m.state_fn), fingerprint(m)) == first
    assert reads == []
    assert fingerprint(hfb320.model()) == first[1]  # a rebuilt model: the same code objects
    assert reads == []


def test_ped_jax_classes_are_recorded_by_name(monkeypatch):
    """Model's own methods are the engine's code, like jax's: a model's walk enters its equations,
    never Model's methods (their walk was 90 % of a rebuilt model's fingerprint)."""
    from ped_jax._model import _fingerprint as F

    walked = []
    real = F._Context.function
    monkeypatch.setattr(F._Context, "function", lambda self, fn: walked.append(fn.__qualname__) or real(self, fn))
    fingerprint(hfb320.model())
    assert "state_fn" in walked and "output_fn" in walked
    assert not [q for q in walked if q.startswith(("Model.", "Parameter."))], walked


def _subclass(result):
    class UserModel(Model):
        def gain(self):
            return result
    return UserModel


def test_a_user_subclass_of_model_is_walked():
    m = hfb320.model()
    args = (m.states, m.inputs, m.outputs, m.state_fn, m.output_fn, m.parameters)
    a, b, c = _subclass(1.0)(*args), _subclass(1.0)(*args), _subclass(2.0)(*args)
    assert fp(a) == fp(b)
    assert fp(a) != fp(c) and fp(a) != fp(m)


_PROCESS_FINGERPRINT = """
import sys
sys.path.insert(0, sys.argv[1])
import helpers as H
from ped_jax._model._fingerprint import fingerprint
print(fingerprint(H.stable_model()))
"""


def test_a_model_has_the_same_fingerprint_in_every_process(tmp_path):
    """Sets are walked in a fixed order: string hashing changes from process to process
    (PYTHONHASHSEED), and a campaign resumed in a new process compares fingerprints."""
    import os
    import subprocess
    import sys

    tests = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    procs = [subprocess.Popen([sys.executable, "-c", _PROCESS_FINGERPRINT, tests], stdout=subprocess.PIPE,
                              text=True, env={**os.environ, "PYTHONHASHSEED": seed, "JAX_PLATFORMS": "cpu"})
             for seed in ("1", "2")]
    outs = [p.communicate(timeout=120)[0].strip() for p in procs]
    assert all(p.returncode == 0 for p in procs) and outs[0], outs
    assert outs[0] == outs[1]

