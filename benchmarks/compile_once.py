"""Compile once per model: cold and cached processes, compile counts, warm solves.

What research code pays for the compiled program, measured on the HFB-320 record
(``$PED_JAX_HFB320``; 601 samples, 4 states, 11 free derivatives) or, without it,
on the paper-like nonlinear longitudinal model (benchmarks/models.py):

- a fresh Python process with an empty persistent cache (import, load, compile,
  solve), coupled Gauss-Newton, timed from outside; then a second process that
  loads the programs from the cache the first one wrote;
- in one process: the compile of the whole default schedule (first call minus a
  warm one), programs traced for a rebuilt identical model, new start values,
  ``with_parameters``, the first coupled-only schedule (its own program: no KO path)
  and every other schedule after those, and the warm coupled GN solve (a model
  rebuilt for every call).

    python benchmarks/compile_once.py            # full run
    python benchmarks/compile_once.py --quick    # smoke run (CI): a 2-state linear short period

Prints a table and writes benchmarks/results/compile_once.json (``--quick``:
compile_once_quick.json).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import _common as C  # noqa: I001  (puts the repository on sys.path)
import numpy as np

import models as BM
import ped_jax as pj
from ped_jax._seam import trace_counts

SCHEDULES = {
    "coupled": [("coupled", 30)],
    "default": None,
    "q decoupled": [("decoupled", 4), ("q decoupled", 30)],
    "decoupled, q decoupled, coupled": [("decoupled", 3), ("q decoupled", 5), ("coupled", 30)],
}
TARGETS = {"fresh_process_s": 5.0, "cached_process_s": 3.0, "default_schedule_compile_s": 2.0,
           "warm_coupled_gn_s": 0.040}


def _problem(quick: bool):
    record = os.environ.get("PED_JAX_HFB320")
    if quick:  # the smallest programs (2 states, linear), data built in NumPy: the processes stay cheap
        return ("short period (linear alpha, q; 5 derivatives), 100 samples",
                lambda: BM.short_period_model(key="compile_once", linear=True),  # its own programs: traces counted
                lambda: BM.short_period_maneuver(n=100, linear=True), {"start": BM.short_period_start()})
    if record:
        from ped_jax.models import hfb320
        return "HFB-320 record", hfb320.model, lambda: hfb320.load_record(record), {}
    return ("paper-like nonlinear model, 600 samples", BM.longitudinal_model,
            lambda: BM.longitudinal_maneuver(n=600), {"start": BM.longitudinal_start()})


_CHILD = """
import sys, time, json
t0 = time.perf_counter()
sys.path[:0] = [{bench!r}, {root!r}]
import compile_once as P
import ped_jax as pj
model, man, kw = P.get({quick!r})
t1 = time.perf_counter()
r = pj.estimate(model, man, schedule=[("coupled", 30)], **kw)
t2 = time.perf_counter()
print(json.dumps(dict(import_load_s=t1 - t0, estimate_s=t2 - t1, status=r.status.value)))
"""


def _process(cache: str, quick: bool) -> dict:
    """One fresh process: wall time from outside, and its own split."""
    env = {**os.environ, "PED_JAX_CACHE_DIR": cache}
    code = _CHILD.format(bench=str(C.HERE), root=str(C.ROOT), quick=quick)
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t
    if out.returncode:
        raise RuntimeError(out.stderr[-2000:])
    return {"wall_s": wall, **json.loads(out.stdout.strip().splitlines()[-1])}


def get(quick: bool):
    """The problem, built in a child process."""
    _, model, load, kw = _problem(quick)
    return model(), load(), kw


def _in_process(quick: bool) -> dict:
    with C.compile_cache_off():  # compile here: the persistent cache is measured by the processes above
        return _in_process_uncached(quick)


def _in_process_uncached(quick: bool) -> dict:
    _, build, load, kw = _problem(quick)
    man = load()
    traces = lambda: trace_counts()["solve"]  # noqa: E731
    t = time.perf_counter()
    r0 = pj.estimate(build(), man, **kw)
    first = time.perf_counter() - t
    t = time.perf_counter()
    pj.estimate(build(), man, **kw)
    warm_default = time.perf_counter() - t
    n = traces()
    counts = {}
    pj.estimate(build(), man, **kw)
    counts["rebuilt identical model"] = traces() - n
    start = {k: 1.1 * v for k, v in r0.estimates.items()}
    pj.estimate(build(), man, **{**kw, "start": start})
    counts["new start values"] = traces() - n - counts["rebuilt identical model"]
    m = build()
    pj.estimate(m.with_parameters({k: 0.9 * v for k, v in r0.estimates.items()}), man, **kw)
    counts["with_parameters"] = traces() - n - sum(counts.values())
    before = traces()  # a schedule that is coupled throughout has a program of its own (no KO path)
    pj.estimate(build(), man, schedule=SCHEDULES["coupled"], **kw)
    counts["first coupled-only schedule"] = traces() - before
    before = traces()
    for sched in SCHEDULES.values():
        pj.estimate(build(), man, schedule=sched, **kw)
    counts["every other schedule"] = traces() - before
    before = traces()
    pj.estimate(build(), man, schedule=SCHEDULES["coupled"], method="levenberg-marquardt", **kw)
    counts["first Levenberg-Marquardt"] = traces() - before
    warm = []
    for _ in range(3 if quick else 15):
        t = time.perf_counter()
        r = pj.estimate(build(), man, schedule=SCHEDULES["coupled"], **kw)
        warm.append(time.perf_counter() - t)
    return {"default_schedule_first_call_s": first, "default_schedule_warm_s": warm_default,
            "default_schedule_compile_s": max(first - warm_default, 0.0), "programs_traced": counts,
            "warm_coupled_gn_s": float(np.median(warm)), "warm_coupled_gn_iterations": r.iterations,
            "warm_coupled_gn_status": r.status.value}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: small problem, few repeats")
    ap.add_argument("--out", default=None, help="folder for the JSON (default benchmarks/results)")
    args = ap.parse_args(argv)
    title = _problem(args.quick)[0]
    with tempfile.TemporaryDirectory() as cache:
        fresh = _process(cache, args.quick)
        cached = _process(cache, args.quick)
    report = {"machine": C.machine(), "problem": title, "fresh_process": fresh, "cached_process": cached,
              **_in_process(args.quick), "targets": TARGETS}
    _print(report)
    path = C.write_json("compile_once_quick.json" if args.quick else "compile_once.json", report, args.out)
    print(f"\nwritten: {path}")
    return report


def _print(r: dict) -> None:
    print(f"Compile once per model — {r['problem']}\n{C.machine_line(r['machine'])}\n")
    rows = [
        ["fresh process, empty cache (import, load, compile, coupled GN)", C.sec(r["fresh_process"]["wall_s"]),
         f"≤ {TARGETS['fresh_process_s']:.0f} s"],
        ["second process, persistent cache", C.sec(r["cached_process"]["wall_s"]),
         f"≤ {TARGETS['cached_process_s']:.0f} s"],
        ["compile of the default schedule (first call − warm call)", C.sec(r["default_schedule_compile_s"]),
         f"≤ {TARGETS['default_schedule_compile_s']:.0f} s"],
        ["warm coupled GN, model rebuilt each call", f"{C.ms(r['warm_coupled_gn_s'])} ms "
         f"({r['warm_coupled_gn_iterations']} iterations)", f"≤ {1e3 * TARGETS['warm_coupled_gn_s']:.0f} ms"],
    ]
    rows += [[f"programs traced: {k}", str(v), "1" if k.startswith("first") else "0"]
             for k, v in r["programs_traced"].items()]
    print(C.markdown_table(["measure", "figure", "target"], rows))


if __name__ == "__main__":
    main()
