"""What the first result costs: each program ped_jax compiles, next to the bare Jacobian.

For every program a user compiles -- the single estimate (coupled, and the default
decoupled -> coupled schedule), the filter error method, a batch -- it measures, in
one process with the compile cache off:

- the first call's wall time, and JAX's own split of it (``jax.monitoring``): tracing,
  lowering to StableHLO and XLA's compile, summed over the programs the call compiled;
- the warm call (median of repeats);
- the main program's size: StableHLO lines, and the model evaluations it holds, counted
  twice: the ``sine`` ops (for models with trigonometry) and the calls of ``state_fn``
  and ``output_fn`` while it is traced (a wrapped model counts them);

each beside the bare ``jit(jacfwd(residual))`` of the same model through the same RK4
scan, compiled in the same process: the yardstick (``ped_jax._seam.bare_jacobian``).
A throw-away program is compiled first, so that JAX's own first-compile costs fall on
neither side.

Cases: the HFB-320 record (``$PED_JAX_HFB320``; 601 samples, 11 derivatives) and the
paper-like nonlinear longitudinal model (benchmarks/models.py); ``--quick``: the 2-state
short period with ``sin(alpha)`` (120 samples, a batch of 4), the cheapest to compile.

    python benchmarks/compile_cost.py            # full run
    python benchmarks/compile_cost.py --quick    # smoke run (CI): the short period

Prints a table and writes benchmarks/results/compile_cost.json (``--quick``:
compile_cost_quick.json).
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import time

import _common as C  # noqa: I001  (puts the repository on sys.path)
import jax
import numpy as np

import models as BM
import ped_jax as pj
from ped_jax import _seam

_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
           "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
           "/jax/core/compile/backend_compile_duration": "compile"}


class _Clock:
    """JAX's compile-time events, by program (``fun_name``), while a block runs."""

    def __init__(self):
        self.log = None
        jax.monitoring.register_event_duration_secs_listener(self._hear)

    def _hear(self, event, duration, **kw):
        if self.log is not None and event in _EVENTS:
            name = re.sub(r"^jit\((.*)\)$", r"\1", kw.get("fun_name", "?"))  # trace: f; lower, compile: jit(f)
            self.log.append((_EVENTS[event], name, float(duration)))

    def measure(self, fn):
        """``fn()``'s wall time, its result, and the trace / lower / compile seconds of the
        programs it compiled (trace: of those compiled, so nested traces count once)."""
        self.log = []
        t = time.perf_counter()
        out = _done(fn())
        wall = time.perf_counter() - t
        log, self.log = self.log, None
        compiled = {name for kind, name, _ in log if kind == "compile"}
        split = {k: sum(d for kind, name, d in log if kind == k and (k != "trace" or name in compiled))
                 for k in ("trace", "lower", "compile")}
        return wall, out, {**split, "programs": sorted(compiled)}


def _counted(model: pj.Model, tag: str):
    """The model with its equations counted at each call (a trace-time count: one call is
    one copy of the equations in the program), under a key of its own."""
    calls = collections.Counter()

    def count(name, fn):
        def counted(x, u, p):
            calls[name] += 1
            return fn(x, u, p)
        return counted

    m = pj.Model(model.states, model.inputs, model.outputs, count("state_fn", model.state_fn),
                 count("output_fn", model.output_fn), model.parameters, model.measured_states,
                 model.state_limits, name=model.name, key=("compile_cost", tag))
    return m, calls


def _size(text: str) -> dict:
    return {"stablehlo_lines": text.count("\n"), "sines": len(re.findall(r"stablehlo\.sine\b", text))}


def _done(out):
    """``out``, its device arrays finished (results are on the host already)."""
    if not isinstance(out, (pj.EstimationResult, list)):
        jax.block_until_ready(out)
    return out


def _warm(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        _done(fn())
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def _row(clock, calls, name, first, warm_fn, repeats, text=None):
    calls.clear()
    wall, out, split = clock.measure(first)
    traced = dict(calls)
    warm = _warm(warm_fn, repeats)
    row = {"program": name, "first_call_s": wall, **split, "compile_s_total": split["trace"] + split["lower"]
           + split["compile"], "warm_s": warm, "state_fn_calls": traced.get("state_fn", 0),
           "output_fn_calls": traced.get("output_fn", 0)}
    if text is not None:
        row.update(_size(text()))
    return row, out


def _case(clock, title, model, man, kw, batch, quick):
    model, calls = _counted(model, title)
    repeats = 3 if quick else 10
    prep = _seam.prepare_problem(model, [man], **{k: v for k, v in kw.items() if k == "start"})
    bare, args = _seam.bare_jacobian(prep)
    rows = []
    row, _ = _row(clock, calls, "bare jit(jacfwd(residual))", lambda: bare(*args), lambda: bare(*args), repeats,
                  lambda: bare.lower(*args).as_text())
    rows.append(row)
    for label, sched in (("estimate, coupled GN", [("coupled", 30)]),
                         ("estimate, decoupled → coupled (default)", None)):
        p = _seam.prepare_problem(model, [man], schedule=sched, **kw)
        prog, pargs = _seam.estimation_program(p)
        row, r = _row(clock, calls, label, lambda: pj.estimate(model, man, schedule=sched, **kw),
                      lambda: pj.estimate(model, man, schedule=sched, **kw), repeats,
                      lambda: prog.lower(*pargs).lowered.as_text())
        row.update(status=r.status.value, iterations=r.iterations)
        rows.append(row)
    row, r = _row(clock, calls, "filter error method", lambda: pj.estimate_fem(model, man, **kw),
                  lambda: pj.estimate_fem(model, man, **kw), 1 if quick else 3)
    row.update(status=r.status.value, iterations=r.iterations)
    rows.append(row)
    if batch:
        noisy = next((f for head, f in (("paper", BM.longitudinal_maneuver), ("short", BM.short_period_maneuver))
                      if title.startswith(head)), None)
        ms = [noisy(n=man.n_samples, seed=s) for s in range(batch)] if noisy else [man] * batch
        row, rs = _row(clock, calls, f"batch of {batch}", lambda: pj.estimate_batch(model, ms, **kw),
                       lambda: pj.estimate_batch(model, ms, **kw), 1 if quick else 3)
        row.update(status=collections.Counter(r.status.value for r in rs))
        rows.append(row)
    base = rows[0]
    for row in rows[1:]:
        row["ratio_to_bare"] = {k: C.ratio(row.get(k), base.get(k)) for k in
                                ("first_call_s", "compile_s_total", "stablehlo_lines", "sines", "state_fn_calls")}
    return {"title": title, "samples": man.n_samples, "rows": rows}


def _cases(quick: bool):
    if quick:  # the cheapest model with trigonometry (2 states, one sin(alpha)); data built in NumPy
        return [("short period with sin(alpha), 2 states", BM.short_period_model(), BM.short_period_maneuver(n=120),
                 {"start": BM.short_period_start()}, 4)]
    out = [("paper-like nonlinear longitudinal model", BM.longitudinal_model(),
            BM.longitudinal_maneuver(n=BM.N_PAPER), {"start": BM.longitudinal_start()}, 256)]
    record = os.environ.get("PED_JAX_HFB320")
    if record and not quick:
        from ped_jax.models import hfb320
        out.insert(0, ("HFB-320 record", hfb320.model(), hfb320.load_record(record), {}, 0))
    return out


def _run(quick: bool) -> dict:
    clock = _Clock()
    clock.measure(lambda: jax.jit(lambda x: x * 2.0 + 1.0)(np.ones(3)))  # JAX's own first-compile costs
    return {"machine": C.machine(), "cases": [_case(clock, *c, quick) for c in _cases(quick)]}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: small problems, few repeats")
    ap.add_argument("--out", default=None, help="folder for the JSON (default benchmarks/results)")
    args = ap.parse_args(argv)
    with C.compile_cache_off():  # every program compiles here: the cold cost is what is measured
        report = _run(args.quick)
    _print(report)
    path = C.write_json("compile_cost_quick.json" if args.quick else "compile_cost.json", report, args.out)
    print(f"\nwritten: {path}")
    return report


def _print(report: dict) -> None:
    print(f"Compile cost of the first result (compile cache off)\n{C.machine_line(report['machine'])}")
    headers = ["program", "first call s", "trace s", "lower s", "XLA compile s", "warm ms", "StableHLO lines",
               "sines", "state_fn calls", "× bare: first call", "× bare: lines", "× bare: sines"]
    for case in report["cases"]:
        print(f"\n{case['title']} ({case['samples']} samples)\n")
        rows = []
        for r in case["rows"]:
            q = r.get("ratio_to_bare", {})
            rows.append([r["program"], C.sec(r["first_call_s"]), C.sec(r["trace"]), C.sec(r["lower"]),
                         C.sec(r["compile"]), C.ms(r["warm_s"]), r.get("stablehlo_lines", "—"), r.get("sines", "—"),
                         r["state_fn_calls"], C.rfmt(q.get("first_call_s")), C.rfmt(q.get("stablehlo_lines")),
                         C.rfmt(q.get("sines"))])
        print(C.markdown_table(headers, rows))


if __name__ == "__main__":
    main()
