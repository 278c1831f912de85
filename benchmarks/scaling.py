"""How ped_jax's cost grows: samples N, free parameters, batched maneuvers M; recompilation.

* N from 250 to 20000 samples (a stable 6-state linear chain, 10 free parameters,
  coupled, Gauss-Newton): time per iteration, total, residual and Jacobians, and the
  measured exponent of time ~ N^k (expected: 1).
* 5 to 40 free parameters (the same chain, N = 1000, ped_jax's default schedule:
  decoupled, then coupled).
* M = 1, 16, 256 maneuvers at the paper's scale (236 samples at 0.0125 s; the
  paper-like nonlinear longitudinal model with the default decoupled-then-coupled
  schedule, and the linear unstable fighter), noise realisations estimated
  independently in one ``ped_jax.estimate_batch`` call (``vmap``).  Target: 256
  maneuvers in <= 20 x the time of one.
* Recompilation: the same model with new data of the same shape must not retrace;
  the programs traced are counted.

    python benchmarks/scaling.py            # full run (several minutes)
    python benchmarks/scaling.py --quick    # smoke run, under 2 minutes

Prints markdown tables, writes benchmarks/results/scaling.json and scaling.png
(``--quick``: scaling_quick.json / scaling_quick.png).
"""

from __future__ import annotations

import argparse
import functools
import sys
import time

import _common as C  # noqa: I001  (puts the repository on sys.path)
import numpy as np

import models as BM
import ped_jax as pj
from ped_jax._seam import trace_counts

N_FULL = (250, 500, 1000, 2000, 5000, 10000, 20000)
N_QUICK = (250, 1000)
P_FULL = (5, 10, 20, 40)
P_QUICK = (5, 10)
M_ALL = (1, 16, 256)
N_PARAMS_FOR_N = 10
N_FOR_PARAMS = 1000


@functools.lru_cache(maxsize=None)
def _chain(n_params):  # one model object per size, so equal shapes share a compile
    return BM.chain_model(n_params)


def _chain_problem(n_params, n, seed=0, numpy=False):
    model, truth = _chain(n_params)
    man = BM.chain_maneuver(model, n, seed=seed, numpy=numpy)
    rng = np.random.default_rng(7)
    start = {k: v * (1.0 + 0.15 * rng.choice([-1.0, 1.0])) for k, v in truth.items()}
    return model, man, start, truth


def _time_estimates(calls: dict, repeats: int) -> C.Interleaved:
    timer = C.Interleaved()
    for name, fn in calls.items():
        timer.add(name, fn)
    timer.run(repeats)
    return timer


def sweep_chain(values, kind, jacobians, repeats, schedule=(("coupled", 30),), pieces_at=None, numpy=False):
    """kind 'N': values are sample counts; kind 'params': free-parameter counts.

    ``schedule`` None: ped_jax's default (decoupled 4, then coupled 20).  The residual and the
    Jacobians are timed coupled at the start values, at every size or those in ``pieces_at``
    (the others' rows hold NaN: each size of each is a program of its own to compile).
    ``numpy``: the data simulated in NumPy (no simulation program to compile per size).
    """
    rows = []
    for v in values:
        n_params, n = (N_PARAMS_FOR_N, v) if kind == "N" else (v, N_FOR_PARAMS)
        model, man, start, _ = _chain_problem(n_params, n, numpy=numpy)
        results = {}
        calls = {}
        for jac in jacobians:
            def est(jac=jac):
                results[jac] = pj.estimate(model, man, start=start, jacobian=jac,
                                           schedule=None if schedule is None else list(schedule))
            calls[f"estimate_{jac}"] = est
        if pieces_at is None or v in pieces_at:
            prob = C.Problem(model, [man], start, "coupled")
            for what in ("residual", "jacobian_dense", "jacobian_structured"):
                calls[what] = lambda prob=prob, what=what: prob.call(what)
        timer = _time_estimates(calls, repeats)
        row = {"N": n, "n_params": n_params, "residual_s": timer.median("residual"),
               "jacobian_dense_s": timer.median("jacobian_dense"),
               "jacobian_structured_s": timer.median("jacobian_structured")}
        for jac in jacobians:
            r = results[jac]
            total = timer.median(f"estimate_{jac}")
            row[jac] = {"status": r.status.value, "iterations": r.iterations, "total_s": total,
                        "iteration_s": total / max(r.iterations, 1),
                        "compile_s": timer.compile_time(f"estimate_{jac}"),
                        "estimates": {k: r.params[k] for k in r.free}}
        rows.append(row)
        print(f"  {kind} = {v}: " + ", ".join(
            f"{jac} {row[jac]['iterations']} it {1e3 * row[jac]['total_s']:.1f} ms" for jac in jacobians), flush=True)
    return rows


def exponent(x, y):
    """The slope k of log y = k log x + c over the finite points (None with fewer than two sizes)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(set(x)) < 2:
        return None
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def _batch_models():
    """The batch cases: paper-scale maneuvers (236 samples at 0.0125 s), noise realisations."""
    return {
        "longitudinal": dict(
            title="paper-like nonlinear longitudinal model, default schedule (decoupled 4, coupled 20)",
            model=BM.longitudinal_model(), clean=BM.longitudinal_maneuver(noise=None), noise=BM.NOISE,
            start=BM.longitudinal_start(), schedule=None, params=BM.FREE),
        "fighter": dict(
            title="linear unstable fighter, schedule decoupled 4, q decoupled 10",
            model=BM.unstable_model(), clean=BM.unstable_maneuver(noise=False),
            noise=BM.UNSTABLE_NOISE, start=BM.unstable_start(),
            schedule=[("decoupled", 4), ("q decoupled", 10)], params=tuple(BM.UNSTABLE_TRUTH)),
    }


def sweep_batch(Ms, jacobians, repeats, models):
    out = {}
    for name, bm in _batch_models().items():
        if name not in models:
            continue
        model, clean = bm["model"], bm["clean"]
        rows = []
        for M in Ms:
            ms = []
            for k in range(M):
                rng = np.random.default_rng(1000 + k)
                ms.append(clean.with_outputs({o: clean.outputs[o] + s * rng.standard_normal(clean.n_samples)
                                              for o, s in bm["noise"].items()}, name=f"m{k}"))
            results = {}
            calls = {}
            for jac in jacobians:
                def est(jac=jac, ms=ms):
                    results[jac] = pj.estimate_batch(model, ms, start=bm["start"], schedule=bm["schedule"],
                                                     jacobian=jac)
                calls[f"batch_{jac}"] = est
            timer = _time_estimates(calls, repeats)
            row = {"M": M}
            for jac in jacobians:
                rs = results[jac]
                total = timer.median(f"batch_{jac}")
                row[jac] = {"total_s": total, "per_maneuver_s": total / M,
                            "compile_s": timer.compile_time(f"batch_{jac}"),
                            "converged": sum(r.status is pj.Status.CONVERGED for r in rs),
                            "iterations_max": max(r.iterations for r in rs),
                            "iterations_median": float(np.median([r.iterations for r in rs])),
                            "estimates_median": {k: float(np.median([r.params[k] for r in rs])) for k in bm["params"]}}
            rows.append(row)
            print(f"  {name} M = {M}: " + ", ".join(
                f"{jac} {row[jac]['total_s']:.3f} s ({row[jac]['converged']}/{M} converged, "
                f"up to {row[jac]['iterations_max']} iterations)" for jac in jacobians), flush=True)
        out[name] = {"title": bm["title"], "rows": rows}
    return out


def count_traces(jacobians, quick=False, n=None):
    """Programs traced (ped_jax._seam.trace_counts): first estimate, new data of the same shape
    (and, unless quick: a batch, a batch of new data, a new shape).

    ``n`` (quick): the N sweep's model and schedule at ``n`` samples, data simulated in NumPy,
    counted before the sweep runs: the programs the sweep's first size then reuses."""
    model, truth = _chain(N_PARAMS_FOR_N) if n else BM.chain_model(5)
    base = model
    out = {}
    for jac in jacobians:
        kw = dict(start={k: 1.2 * v for k, v in truth.items()}, schedule=[("coupled", 30 if n else 10)],
                  jacobian=jac)
        a, b = (BM.chain_maneuver(base, n or 400, seed=s, numpy=bool(n)) for s in (1, 2))
        counts = {}

        def count(key, fn):
            n = sum(trace_counts().values())
            fn()
            counts[key] = sum(trace_counts().values()) - n

        count("first_estimate", lambda: pj.estimate(model, a, **kw))
        count("new_data_same_shape", lambda: pj.estimate(model, b, **kw))
        count("scaled_data_same_shape", lambda: pj.estimate(
            model, a.with_outputs({s: a.outputs[s] * 1.01 for s in base.states}), **kw))
        if not quick:
            count("first_batch", lambda: pj.estimate_batch(model, [a, b], **kw))
            count("batch_new_data_same_shape", lambda: pj.estimate_batch(model, [b, a], **kw))
            count("new_shape", lambda: pj.estimate(model, BM.chain_maneuver(base, 500, seed=3), **kw))
        counts["retraced_on_new_data"] = bool(counts["new_data_same_shape"] or counts["scaled_data_same_shape"]
                                              or counts.get("batch_new_data_same_shape"))
        out[jac] = counts
    return out


def xf(v) -> str:
    return "—" if v is None else f"{v:.2f}"


def plot(report, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    ax = axes[0]
    rows = report["N_sweep"]
    N = [r["N"] for r in rows]
    for jac in report["jacobians"]:
        ax.loglog(N, [r[jac]["iteration_s"] for r in rows], "o-", label=f"iteration ({jac} J)")
    ax.loglog(N, [r["residual_s"] for r in rows], "s--", label="residual")
    ax.loglog(N, [r["jacobian_structured_s"] for r in rows], "^--", label="structured J")
    ax.loglog(N, [r["jacobian_dense_s"] for r in rows], "v--", label="dense jacfwd J")
    ax.set_xlabel("samples N")
    ax.set_ylabel("time [s]")
    ax.set_title(f"chain, {N_PARAMS_FOR_N} parameters; slope {xf(report['exponent_N'])}")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax = axes[1]
    rows = report["params_sweep"]
    P = [r["n_params"] for r in rows]
    for jac in report["jacobians"]:
        ax.loglog(P, [r[jac]["iteration_s"] for r in rows], "o-", label=f"iteration ({jac} J)")
    ax.loglog(P, [r["jacobian_structured_s"] for r in rows], "^--", label="structured J")
    ax.loglog(P, [r["jacobian_dense_s"] for r in rows], "v--", label="dense jacfwd J")
    ax.set_xlabel("free parameters")
    ax.set_title(f"chain, N = {N_FOR_PARAMS}; slope {xf(report['exponent_params'])}")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    ax = axes[2]
    for name, b in report["batch"].items():
        rows = b["rows"]
        M = [r["M"] for r in rows]
        for jac in report["jacobians"]:
            ax.loglog(M, [r[jac]["total_s"] for r in rows], "o-", label=f"{name}: batch total ({jac} J)")
            ax.loglog(M, [r[jac]["per_maneuver_s"] for r in rows], "s--", label=f"{name}: per maneuver ({jac} J)")
        if 256 in M and M[0] == 1:  # the target: 256 maneuvers in <= 20 x the time of one
            for jac in report["jacobians"]:
                ax.loglog([256], [20 * rows[0][jac]["total_s"]], "x", color="red", ms=9)
    ax.set_xlabel("maneuvers M (one estimate_batch call, vmap)")
    ax.set_title("236 samples (red x: target, 20 × one)")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"ped_jax scaling on {report['machine']['cpu']} ({report['machine']['cores']} cores, "
                 f"{report['machine']['jax_backend']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(report) -> str:
    jacs = report["jacobians"]
    out = [f"Machine: {C.machine_line(report['machine'])}.",
           f"Mode: {report['mode']}; medians of {report['repeats']} interleaved repeats after a warm-up.", ""]
    hdr0 = ["N", "residual [ms]", "J dense jacfwd [ms]", "J structured [ms]"]
    for jac in jacs:
        hdr0 += [f"{jac}: iterations", f"{jac}: iteration [ms]", f"{jac}: total [ms]"]

    def sweep_table(rows, key, first):
        out_rows = []
        for r in rows:
            row = [r[key], C.ms(r["residual_s"]), C.ms(r["jacobian_dense_s"]), C.ms(r["jacobian_structured_s"])]
            for jac in jacs:
                row += [r[jac]["iterations"], C.ms(r[jac]["iteration_s"]), C.ms(r[jac]["total_s"])]
            out_rows.append(row)
        return C.markdown_table([first] + hdr0[1:], out_rows)

    if report["N_sweep"]:
        out.append(f"**Samples N** (chain, {N_PARAMS_FOR_N} free parameters, coupled, Gauss-Newton): "
                   f"time per iteration ~ N^{xf(report['exponent_N'])} "
                   + ", ".join(f"({jac} J: N^{xf(report['exponent_N_by_jacobian'][jac])})" for jac in jacs)
                   + f"; residual ~ N^{xf(report['exponent_N_residual'])}, dense jacfwd J ~ "
                   f"N^{xf(report['exponent_N_jacobian_dense'])}, structured J ~ "
                   f"N^{xf(report['exponent_N_jacobian_structured'])}")
        out.append("")
        out.append(sweep_table(report["N_sweep"], "N", "N"))
        out.append("")
    if report["params_sweep"]:
        out.append(f"**Free parameters** (chain, N = {N_FOR_PARAMS}, default schedule: decoupled 4 then "
                   f"coupled 20; coupled alone diverges from the 40-parameter start): time per iteration ~ "
                   f"p^{xf(report['exponent_params'])}; dense jacfwd J ~ "
                   f"p^{xf(report['exponent_params_jacobian_dense'])}, structured J ~ "
                   f"p^{xf(report['exponent_params_jacobian_structured'])}")
        out.append("")
        out.append(sweep_table(report["params_sweep"], "n_params", "parameters"))
        out.append("")
    for name, b in report["batch"].items():
        out.append(f"**Batched maneuvers M**, {b['title']}, one estimate_batch call")
        out.append("")
        hdr = ["M"]
        for jac in jacs:
            hdr += [f"{jac}: total [s]", f"{jac}: per maneuver [ms]", f"{jac}: vs M = 1",
                    f"{jac}: converged", f"{jac}: iterations (median / max)"]
        rows = []
        for r in b["rows"]:
            row = [r["M"]]
            for jac in jacs:
                e = r[jac]
                row += [f"{e['total_s']:.3f}", C.ms(e["per_maneuver_s"]),
                        C.rfmt(C.ratio(e["total_s"], b["rows"][0][jac]["total_s"])), f"{e['converged']}/{r['M']}",
                        f"{e['iterations_median']:.0f} / {e['iterations_max']}"]
            rows.append(row)
        out.append(C.markdown_table(hdr, rows))
        out.append("")
        ratios = (report.get("batch_ratio_256_over_1") or {}).get(name)
        if ratios:
            out.append("256 maneuvers over one: " + ", ".join(
                f"{jac} J {C.rfmt(v)} (target <= 20×: {'met' if v is not None and v <= 20 else 'not met'})"
                for jac, v in ratios.items()))
            out.append("")
    if report["traces"]:
        out.append("**Programs traced** (ped_jax._seam.trace_counts; 0 = no retrace)")
        out.append("")
        keys = ["first_estimate", "new_data_same_shape", "scaled_data_same_shape", "first_batch",
                "batch_new_data_same_shape", "new_shape"]
        out.append(C.markdown_table(["jacobian"] + keys,
                                    [[jac] + [report["traces"][jac].get(k, "—") for k in keys]
                                     for jac in report["traces"]]))
    return "\n".join(out)


def run(quick=False, repeats=None, jacobians=None, Ns=None, Ps=None, Ms=None, batch_models=None, sections=None):
    repeats = repeats or (1 if quick else 3)
    jacobians = tuple(jacobians or (("structured",) if quick else ("dense", "structured")))
    Ns = tuple(Ns or (N_QUICK if quick else N_FULL))
    Ps = tuple(Ps or (P_QUICK if quick else P_FULL))
    Ms = tuple(Ms or M_ALL)
    t0 = time.perf_counter()
    report = {"machine": C.machine(), "mode": "quick" if quick else "full", "repeats": repeats,
              "jacobians": list(jacobians)}
    sections = tuple(sections or ("N", "params", "batch", "traces"))
    report["sections"] = list(sections)
    report["N_sweep"] = report["params_sweep"] = []
    report["batch"], report["traces"] = {}, {}
    # quick: the residual and Jacobians at the first size only (the estimates at every size), the data
    # simulated in NumPy, and the traces counted first, on the N sweep's first problem (whose programs
    # the sweep then reuses: one estimate program less to compile)
    if "traces" in sections and quick and "N" in sections:
        print("traces:", flush=True)
        report["traces"] = count_traces(jacobians, quick, n=Ns[0])
    if "N" in sections:
        print("samples N:", flush=True)
        report["N_sweep"] = sweep_chain(Ns, "N", jacobians, repeats, pieces_at=Ns[:1] if quick else None,
                                        numpy=quick)
    if "params" in sections:
        print("parameters:", flush=True)
        # with 40 parameters the coupled simulation runs away from the start values: decouple first
        report["params_sweep"] = sweep_chain(Ps, "params", jacobians, repeats, schedule=None,
                                             pieces_at=Ps[:1] if quick else None, numpy=quick)
    if "batch" in sections:
        print("batch M:", flush=True)
        report["batch"] = sweep_batch(Ms, jacobians, repeats, batch_models or (
            ("fighter",) if quick else ("longitudinal", "fighter")))
    if "traces" in sections and not report["traces"]:
        print("traces:", flush=True)
        report["traces"] = count_traces(jacobians, quick)
    rows = report["N_sweep"]
    report["exponent_N_by_jacobian"] = {jac: exponent([r["N"] for r in rows], [r[jac]["iteration_s"] for r in rows])
                                        for jac in jacobians}
    report["exponent_N"] = report["exponent_N_by_jacobian"][jacobians[-1]]
    report["exponent_N_residual"] = exponent([r["N"] for r in rows], [r["residual_s"] for r in rows])
    report["exponent_N_jacobian_structured"] = exponent([r["N"] for r in rows], [r["jacobian_structured_s"] for r in rows])
    report["exponent_N_jacobian_dense"] = exponent([r["N"] for r in rows], [r["jacobian_dense_s"] for r in rows])
    rows = report["params_sweep"]
    P = [r["n_params"] for r in rows]
    report["exponent_params_by_jacobian"] = {jac: exponent(P, [r[jac]["iteration_s"] for r in rows]) for jac in jacobians}
    report["exponent_params"] = report["exponent_params_by_jacobian"][jacobians[-1]]
    report["exponent_params_jacobian_dense"] = exponent(P, [r["jacobian_dense_s"] for r in rows])
    report["exponent_params_jacobian_structured"] = exponent(P, [r["jacobian_structured_s"] for r in rows])
    report["batch_ratio_256_over_1"] = {}
    for name, bt in report["batch"].items():
        b = {r["M"]: r for r in bt["rows"]}
        if 1 in b and 256 in b:
            report["batch_ratio_256_over_1"][name] = {
                jac: C.ratio(b[256][jac]["total_s"], b[1][jac]["total_s"]) for jac in jacobians}
    report["wall_s"] = time.perf_counter() - t0
    return report


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: fewer sizes, one repeat, structured J only, "
                    "residual and Jacobians timed at the first size only")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--jacobians", default=None, help="comma list of: dense, structured")
    ap.add_argument("--N", default=None, help="comma list of sample counts")
    ap.add_argument("--params", default=None, help="comma list of free-parameter counts")
    ap.add_argument("--M", default=None, help="comma list of batch sizes")
    ap.add_argument("--batch-models", default=None, help="comma list of: longitudinal, fighter")
    ap.add_argument("--sections", default=None, help="comma list of: N, params, batch, traces (default all)")
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    a = ap.parse_args(argv)
    ints = lambda s: [int(v) for v in s.split(",")] if s else None  # noqa: E731
    report = run(quick=a.quick, repeats=a.repeats, jacobians=a.jacobians.split(",") if a.jacobians else None,
                 Ns=ints(a.N), Ps=ints(a.params), Ms=ints(a.M),
                 batch_models=a.batch_models.split(",") if a.batch_models else None,
                 sections=a.sections.split(",") if a.sections else None)
    text = markdown(report)
    print(text)
    stem = "scaling_quick" if a.quick else "scaling"
    out_dir = C.RESULTS if a.out is None else __import__("pathlib").Path(a.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / f"{stem}.png"
    plot(report, png)
    report["plot"] = str(png)
    path = C.write_json(f"{stem}.json", {**report, "markdown": text}, out_dir)
    print(f"\nwrote {path} and {png} ({report['wall_s']:.0f} s)")
    return report


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
