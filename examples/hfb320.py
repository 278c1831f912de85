"""HFB-320 Hansa Jet: output-error estimation on a real flight test record.

    python examples/hfb320.py [PATH] [--out DIR] [--cold {default,all,none}] [--quiet]

PATH is the record ``hfb320_1_10.asc`` (default: ``$PED_JAX_HFB320``).  The
nonlinear longitudinal model (4 states, 2 inputs, 7 outputs, 11 derivatives) is
``ped_jax.models.hfb320``; the initial state is known and passed through
``Maneuver(initial_state=...)``.

It estimates with Gauss-Newton and with Levenberg-Marquardt, each with two
schedules: coupled from the start, and decoupled for 4 iterations then coupled
(the default schedule, every state being measured).  It prints the estimates, CR
standard deviations, relative std, the correlations above 0.9, the iterations
and det R; the wall times warm (a second call in this process, compiled) and
cold (a fresh Python process, import and compile included, timed from outside);
and it saves the report plots into DIR (default ``./hfb320_results``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(REPO))

import ped_jax as pj  # noqa: E402
from ped_jax.models import hfb320  # noqa: E402

METHODS = {"GN": "gauss-newton", "LM": "levenberg-marquardt"}
SCHEDULES = {
    "coupled": [("coupled", 30)],
    "decoupled->coupled": [("decoupled", 4), ("coupled", 30)],
}
MAIN = ("GN", "decoupled->coupled")


def _estimate(model, maneuver, method: str, schedule: str):
    return pj.estimate(model, maneuver, schedule=SCHEDULES[schedule], method=METHODS[method])


def _child(path: str, method: str, schedule: str) -> None:
    """One estimate in this (fresh) process; print its timings as JSON."""
    t0 = time.perf_counter()
    maneuver = hfb320.load_record(path)
    model = hfb320.model()
    t1 = time.perf_counter()
    r = _estimate(model, maneuver, method, schedule)
    t2 = time.perf_counter()
    print(json.dumps({"load_s": t1 - t0, "estimate_s": t2 - t1, "iterations": r.iterations,
                      "status": r.status.value}))


def _cold(path: str, method: str, schedule: str) -> dict:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    cmd = [sys.executable, str(Path(__file__).resolve()), path, "--child", method, schedule]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"cold run {method} {schedule} failed:\n{proc.stderr[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"process_s": wall, **out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("path", nargs="?", default=None, help=f"the record (default: ${hfb320.ENV})")
    ap.add_argument("--out", default="hfb320_results", help="plot folder (default ./hfb320_results)")
    ap.add_argument("--cold", choices=("default", "all", "none"), default="default",
                    help="cold timings in fresh processes: the default schedule with GN and LM "
                         "(default), every run, or none")
    ap.add_argument("--quiet", action="store_true", help="no per-iteration progress")
    ap.add_argument("--child", nargs=2, metavar=("METHOD", "SCHEDULE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    path = args.path or os.environ.get(hfb320.ENV)
    if not path:
        print(f"give the record's path as an argument or set {hfb320.ENV}", file=sys.stderr)
        return 2
    if not Path(path).is_file():
        print(f"record {path!r} not found", file=sys.stderr)
        return 2
    if args.child:
        _child(path, *args.child)
        return 0

    logging.basicConfig(level=logging.WARNING, format="%(message)s", stream=sys.stdout)
    if not args.quiet:
        logging.getLogger("ped_jax").setLevel(logging.INFO)
    maneuver = hfb320.load_record(path)
    model = hfb320.model()
    print(f"{maneuver}\nknown initial state: {maneuver.initial_state}\n")

    runs, times = {}, {}
    for m in METHODS:
        for s in SCHEDULES:
            print(f"-- {m} {s}")
            t0 = time.perf_counter()
            r = _estimate(model, maneuver, m, s)
            t1 = time.perf_counter()
            logging.getLogger("ped_jax").disabled = True  # the warm repeat prints nothing
            r2 = _estimate(model, maneuver, m, s)
            logging.getLogger("ped_jax").disabled = False
            t2 = time.perf_counter()
            assert r2.params == r.params
            runs[m, s], times[m, s] = r, {"first_s": t1 - t0, "warm_s": t2 - t1}
    decoupled = pj.estimate(model, maneuver, schedule=[("decoupled", 30)])

    main_r = runs[MAIN]
    print("\n" + "=" * 78)
    print(f"HFB-320, {MAIN[0]}, schedule {MAIN[1]}\n")
    print(main_r.summary())
    names = main_r.free
    print(f"\n{'parameter':<10}{'estimate':>13}{'CR std':>12}{'rel std %':>11}")
    for n in names:
        print(f"{n:<10}{main_r.params[n]:>13.6g}{main_r.std[n]:>12.4g}{main_r.rel_std_pct[n]:>11.3g}")
    hc = main_r.high_correlations
    print("\ncorrelations |rho| > 0.9: " + (", ".join(f"{a}/{b} {r:+.3f}" for a, b, r in hc) or "none"))
    print(f"iterations {main_r.iterations}, final det R {main_r.det_R:.6g}, cost {main_r.cost:.8g}")

    cold = {}
    wanted = [] if args.cold == "none" else [(m, MAIN[1]) for m in METHODS] if args.cold == "default" \
        else list(runs)
    for key in wanted:
        print(f"cold run {key[0]} {key[1]} in a fresh process ...", flush=True)
        cold[key] = _cold(path, *key)

    print("\n" + "=" * 78)
    print("all runs (max |Δ| against the main run in CR std; times: wall clock, this machine)\n")
    head = (f"{'method':<7}{'schedule':<20}{'status':<11}{'iter':>5}{'det R':>12}{'max Δ/σ':>9}"
            f"{'first':>8}{'warm':>8}{'cold proc':>10}{'(estim.)':>9}")
    print(head + "\n" + "-" * len(head))
    for key, r in runs.items():
        dev = max(abs(r.params[n] - main_r.params[n]) / main_r.std[n] for n in names)
        c = cold.get(key)
        ctext = f"{c['process_s']:>9.1f}s{c['estimate_s']:>8.1f}s" if c else f"{'-':>10}{'-':>9}"
        print(f"{key[0]:<7}{key[1]:<20}{r.status.value:<11}{r.iterations:>5}{r.det_R:>12.4e}{dev:>9.2g}"
              f"{times[key]['first_s']:>7.1f}s{times[key]['warm_s']:>7.2f}s{ctext}")
    dev = max(abs(decoupled.params[n] - main_r.params[n]) / main_r.std[n] for n in names)
    print(f"{'GN':<7}{'decoupled only':<20}{decoupled.status.value:<11}{decoupled.iterations:>5}"
          f"{decoupled.det_R:>12.4e}{dev:>9.2g}   (decoupled det R is not comparable: "
          "other model outputs)")
    print("first = first call in this process (compile included); warm = the same call again; "
          "cold proc = a fresh\nprocess from outside (Python start, import, load, compile, estimate); "
          "(estim.) = its estimate call")

    from ped_jax import plot

    out = Path(args.out)
    sim = pj.simulate(model, maneuver, params=decoupled.params)  # decoupled estimates, coupled
    paths = plot.report(main_r, maneuver, out, extra={
        "coupled from the start": runs["GN", "coupled"],
        "decoupled only (decoupled sim)": decoupled,
        "decoupled estimates, coupled sim": sim,
    })
    paths.append(out / "convergence_vs_start.png")
    plot.convergence(main_r, reference=hfb320.START, path=paths[-1],
                     title="HFB-320: estimates as % offset from the customary start values")
    paths.append(out / "compare_gn_lm.png")
    plot.compare({"GN": main_r, "LM": runs["LM", MAIN[1]]}, maneuver, path=paths[-1],
                 title="HFB-320: Gauss-Newton against Levenberg-Marquardt (decoupled -> coupled)")
    print("\nplots: " + ", ".join(str(p) for p in paths))
    return 0 if main_r.converged else 1


if __name__ == "__main__":
    raise SystemExit(main())
