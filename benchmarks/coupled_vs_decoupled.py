"""Coupled vs decoupled CPU time: ped_jax's dense and structured Jacobians, and peers.

Cases: a stable aircraft (the paper-like nonlinear V, alpha, q, theta model, 6 free
of 20 derivatives, 236 samples at 0.0125 s) where every coupling converges, and the
linear unstable fighter at the paper's scale (time to double 0.195 s) where the
coupled estimation diverges.  Couplings: completely coupled, q decoupled, completely
decoupled.  For each, in one process and interleaved, medians over repeats after a
warm-up: compile time, residual time, Jacobian times (dense ``jacfwd``, dense as the
solver computes it, structured), time per iteration, iterations, total time, final
cost and estimates.  Peers in the same run: ``scipy.optimize.least_squares`` on a
NumPy RK4 with a finite-difference Jacobian (with the same R relaxation), JAX central
differences and ``jax.jacrev``.

    python benchmarks/coupled_vs_decoupled.py            # full run (a few minutes)
    python benchmarks/coupled_vs_decoupled.py --quick    # smoke run, under 2 minutes

Prints markdown tables and writes benchmarks/results/coupled_vs_decoupled.json
(``--quick``: coupled_vs_decoupled_quick.json).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import _common as C  # noqa: I001  (puts the repository on sys.path)
import numpy as np
import scipy
from scipy.optimize import least_squares

import models as BM
import ped_jax as pj
from ped_jax._model._coupling import resolve_coupling

COUPLINGS = ("coupled", "q decoupled", "decoupled")
MAX_ITERATIONS = 20
# the pieces timed beside the estimates (quick: not the dense Jacobian as the solver computes it,
# one program less per coupling to compile; its columns hold NaN)
PIECES = ("residual", "jacobian_dense", "jacobian_dense_solver", "jacobian_structured", "jax_fd", "jacrev")


# -- the cases -------------------------------------------------------------------------------
CASES = ("stable", "unstable")


def _cases(names=CASES):
    """The cases named (only those are built: each maneuver's simulation compiles a program)."""
    builders = {
        "stable": lambda: dict(
            title="stable: paper-like nonlinear longitudinal model (V, alpha, q, theta; 6 of 20 derivatives free)",
            model=BM.longitudinal_model(), maneuver=BM.longitudinal_maneuver(),
            start=BM.longitudinal_start(), truth={k: BM.TRUTH[k] for k in BM.FREE},
            f=lambda x, u, p: BM.state_fn(x, u, p, xp=np), g=lambda x, u, p: BM.output_fn(x, u, p, xp=np),
        ),
        "unstable": lambda: dict(
            title="unstable: linear fighter (alpha, q, theta), time to double 0.195 s, closed-loop data",
            model=BM.unstable_model(), maneuver=BM.unstable_maneuver(),
            start=BM.unstable_start(), truth=dict(BM.UNSTABLE_TRUTH),
            f=BM.unstable_state_fn, g=BM.unstable_output_fn,
        ),
    }
    return {k: build() for k, build in builders.items() if k in names}


# -- the peer a Python user would otherwise write: NumPy RK4 + scipy least_squares -----------
def numpy_simulate(f, g, p, U, Y, x0, h, groups):
    """RK4 at the sample rate, inputs and measured states linear between samples, decoupled
    like ped_jax (a group's equations see its own integrated states, the others measured)."""
    def deriv(x, y, u):
        if len(groups) == 1:
            return f(x, u, p)
        out = np.empty_like(x)
        for grp in groups:
            mixed = y.copy()
            mixed[grp] = x[grp]
            out[grp] = f(mixed, u, p)[grp]
        return out

    N = U.shape[0]
    X = np.empty((N, x0.shape[0]))
    X[0] = x = x0
    with np.errstate(all="ignore"):
        for k in range(N - 1):
            um, ym = 0.5 * (U[k] + U[k + 1]), 0.5 * (Y[k] + Y[k + 1])
            k1 = deriv(x, Y[k], U[k])
            k2 = deriv(x + 0.5 * h * k1, ym, um)
            k3 = deriv(x + 0.5 * h * k2, ym, um)
            k4 = deriv(x + h * k3, Y[k + 1], U[k + 1])
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            X[k + 1] = x
        return np.stack([g(X[n], U[n], p) for n in range(N)])


def scipy_oem(case, coupling_name, max_outer=20, rtol=1e-6):
    """Output error by scipy: least_squares (2-point FD Jacobian) with R relaxed between solves."""
    model, man = case["model"], case["maneuver"]
    coupling = resolve_coupling(coupling_name, model.states)
    groups = [list(g) for g in coupling.groups]
    U = np.stack([man.inputs[c] for c in model.inputs], axis=1)
    Z = np.stack([man.outputs[c] for c in model.outputs], axis=1)
    Y = np.stack([man.outputs[s] for s in model.states], axis=1)
    x0, h = Y[0].copy(), man.dt
    base = model.default_params()
    free = list(case["start"])
    theta0 = np.array([case["start"][k] for k in free])
    scale = np.abs(theta0)

    def errors(theta):
        p = {**base, **dict(zip(free, theta))}
        return Z - numpy_simulate(case["f"], case["g"], p, U, Y, x0, h, groups)

    t = time.perf_counter()
    theta, nfev, status, cost, outer = theta0.copy(), 0, "max_iterations", math.nan, 0
    try:
        for outer in range(max_outer):
            e = errors(theta)
            if not np.all(np.isfinite(e)):
                status = "diverged"
                break
            R = np.maximum(np.mean(e * e, axis=0), 1e-30)
            w = 1.0 / np.sqrt(R)
            sol = least_squares(lambda z: (errors(z * scale) * w).ravel(), theta / scale, method="trf",
                                max_nfev=200)
            nfev += sol.nfev
            new = sol.x * scale
            step = np.max(np.abs(new - theta) / np.abs(new))
            theta = new
            if step <= rtol:
                status = "converged"
                break
        e = errors(theta)
        if np.all(np.isfinite(e)):
            R = np.mean(e * e, axis=0)
            cost = 0.5 * e.shape[0] * (e.shape[1] + float(np.sum(np.log(R))))
        else:
            status = "diverged"
    except (ValueError, FloatingPointError) as err:  # non-finite residuals at the start
        status = f"failed: {err}"[:80]
    return dict(total_s=time.perf_counter() - t, params=dict(zip(free, theta.tolist())), status=status,
                outer_iterations=outer + 1, nfev=nfev, final_cost=cost)


# -- the run ------------------------------------------------------------------------------------
def run(quick=False, repeats=None, cases=None, couplings=None, scipy_repeats=None, dense_estimate=None):
    repeats = repeats or (1 if quick else 7)
    scipy_repeats = scipy_repeats or (1 if quick else 3)
    dense_estimate = (not quick) if dense_estimate is None else dense_estimate
    couplings = tuple(couplings or COUPLINGS)
    cases = _cases(cases or CASES)
    # the scipy peer takes seconds per run (the coupled fighter tens): quick runs it once per case,
    # on the reference coupling (completely decoupled), whose estimates the smoke test compares
    ref_cp = "decoupled" if "decoupled" in couplings else couplings[-1]
    scipy_couplings = (ref_cp,) if quick else couplings
    machine = C.machine()
    t_start = time.perf_counter()

    timer = C.Interleaved()
    problems, results, peers = {}, {}, {}
    for cname, case in cases.items():
        model, man, start = case["model"], case["maneuver"], case["start"]
        for cp in couplings:
            key = f"{cname}/{cp}"
            prob = C.Problem(model, [man], start, cp)
            problems[key] = prob
            for what in PIECES if not quick else tuple(w for w in PIECES if w != "jacobian_dense_solver"):
                timer.add(f"{key}/{what}", lambda prob=prob, what=what: prob.call(what))
            kw = dict(start=start, schedule=[(cp, MAX_ITERATIONS)])
            timer.add(f"{key}/estimate_structured",
                      lambda model=model, man=man, kw=kw: results.__setitem__(
                          (key_of(model, man, kw), "structured"), pj.estimate(model, man, jacobian="structured", **kw)))
            if dense_estimate:
                timer.add(f"{key}/estimate_dense",
                          lambda model=model, man=man, kw=kw: results.__setitem__(
                              (key_of(model, man, kw), "dense"), pj.estimate(model, man, jacobian="dense", **kw)))
    # sub-millisecond calls are timed in batches of about 10 ms; a second warm call sizes them
    inner = {}
    for name in timer.fns:
        t = time.perf_counter()
        timer.fns[name]()
        inner[name] = max(1, min(50, int(0.01 / max(time.perf_counter() - t, 1e-6))))
    timer.run(repeats, inner=lambda n: inner[n])

    # the scipy peer: seconds per run, so fewer repeats, interleaved over the cases
    scipy_times = {}
    for rep in range(scipy_repeats):
        for cname, case in cases.items():
            for cp in scipy_couplings:
                out = scipy_oem(case, cp)
                scipy_times.setdefault((cname, cp), []).append(out["total_s"])
                peers[(cname, cp)] = out

    # -- collect -----------------------------------------------------------------------------
    report = {"machine": machine, "mode": "quick" if quick else "full", "repeats": repeats,
              "scipy_repeats": scipy_repeats, "cases": {}, "peers_by_case": {}, "ratios_by_case": {}}
    for cname, case in cases.items():
        model, man, start = case["model"], case["maneuver"], case["start"]
        rc, pc = {}, {}
        report["cases"][cname] = rc
        report["peers_by_case"][cname] = pc
        for cp in couplings:
            key = f"{cname}/{cp}"
            prob = problems[key]
            kw = dict(start=start, schedule=[(cp, MAX_ITERATIONS)])
            r = results[(key_of(model, man, kw), "structured")]
            rd = results.get((key_of(model, man, kw), "dense"))
            J = {w: np.asarray(prob.call(w)) for w in ("jacobian_dense", "jacobian_structured", "jax_fd", "jacrev")}
            scale = np.abs(J["jacobian_dense"]).max()
            dev = {w: float(np.abs(J[w] - J["jacobian_dense"]).max() / scale) for w in J if w != "jacobian_dense"}
            total = timer.median(f"{key}/estimate_structured")
            it = r.iterations
            entry = {
                "status": r.status.value, "message": r.message,
                "compile_s": timer.compile_time(f"{key}/estimate_structured"),
                "residual_s": timer.median(f"{key}/residual"),
                "jacobian_dense_s": timer.median(f"{key}/jacobian_dense"),
                "jacobian_dense_solver_s": timer.median(f"{key}/jacobian_dense_solver"),
                "jacobian_structured_s": timer.median(f"{key}/jacobian_structured"),
                "iteration_s": total / it if it else None,
                "iterations": it,
                "total_s": total,
                "final_cost": float(r.history.cost[-1]) if len(r.history) else None,
                "estimates": {k: r.params[k] for k in r.free},
                "cr_std": {k: r.std[k] for k in r.free},
                "jacobian_max_rel_deviation_from_jacfwd": dev,
                "jacobian_compile_s": {w: timer.compile_time(f"{key}/{w}") for w in
                                       ("jacobian_dense", "jacobian_dense_solver", "jacobian_structured")},
            }
            if r.divergence:
                entry["divergence"] = r.divergence
            if rd is not None:
                td = timer.median(f"{key}/estimate_dense")
                entry.update({
                    "dense": {"status": rd.status.value, "compile_s": timer.compile_time(f"{key}/estimate_dense"),
                              "iterations": rd.iterations, "total_s": td,
                              "iteration_s": td / rd.iterations if rd.iterations else None,
                              "final_cost": float(rd.history.cost[-1]) if len(rd.history) else None,
                              "estimates": {k: rd.params[k] for k in rd.free}},
                })
            rc[cp] = entry
            sp = peers.get((cname, cp))  # None: not run (quick)
            scipy_total = float(np.median(scipy_times[(cname, cp)])) if sp else None
            pc[cp] = {
                "scipy_fd_total_s": scipy_total,
                "scipy_fd_status": sp["status"] if sp else "not run (quick)",
                "scipy_fd_outer_iterations": sp["outer_iterations"] if sp else None,
                "scipy_fd_nfev": sp["nfev"] if sp else None, "scipy_fd_final_cost": sp["final_cost"] if sp else None,
                "scipy_fd_estimates": sp["params"] if sp else None,
                "jax_fd_jacobian_s": timer.median(f"{key}/jax_fd"),
                "jacrev_jacobian_s": timer.median(f"{key}/jacrev"),
                "scipy_fd_over_ped_jax_total": C.ratio(scipy_total, total),
                "jax_fd_over_structured_jacobian": C.ratio(timer.median(f"{key}/jax_fd"), entry["jacobian_structured_s"]),
                "jacrev_over_structured_jacobian": C.ratio(timer.median(f"{key}/jacrev"), entry["jacobian_structured_s"]),
                "jax_fd_over_dense_jacobian": C.ratio(timer.median(f"{key}/jax_fd"), entry["jacobian_dense_s"]),
                "jacrev_over_dense_jacobian": C.ratio(timer.median(f"{key}/jacrev"), entry["jacobian_dense_s"]),
            }
        if "coupled" in rc and "decoupled" in rc:
            cpl, dec = rc["coupled"], rc["decoupled"]
            report["ratios_by_case"][cname] = {
                "decoupled_over_coupled_jacobian": C.ratio(dec["jacobian_structured_s"], cpl["jacobian_dense_s"]),
                "decoupled_over_coupled_jacobian_solver": C.ratio(dec["jacobian_structured_s"], cpl["jacobian_dense_solver_s"]),
                "decoupled_over_coupled_jacobian_dense": C.ratio(dec["jacobian_dense_s"], cpl["jacobian_dense_s"]),
                "decoupled_over_coupled_jacobian_structured": C.ratio(dec["jacobian_structured_s"], cpl["jacobian_structured_s"]),
                "decoupled_over_coupled_iteration": C.ratio(dec["iteration_s"], cpl["iteration_s"]),
                "decoupled_over_coupled_iteration_dense": C.ratio(
                    (dec.get("dense") or {}).get("iteration_s"), (cpl.get("dense") or {}).get("iteration_s")),
                "decoupled_structured_over_coupled_dense_iteration": C.ratio(
                    dec["iteration_s"], (cpl.get("dense") or {}).get("iteration_s")),
                "scipy_fd_over_ped_jax_total": pc["decoupled"]["scipy_fd_over_ped_jax_total"],
            }
    # The top-level keys: the stable case (where every coupling converges), decoupled peers.
    ref_case = "stable" if "stable" in cases else next(iter(cases))
    report["reference"] = {"case": ref_case, "coupling": ref_cp}
    ref_ratios = report["ratios_by_case"].get(ref_case, {})
    ref_peers = report["peers_by_case"][ref_case][ref_cp]
    report["ratios"] = {
        "decoupled_over_coupled_jacobian": ref_ratios.get("decoupled_over_coupled_jacobian"),
        "decoupled_over_coupled_jacobian_solver": ref_ratios.get("decoupled_over_coupled_jacobian_solver"),
        "decoupled_over_coupled_iteration": ref_ratios.get("decoupled_over_coupled_iteration"),
        "scipy_fd_over_ped_jax_total": ref_peers["scipy_fd_over_ped_jax_total"],
    }
    report["peers"] = {k: ref_peers[k] for k in ("scipy_fd_total_s", "jax_fd_jacobian_s", "jacrev_jacobian_s")}
    report["wall_s"] = time.perf_counter() - t_start
    return report, cases


def key_of(model, man, kw):
    return (id(model), id(man), kw["schedule"][0][0])


# -- printing -------------------------------------------------------------------------------------
def markdown(report, cases) -> str:
    out = [f"Machine: {C.machine_line(report['machine'])}.",
           f"Mode: {report['mode']}; ped_jax timings are medians of {report['repeats']} interleaved repeats "
           f"after a warm-up, the scipy peer of {report['scipy_repeats']}.  One estimation: a single stage "
           f"with the coupling, Gauss-Newton, up to {MAX_ITERATIONS} iterations, jacobian='structured' "
           "('total, dense J': the same with jacobian='dense'); iteration = total / iterations, so it "
           "carries the per-call costs (setup, sparsity probe, CR bounds, results).  'J dense, solver's "
           "linearize' is the dense Jacobian as optimistix forms it (jax.linearize, then materialised); "
           "the structured one is timed the same way.  'diverged': ped_jax's divergence check (a state "
           "more than 10 x its measured amplitude away from its measurement) stopped the estimation at "
           "the start values; the scipy peer has no such check and integrates the unstable equations "
           "regardless.", ""]
    for cname, rc in report["cases"].items():
        out.append(f"**{cases[cname]['title']}**")
        out.append("")
        rows = []
        for cp, e in rc.items():
            d = e.get("dense") or {}
            rows.append([cp, e["status"], e["iterations"], C.sec(e["compile_s"]), C.ms(e["residual_s"]),
                         C.ms(e["jacobian_dense_s"]), C.ms(e["jacobian_dense_solver_s"]),
                         C.ms(e["jacobian_structured_s"]), C.ms(e["iteration_s"]), C.ms(e["total_s"]),
                         C.ms(d.get("total_s")), "—" if e["final_cost"] is None else f"{e['final_cost']:.2f}"])
        out.append(C.markdown_table(
            ["coupling", "status", "iterations", "compile [s]", "residual [ms]", "J dense jacfwd [ms]",
             "J dense, solver's linearize [ms]", "J structured [ms]", "iteration [ms]", "total [ms]",
             "total, dense J [ms]", "final cost"], rows))
        out.append("")
        pc = report["peers_by_case"][cname]
        rows = []
        for cp, p in pc.items():
            e = rc[cp]
            dev = e["jacobian_max_rel_deviation_from_jacfwd"]
            rows.append([cp, p["scipy_fd_status"], C.ms(p["scipy_fd_total_s"]),
                         C.rfmt(p["scipy_fd_over_ped_jax_total"]), C.ms(p["jax_fd_jacobian_s"]),
                         C.rfmt(p["jax_fd_over_structured_jacobian"]), C.ms(p["jacrev_jacobian_s"]),
                         C.rfmt(p["jacrev_over_structured_jacobian"]),
                         f"{dev['jacobian_structured']:.1e} / {dev['jax_fd']:.1e} / {dev['jacrev']:.1e}"])
        out.append(C.markdown_table(
            ["coupling", "scipy FD status", "scipy FD total [ms]", "scipy / ped_jax total",
             "JAX central FD J [ms]", "FD / structured J", "jacrev J [ms]", "jacrev / structured J",
             "max rel. dev. from jacfwd: structured / FD / jacrev"], rows))
        out.append("")
        rat = report["ratios_by_case"].get(cname)
        if rat:
            out.append(C.markdown_table(
                ["decoupled / coupled", "J: structured / dense jacfwd", "J: structured / dense (solver's)",
                 "J: dense / dense", "J: structured / structured", "iteration (structured)",
                 "iteration (dense)", "iteration: structured / dense coupled"],
                [["ratio", C.rfmt(rat["decoupled_over_coupled_jacobian"]),
                  C.rfmt(rat["decoupled_over_coupled_jacobian_solver"]),
                  C.rfmt(rat["decoupled_over_coupled_jacobian_dense"]),
                  C.rfmt(rat["decoupled_over_coupled_jacobian_structured"]),
                  C.rfmt(rat["decoupled_over_coupled_iteration"]),
                  C.rfmt(rat["decoupled_over_coupled_iteration_dense"]),
                  C.rfmt(rat["decoupled_structured_over_coupled_dense_iteration"])]]))
            out.append("")
        names = list(cases[cname]["truth"])
        rows = [["truth"] + [f"{cases[cname]['truth'][k]:.5g}" for k in names],
                ["start"] + [f"{cases[cname]['start'][k]:.5g}" for k in names]]
        for cp, e in rc.items():
            rows.append([f"ped_jax {cp}"] + [f"{e['estimates'][k]:.5g}" for k in names])
            sp = pc[cp]
            if sp["scipy_fd_estimates"] is not None:
                rows.append([f"scipy {cp}"] + [f"{sp['scipy_fd_estimates'][k]:.5g}" for k in names])
        out.append(C.markdown_table(["estimates"] + names, rows))
        out.append("")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: one repeat, no dense estimation, no solver's-view dense Jacobian, "
                    "the scipy peer on the decoupled equations only")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--scipy-repeats", type=int, default=None)
    ap.add_argument("--cases", default=None, help="comma list of: stable, unstable")
    ap.add_argument("--couplings", default=None, help="comma list of: coupled, q decoupled, decoupled")
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    a = ap.parse_args(argv)
    report, cases = run(
        quick=a.quick, repeats=a.repeats, scipy_repeats=a.scipy_repeats,
        cases=a.cases.split(",") if a.cases else None,
        couplings=[c.strip() for c in a.couplings.split(",")] if a.couplings else None,
    )
    text = markdown(report, cases)
    print(text)
    path = C.write_json("coupled_vs_decoupled_quick.json" if a.quick else "coupled_vs_decoupled.json",
                        {**report, "markdown": text}, a.out)
    print(f"\nwrote {path} ({report['wall_s']:.0f} s)")
    return report


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
