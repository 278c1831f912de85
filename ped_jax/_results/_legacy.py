"""Result documents written by earlier versions: the per-maneuver names of before, renamed on reading.

A state's equation bias was ``bias_<state>_dot`` until issue 27; it is ``dot_bias_<state>``
now, so that it can never have the name of an output's bias ``bias_<output>``
(:mod:`ped_jax._oem._per_maneuver`).  :func:`renamed` gives a document the new names before
:meth:`ped_jax.EstimationResult.from_json` checks and reads it.

A per-maneuver name ``bias_<rest>`` whose ``<rest>`` is no output of the document cannot be an
output's bias; if ``<rest>`` ends in ``_dot`` it is the old name of a state's bias, and becomes
``dot_bias_<state>``.  Documents written with the new names have no such name (every
``bias_<rest>`` there is an output's), so reading one changes nothing.  One case the old names
cannot tell apart: a model with an output ``<state>_dot`` whose state, not that output, was
biased.  The document names neither the states nor which outputs were biased, and its
``bias_<state>_dot`` is read as the output's bias, its name then and now.
"""

from __future__ import annotations

import re


def renamed(d: dict) -> dict:
    """``d`` with the old names of state biases replaced (``d`` itself if it has none)."""
    outputs = d.get("outputs")
    per = d.get("maneuver_params")
    if not isinstance(outputs, list) or not isinstance(per, dict):
        return d  # malformed: the checks say what is wrong
    old = {n for vals in per.values() if isinstance(vals, dict) for n in vals}
    names = {n: f"dot_bias_{n[5:-4]}" for n in old if _old_state_bias(n, outputs)}
    if not names:
        return d

    def plain(n):
        return names.get(n, n)

    def qualified(q):
        if not isinstance(q, str) or "[" not in q:
            return q
        base, rest = q.split("[", 1)
        return f"{names.get(base, base)}[{rest}"

    d = dict(d)
    for key in ("maneuver_params", "maneuver_start", "maneuver_std", "maneuver_std_corrected"):
        if isinstance(d.get(key), dict):
            d[key] = {m: _keys(v, plain) for m, v in d[key].items()}
    for key in ("std_missing", "cr_removed", "on_bounds"):
        if key in d:
            d[key] = _keys(d[key], qualified)
    if isinstance(d.get("maneuver_free"), list):
        d["maneuver_free"] = [qualified(q) for q in d["maneuver_free"]]
    if isinstance(d.get("history"), dict) and "maneuver_params" in d["history"]:
        d["history"] = {**d["history"], "maneuver_params": _keys(d["history"]["maneuver_params"], qualified)}
    for key in ("message", "fallback"):
        if isinstance(d.get(key), str):
            for n, new in names.items():
                d[key] = re.sub(rf"(?<!\w){re.escape(n)}(?=\[)", new, d[key])
    return d


def _old_state_bias(name: str, outputs: list) -> bool:
    return name.startswith("bias_") and name.endswith("_dot") and len(name) > 9 and name[5:] not in outputs


def _keys(m, rename):
    return {rename(k): v for k, v in m.items()} if isinstance(m, dict) else m
