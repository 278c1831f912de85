"""Structural fingerprints of models and functions, for caching compiled programs.

A compiled JAX program depends on what the traced Python code *does*: its
bytecode and every value it can reach (constants, closure cells, referenced
globals, attributes of the objects it closes over).  :func:`fingerprint` walks
that graph and returns a sha256 digest of a canonical serialisation, so that a
model rebuilt identically (a function called twice, a notebook cell re-run)
maps to the same key and reuses the program, while anything that could trace
differently gets a different key.

Rules
-----
Included, by value:

* atoms: ``None``, bools, ints, floats (exact ``repr``), complex, str, bytes
  (with their type: ``1``, ``1.0`` and ``True`` differ);
* tuples, lists, dicts (insertion order kept), sets (iteration order), their
  subclasses (type plus content plus instance ``__dict__``);
* numpy arrays and scalars: dtype, shape and a sha256 of the bytes; JAX arrays
  likewise plus ``weak_type`` and the sharding;
* functions: the code object, recursively (``co_code``, ``co_consts`` including
  nested code objects, ``co_names``, ``co_varnames``, ``co_freevars``,
  ``co_cellvars``, flags and argument counts, ``co_qualname``, the exception
  table), ``__defaults__``, ``__kwdefaults__``, the closure cells' contents, the
  function's ``__dict__``, and the *globals the code loads* (``LOAD_GLOBAL`` /
  ``LOAD_NAME`` in the code and its nested code objects), each looked up in
  ``__globals__`` (else in builtins) and walked;
* modules: by ``__name__``.  For a module that is not a library (below), the
  attributes the code reads from it directly (``mod.f``, ``mod.sub.CONST``) are
  walked too, so that ``importlib.reload`` of an edited module is seen;
* ``functools.partial`` (func, args, keywords), bound methods (``__func__`` and
  ``__self__``), ``staticmethod``/``classmethod``/``property``, ``jax.jit``
  wrappers (the wrapped function plus the jit options);
* dataclass instances, ``equinox.Module`` included: the type and every field
  (static and dynamic);
* classes not from a library: module, qualname, bases, metaclass and the class
  ``__dict__`` (methods walked), so a method called in the trace is covered;
* other objects: the type and the pickle state (``__reduce_ex__(4)``: the
  ``__dict__``/``__slots__`` contents for ordinary Python objects);
* identity: every non-atomic object gets a visit number; meeting it again (a
  shared object or a cycle, e.g. a ``LinearModel``'s ``state_fn`` closing over
  the model whose ``state_fn`` field is that function) emits a back-reference
  token instead of walking it again.  So cycles terminate, shared sub-graphs
  cost one walk, and aliasing (``a is b``) is part of the fingerprint.

Excluded: ``co_filename``, ``co_firstlineno`` and line tables (the same code
re-defined elsewhere matches), a function's ``__module__``/``__name__``/
``__doc__``, a class's ``__doc__``, ``__dict__``/``__weakref__`` descriptors and
ABC caches.

Libraries (the standard library, jax, numpy, equinox, ...; :data:`LIBRARY_ROOTS`)
are trusted not to change within a process: their functions, classes and
objects that can be found again by ``module.qualname`` are recorded by that name.
So is the fingerprint's own code, here and in ``_fingerprint_encoding`` (a hook
calling :func:`fingerprint` would otherwise walk its caches), and so are ped_jax's
classes (``Model``, ``Parameter``...): their methods are the engine's code, which no
fingerprint walks.  Functions are walked wherever they live, the built-in models'
equations included; a user's subclass of ``Model`` is walked as any class.

Hook: an object whose type defines ``__ped_jax_fingerprint__(self)`` is recorded
as its type plus the walk of what the hook returns, instead of its attributes.
The hook should return *raw* objects (functions, names, tuples), which are walked
in the same pass (cycle-safe); a hook may also call :func:`fingerprint` itself,
which then continues the walk in progress.  Two hooked objects of one type whose
hook values hold the very same objects (a model and its ``with_parameters``
copy: same functions, same name tuples) count as one object, so such a copy
fingerprints like the original.  A hook must cover every field the trace can
read (:func:`fields_except` helps: all fields but the excluded ones).

Fallback (conservative): an object that cannot be serialised safely (an open
file, a lock, a generator, a bare ``object()`` sentinel, a tracer, anything whose
pickling fails) is recorded by ``("id", id(obj))``: it is never wrongly equal to
another object, at the price of a recompile when it is re-created.  The returned
:class:`Fingerprint` holds a reference to such objects (``pins``), so their ids
cannot be reused while the key is alive: keep the returned object itself as the
cache key.

Limits: the fingerprint is a snapshot; a mutable object (a numpy array, a dict)
changed in place later is seen by the next call only, so compute the key at each
use (it is cheap).  Attributes reached dynamically (``getattr(mod, name)``) and
attributes of library modules are not followed.  Objects whose pickle state
omits something the trace depends on are not distinguished by it.

This module holds the walk (:class:`_Context`); ``_fingerprint_encoding`` the bytes it
emits: atoms, composite nodes, library names and code objects.
"""

from __future__ import annotations

import builtins
import copyreg
import dataclasses
import functools
import hashlib
import threading
import types
from collections.abc import Hashable

import jax
import numpy as np

from ._fingerprint_encoding import (
    _ATOMS,
    _MISSING,
    LIBRARY_ROOTS,
    _atom,
    _code_info,
    _is_library_module,
    _item,
    _library_name,
    _node,
)

__all__ = ["Fingerprint", "fingerprint", "fields_except", "LIBRARY_ROOTS"]

# ped_jax's own classes (Model, LinearModel, Parameter...) are library classes: their methods
# are the engine's code, fixed within a process like the rest of the engine, which no
# fingerprint walks.  ped_jax's functions (the built-in models' equations) are still walked.
_CLASS_ROOTS = LIBRARY_ROOTS | {"ped_jax"}

_MAX_DEPTH = 100  # nested composite objects; deeper ones fall back to their id

# Class-dict entries that never change what a trace does, and would only make
# re-defined identical classes differ.
_SKIP_CLASS_KEYS = frozenset({
    "__dict__", "__weakref__", "__doc__", "__module__", "__qualname__",
    "_abc_impl", "__slotnames__", "__abstractmethods__", "__parameters__",
    "__orig_bases__",
})

_PJIT_TYPE = type(jax.jit(lambda x: x))
_NEWOBJ = copyreg.__newobj__
try:
    from jax.core import Tracer as _TRACER
except ImportError:  # pragma: no cover
    from jax._src.core import Tracer as _TRACER

_local = threading.local()


class Fingerprint(str):
    """A sha256 hex digest (compares and hashes as the string).

    ``pins`` holds the objects that were recorded by their id, so that their ids
    stay unique while this key is alive.
    """

    pins: tuple

    def __reduce__(self):  # pickles as the plain digest
        return (str, (str(self),))


def fields_except(obj, *names: str) -> tuple:
    """``((name, value), ...)`` for the dataclass fields of ``obj`` not in ``names``.

    Meant for ``__ped_jax_fingerprint__`` hooks: start from every field and drop
    only what provably does not change the trace (e.g. parameter start values).
    """
    return tuple(
        (f.name, getattr(obj, f.name, None))
        for f in dataclasses.fields(obj) if f.name not in names
    )


def fingerprint(obj) -> Hashable:
    """A :class:`Fingerprint` of everything that determines how ``obj`` traces.

    Equal fingerprints: ``obj`` traces to the same JAX program.  Different ones:
    it may not (see the module docstring for the rules and the id fallback).
    """
    ctx = getattr(_local, "ctx", None)
    if ctx is not None:  # called from a hook: continue the walk in progress
        return Fingerprint(hashlib.sha256(ctx.walk(obj)).hexdigest())
    ctx = _Context()
    _local.ctx = ctx
    try:
        try:
            enc = ctx.walk(obj)
        except RecursionError:
            ctx.pins.append(obj)
            enc = b"id:" + str(id(obj)).encode()
    finally:
        _local.ctx = None
    fp = Fingerprint(hashlib.sha256(enc).hexdigest())
    fp.pins = tuple(ctx.pins)
    return fp


# -- the walk ------------------------------------------------------------------------


class _Context:
    def __init__(self):
        self.seen: dict[int, int] = {}  # id -> visit number
        self.hooked: dict[tuple, int] = {}  # (type, identity key of the hook value) -> visit number
        self.count = 0
        self.keep: list = []  # keeps visited objects alive, so ids stay unique
        self.pins: list = []  # objects recorded by id
        self.depth = 0

    def walk(self, obj) -> bytes:
        t = type(obj)
        if t in _ATOMS:
            return _atom(obj)
        if t is Fingerprint:  # from a hook that called fingerprint()
            return _atom(str(obj))
        oid = id(obj)
        n = self.seen.get(oid)
        if n is not None:
            return _item(b"<", str(n).encode())
        n = self.count
        self.count += 1
        self.seen[oid] = n
        self.keep.append(obj)
        if self.depth >= _MAX_DEPTH:
            return self.by_id(obj)
        self.depth += 1
        try:
            hook = None if isinstance(obj, type) else getattr(t, "__ped_jax_fingerprint__", None)
            if hook is not None:
                return self.hooked_object(obj, n, hook(obj))
            return self.dispatch(obj)
        except RecursionError:
            raise
        except Exception:
            return self.by_id(obj)
        finally:
            self.depth -= 1

    def hooked_object(self, obj, n: int, value) -> bytes:
        """An object described by its hook.

        Two such objects of one type whose hook values hold the very same objects
        (e.g. a model and its ``with_parameters`` copy, which share the functions)
        are one node: the hook says that nothing else matters.
        """
        key = (type(obj), self.identity_key(value))
        m = self.hooked.get(key)
        if m is not None:
            self.seen[id(obj)] = m
            if self.count == n + 1:  # nothing was numbered meanwhile: reuse the number
                self.count = n
            return _item(b"<", str(m).encode())
        self.hooked[key] = n
        return _node("hook", [self.type_(type(obj)), self.walk(value)])

    def identity_key(self, v):
        t = type(v)
        if t in _ATOMS or t is Fingerprint:
            return (t.__name__, repr(v))
        if t is tuple or t is list:
            return (t.__name__, *(self.identity_key(x) for x in v))
        if t is dict:
            return ("dict", *((self.identity_key(k), self.identity_key(x)) for k, x in v.items()))
        self.keep.append(v)
        return ("id", id(v))

    def by_id(self, obj) -> bytes:
        self.pins.append(obj)
        return _item(b"@", b"%s:%d" % (type(obj).__qualname__.encode(), id(obj)))

    def seq(self, items) -> list:
        return [self.walk(x) for x in items]

    # -- dispatch ----------------------------------------------------------------------
    def dispatch(self, obj) -> bytes:
        t = type(obj)
        if t is tuple or t is list:
            return _node(t.__name__, self.seq(obj))
        if t is dict:
            return _node("dict", self.seq(x for kv in obj.items() for x in kv))
        if t is types.FunctionType:
            return self.function(obj)
        if t is types.CellType:
            try:
                return _node("cell", [self.walk(obj.cell_contents)])
            except ValueError:
                return _item(b"e", b"")  # empty cell
        if isinstance(obj, type):
            return self.type_(obj)
        if isinstance(obj, types.ModuleType):
            return _item(b"m", obj.__name__.encode())
        if isinstance(obj, np.ndarray):
            return self.ndarray("ndarray", obj)
        if isinstance(obj, np.generic):
            return self.ndarray("npscalar", np.asarray(obj))
        if isinstance(obj, np.dtype):
            return _item(b"d", repr(obj).encode())
        if isinstance(obj, _TRACER):
            return self.by_id(obj)
        if isinstance(obj, jax.Array):
            return self.jax_array(obj)
        if isinstance(obj, jax.ShapeDtypeStruct):
            return _item(b"S", repr((obj.shape, str(obj.dtype), obj.weak_type)).encode())
        if isinstance(obj, types.CodeType):
            return _code_info(obj)[0]
        lib = _library_name(obj)
        if lib is not None:
            return _item(b"L", ("%s:%s" % lib).encode())
        if t is _PJIT_TYPE:
            return self.jitted(obj)
        if isinstance(obj, types.MethodType):
            return _node("method", [self.walk(obj.__func__), self.walk(obj.__self__)])
        if isinstance(obj, (types.BuiltinFunctionType, types.MethodWrapperType)):
            owner = getattr(obj, "__self__", None)
            name = _atom(getattr(obj, "__qualname__", obj.__name__))
            if owner is None or isinstance(owner, types.ModuleType):
                return _node("builtin", [_atom(getattr(obj, "__module__", None) or ""), name])
            return _node("builtin-method", [name, self.walk(owner)])
        if isinstance(obj, (types.WrapperDescriptorType, types.MethodDescriptorType,
                            types.ClassMethodDescriptorType, types.GetSetDescriptorType,
                            types.MemberDescriptorType)):
            return _node("descriptor", [_atom(t.__name__), _atom(obj.__name__),
                                        self.walk(obj.__objclass__)])
        if isinstance(obj, functools.partial):
            return _node("partial", [self.type_(t), self.walk(obj.func), self.walk(obj.args),
                                     self.walk(obj.keywords), self.walk(_vars(obj))])
        if isinstance(obj, (staticmethod, classmethod)):
            return _node(t.__name__, [self.walk(obj.__func__)])
        if isinstance(obj, property):
            return _node("property", self.seq((obj.fget, obj.fset, obj.fdel)))
        if isinstance(obj, types.MappingProxyType):
            return _node("mappingproxy", [self.walk(dict(obj))])
        if isinstance(obj, (tuple, list, dict, set, frozenset)):
            return self.container(obj)
        if dataclasses.is_dataclass(obj):
            return self.dataclass(obj)
        if t is object:
            return self.by_id(obj)  # a bare sentinel: only its identity means anything
        return self.reduced(obj)

    # -- handlers ----------------------------------------------------------------------
    def function(self, fn: types.FunctionType) -> bytes:
        lib = _library_name(fn)
        if lib is not None:
            return _item(b"L", ("%s:%s" % lib).encode())
        code_enc, refs = _code_info(fn.__code__)
        glob = fn.__globals__
        gparts = []
        for name in sorted(refs):
            gparts.append(_atom(name))
            if name in glob:
                val = glob[name]
            else:
                val = getattr(builtins, name, _MISSING)
                if val is _MISSING:
                    gparts.append(_item(b"u", b""))  # unbound (NameError at trace time)
                    continue
            if isinstance(val, types.ModuleType):
                gparts.append(self.module_attrs(val, refs[name]))
            else:
                gparts.append(self.walk(val))
        return _node("function", [
            code_enc,
            self.walk(fn.__defaults__),
            self.walk(fn.__kwdefaults__),
            self.walk(fn.__closure__),
            _node("globals", gparts),
            self.walk(fn.__dict__) if fn.__dict__ else _item(b"e", b""),
        ])

    def module_attrs(self, m: types.ModuleType, chains) -> bytes:
        """A module, plus (outside libraries) the attributes the code reads from it."""
        name = _item(b"m", m.__name__.encode())
        if _is_library_module(m):
            return name
        heads: dict[str, set] = {}
        for ch in chains:
            if ch:
                heads.setdefault(ch[0], set()).add(ch[1:])
        parts = [name]
        for attr in sorted(heads):
            parts.append(_atom(attr))
            val = getattr(m, attr, _MISSING)
            if val is _MISSING:
                parts.append(_item(b"u", b""))
            elif isinstance(val, types.ModuleType):
                parts.append(self.module_attrs(val, heads[attr]))
            else:
                parts.append(self.walk(val))
        return _node("module", parts)

    def type_(self, cls: type) -> bytes:
        lib = _library_name(cls, _CLASS_ROOTS)
        if lib is not None:
            return _item(b"L", ("%s:%s" % lib).encode())
        parts = [_atom(cls.__module__), _atom(cls.__qualname__),
                 self.walk(type(cls)), self.walk(cls.__bases__)]
        for k, v in cls.__dict__.items():
            if k in _SKIP_CLASS_KEYS:
                continue
            parts.append(_atom(k))
            parts.append(self.walk(v))
        return _node("class", parts)

    def ndarray(self, tag: str, a: np.ndarray) -> bytes:
        if a.dtype.hasobject:
            return _node(tag + "-object", [_atom(a.shape), self.walk(a.tolist())])
        data = hashlib.sha256(np.ascontiguousarray(a).data).digest() if a.size else b""
        return _node(tag, [_item(b"d", repr(a.dtype).encode()), _atom(a.shape), data])

    def jax_array(self, x) -> bytes:
        parts = [_atom(bool(getattr(x, "weak_type", False))),
                 _atom(repr(getattr(x, "sharding", None))),
                 self.ndarray("ndarray", np.asarray(x))]
        return _node("jax.Array", parts)

    def jitted(self, fn) -> bytes:
        wrapped = getattr(fn, "__wrapped__", _MISSING)
        info = getattr(fn, "_jit_info", None)
        if wrapped is _MISSING or info is None or not hasattr(info, "_asdict"):
            return self.by_id(fn)
        opts = {k: v for k, v in info._asdict().items()
                if k not in ("fun_sourceinfo", "fun_signature")}
        return _node("jit", [self.walk(wrapped), _atom(repr(sorted(opts.items())))])

    def container(self, obj) -> bytes:
        """Subclasses of the builtin containers (namedtuple, OrderedDict, defaultdict...)."""
        if isinstance(obj, dict):
            content = self.seq(x for kv in obj.items() for x in kv)
        elif isinstance(obj, (set, frozenset)):
            # iteration order follows string hashing, which changes between processes
            content = self.seq(sorted(obj, key=lambda x: (type(x).__qualname__, repr(x))))
        else:
            content = self.seq(obj)
        extra = [self.walk(getattr(obj, "default_factory", None)), self.walk(_vars(obj))]
        return _node("container", [self.type_(type(obj)), _node("items", content), *extra])

    def dataclass(self, obj) -> bytes:
        parts = [self.type_(type(obj))]
        names = set()
        for f in dataclasses.fields(obj):
            names.add(f.name)
            parts.append(_atom(f.name))
            parts.append(self.walk(getattr(obj, f.name, _MISSING)))
        extra = {k: v for k, v in _vars(obj).items() if k not in names}
        if extra:
            parts.append(self.walk(extra))
        return _node("dataclass", parts)

    def reduced(self, obj) -> bytes:
        """Any other object, through its pickle reduction (raises: id fallback)."""
        rv = obj.__reduce_ex__(4)
        if isinstance(rv, str):  # a module-level global, by name
            return _node("global", [self.type_(type(obj)), _atom(rv)])
        rv = list(rv) + [None] * (6 - len(rv))
        func, args, state, items, dictitems = rv[:5]
        if items is not None:
            items = list(items)
        if dictitems is not None:
            dictitems = list(dictitems)
        parts = [self.type_(type(obj))]
        if func is _NEWOBJ and args and args[0] is type(obj):
            parts.append(self.walk(tuple(args[1:])))
        else:
            parts += [self.walk(func), self.walk(args)]
        parts += [self.walk(state), self.walk(items), self.walk(dictitems), self.walk(rv[5])]
        return _node("object", parts)


def _vars(obj) -> dict:
    d = getattr(obj, "__dict__", None)
    return d if isinstance(d, dict) else {}

