"""Does a decoupled iteration cost about half a coupled one (the paper's CPU claim)?

Two cases, side by side in one process, medians over interleaved repeats after a
warm-up:

- ``paper``: the paper-like nonlinear longitudinal model (4 states, 6 free
  derivatives, 236 samples at 0.0125 s);
- ``sixdof``: a linearised 6-DoF model (12 states, 33 free derivatives, 4 maneuvers
  of 1250 samples: 5000 samples).

For the completely coupled and the completely decoupled equations: the weighted
Jacobian as the OEM iteration forms it, dense (``jax.jacfwd`` through the scan) and
structured (the sensitivity equations, vectorised over time), and the time per
OEM iteration of ``ped_jax.estimate`` (warm; total time over the iterations run).
The ratios compare decoupled against coupled, each with the faster Jacobian.

    python benchmarks/decoupling_cost.py            # full run
    python benchmarks/decoupling_cost.py --quick    # smoke run (CI): a stable 3-state linear fighter

Prints a table and writes benchmarks/results/decoupling_cost.json
(``--quick``: decoupling_cost_quick.json).
"""

from __future__ import annotations

import argparse
import time

import _common as C  # noqa: I001  (puts the repository on sys.path)
import numpy as np

import models as BM
import ped_jax as pj

COUPLINGS = ("coupled", "decoupled")
JACOBIANS = ("dense", "structured")
TARGETS = {"paper": {"jacobian": 0.5, "iteration": 0.6}, "sixdof": {"iteration": 0.5}}


def _cases(quick: bool):
    if quick:  # the fighter's programs, which coupled_vs_decoupled's quick run compiles (structured)
        return {"stable_fighter": dict(
            title="stable fighter (the fighter's linear alpha, q, theta equations, Ma < 0), 5 free, 236 samples",
            model=BM.stable_fighter_model(), maneuvers=[BM.stable_fighter_maneuver()],
            start=BM.stable_fighter_start())}
    return {
        "paper": dict(title=f"paper-like nonlinear longitudinal, 4 states, 6 free, {BM.N_PAPER} samples",
                      model=BM.longitudinal_model(), maneuvers=[BM.longitudinal_maneuver(n=BM.N_PAPER)],
                      start=BM.longitudinal_start()),
        "sixdof": dict(title="linearised 6-DoF, 12 states, 33 free, 4 x 1250 samples",
                       model=BM.sixdof_model(), maneuvers=BM.sixdof_maneuvers(4, 1250),
                       start=BM.sixdof_start(0.05)),  # near enough for coupled to converge
    }


def _iteration_time(case, coupling, jacobian, repeats):
    """Warm seconds per OEM iteration (GN; every evaluation counted)."""
    kw = dict(start=case["start"], schedule=[(coupling, 6)], jacobian=jacobian, rtol=1e-14)
    r = pj.estimate(case["model"], case["maneuvers"], **kw)  # compile
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        r = pj.estimate(case["model"], case["maneuvers"], **kw)
        times.append(time.perf_counter() - t)
    return float(np.median(times)) / max(len(r.history), 1), r


def run_case(case, repeats):
    timer = C.Interleaved()
    probs = {c: C.Problem(case["model"], case["maneuvers"], case["start"], c) for c in COUPLINGS}
    for c, prob in probs.items():
        for j in JACOBIANS:
            timer.add(f"{c}/{j}", lambda prob=prob, j=j: prob.call(f"jacobian_{j}"))
    timer.run(repeats)
    out = {}
    for c in COUPLINGS:
        out[c] = {}
        for j in JACOBIANS:
            it, r = _iteration_time(case, c, j, max(repeats // 2, 1))
            out[c][j] = {"jacobian_s": timer.median(f"{c}/{j}"), "iteration_s": it,
                         "compile_s": timer.compile_time(f"{c}/{j}"), "status": r.status.value,
                         "iterations": r.iterations, "estimates": r.estimates}
    best = {c: {k: min(out[c][j][k] for j in JACOBIANS) for k in ("jacobian_s", "iteration_s")} for c in COUPLINGS}
    ratios = {f"decoupled_over_coupled_{k[:-2]}": C.ratio(best["decoupled"][k], best["coupled"][k])
              for k in ("jacobian_s", "iteration_s")}
    return {"title": case["title"], "timings": out, "best": best, "ratios": ratios}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: small sizes, few repeats")
    ap.add_argument("--out", default=None, help="folder for the JSON (default benchmarks/results)")
    args = ap.parse_args(argv)
    repeats = 3 if args.quick else 15
    report = {"machine": C.machine(), "targets": TARGETS,
              "cases": {k: run_case(c, repeats) for k, c in _cases(args.quick).items()}}
    _print(report)
    path = C.write_json("decoupling_cost_quick.json" if args.quick else "decoupling_cost.json", report, args.out)
    print(f"\nwritten: {path}")
    return report


def _print(report):
    print(C.machine_line(report["machine"]))
    for key, case in report["cases"].items():
        print(f"\n{case['title']}\n")
        rows = []
        for c in COUPLINGS:
            for j in JACOBIANS:
                t = case["timings"][c][j]
                rows.append([c, j, C.ms(t["jacobian_s"]), C.ms(t["iteration_s"]), f"{t['iterations']} ({t['status']})"])
        print(C.markdown_table(["coupling", "Jacobian", "Jacobian [ms]", "per iteration [ms]", "iterations"], rows))
        rat, tg = case["ratios"], TARGETS.get(key, {})
        print(f"\ndecoupled / coupled (each with its faster Jacobian): Jacobian {C.rfmt(rat['decoupled_over_coupled_jacobian'])}"
              + (f" (target ≤ {tg['jacobian']})" if "jacobian" in tg else "")
              + f", per iteration {C.rfmt(rat['decoupled_over_coupled_iteration'])}"
              + (f" (target ≤ {tg['iteration']})" if "iteration" in tg else ""))


if __name__ == "__main__":
    main()
