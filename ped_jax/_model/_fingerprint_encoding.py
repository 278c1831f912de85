"""The bytes of a structural fingerprint (:mod:`ped_jax._model._fingerprint`): atoms and
composite nodes, the names of library objects, and code objects (cached: they are immutable)."""

from __future__ import annotations

import dis
import hashlib
import sys
import types
import weakref

#: Top-level packages whose module-level functions, classes and objects are
#: recorded by name (``module.qualname``) instead of being walked.
LIBRARY_ROOTS = frozenset(sys.stdlib_module_names) - {"__main__"} | {
    "builtins", "jax", "jaxlib", "numpy", "equinox", "optimistix", "lineax",
    "diffrax", "optax", "scipy", "jaxtyping", "ml_dtypes", "opt_einsum",
    "typing_extensions", "matplotlib", "pandas",
}

# This package's fingerprint modules are recorded by name too (a hook calling fingerprint()
# would otherwise walk their caches).
OWN_MODULES = frozenset({"ped_jax._model._fingerprint", __name__})

_ATOMS = (type(None), bool, int, float, complex, str, bytes, type(Ellipsis), type(NotImplemented))

_MISSING = object()


# -- encoding ------------------------------------------------------------------------
# Every item encodes to self-delimiting bytes: a kind letter, the payload length and
# the payload.  A composite node's payload is the sha256 of its children's encodings.


def _item(kind: bytes, payload: bytes) -> bytes:
    return b"%s%d:%s" % (kind, len(payload), payload)


def _atom(obj) -> bytes:
    t = type(obj)
    if t is str:
        return _item(b"s", obj.encode("utf-8", "surrogatepass"))
    if t is bytes:
        return _item(b"b", obj)
    return _item(t.__name__.encode(), repr(obj).encode())


def _node(tag: str, parts) -> bytes:
    h = hashlib.sha256(tag.encode())
    for p in parts:
        h.update(p)
    return _item(b"#", h.digest())


def _library_name(obj, roots=LIBRARY_ROOTS):
    """(module, qualname) if ``obj`` is a library object found again by that name."""
    try:
        mod = getattr(obj, "__module__", None)
        qn = getattr(obj, "__qualname__", None)
        if not isinstance(qn, str):
            qn = getattr(obj, "__name__", None)
        if not (isinstance(mod, str) and isinstance(qn, str)) or "<" in qn:
            return None
        if mod.partition(".")[0] not in roots and mod not in OWN_MODULES:
            return None
        o = sys.modules.get(mod)
        for part in qn.split("."):
            o = getattr(o, part, _MISSING)
            if o is _MISSING:
                return None
        return (mod, qn) if o is obj else None
    except Exception:
        return None


def _is_library_module(m) -> bool:
    return getattr(m, "__name__", "").partition(".")[0] in LIBRARY_ROOTS


# -- code objects (immutable: cached across calls) --------------------------------------

# id(code) -> (weakref to the code, encoding, global refs); entries leave with the code.
_CODE_CACHE: dict[int, tuple] = {}
_LOADS = frozenset({"LOAD_GLOBAL", "LOAD_NAME"})
_ATTRS = frozenset({"LOAD_ATTR", "LOAD_METHOD"})


def _code_info(code: types.CodeType):
    """(encoding of the code, {global name: set of attribute chains read from it})."""
    hit = _CODE_CACHE.get(id(code))
    if hit is not None and hit[0]() is code:
        return hit[1], hit[2]
    refs: dict[str, set] = {}
    ins = list(dis.get_instructions(code))
    for i, op in enumerate(ins):
        if op.opname in _LOADS and isinstance(op.argval, str):
            chain = []
            for nxt in ins[i + 1:]:
                if nxt.opname not in _ATTRS or not isinstance(nxt.argval, str):
                    break
                chain.append(nxt.argval)
            refs.setdefault(op.argval, set()).add(tuple(chain))
    consts = []
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            enc, sub = _code_info(c)
            consts.append(enc)
            for k, v in sub.items():
                refs.setdefault(k, set()).update(v)
        else:
            consts.append(_const(c))
    parts = [
        _atom(getattr(code, "co_qualname", code.co_name)),
        _atom((code.co_argcount, code.co_posonlyargcount, code.co_kwonlyargcount,
               code.co_nlocals, code.co_flags)),
        _atom(code.co_code),
        _node("consts", consts),
        _atom(code.co_names), _atom(code.co_varnames),
        _atom(code.co_freevars), _atom(code.co_cellvars),
        _atom(getattr(code, "co_exceptiontable", b"")),
    ]
    enc = _node("code", parts)
    key = id(code)
    _CODE_CACHE[key] = (weakref.ref(code, lambda _, k=key: _CODE_CACHE.pop(k, None)), enc, refs)
    return enc, refs


def _const(c) -> bytes:
    """Code constants: atoms, tuples/frozensets of constants (all immutable)."""
    if type(c) in _ATOMS:
        return _atom(c)
    if isinstance(c, tuple):
        return _node("tuple", [_const(x) for x in c])
    if isinstance(c, frozenset):  # only membership tests: order-free
        return _node("frozenset", sorted(_const(x) for x in c))
    return _item(b"c", repr(c).encode())  # pragma: no cover
