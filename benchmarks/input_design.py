"""Fisher-optimal inputs (issue 26): designed input against a 3211 and an mkmsswp multisine.

Two cases, each with equal peak amplitude, duration and excursion limits for the three inputs:

- ``fighter``: the paper's unstable canard delta (``ped_jax.aircraft``), closed loop: the pilot's
  stick is the designed input, the flight control system and actuators move the surfaces
  (the estimation model's inputs); 3 s record (236 samples at 0.0125 s); the information is
  that of the decoupled equations (the estimator's decoupled stage: the coupled open-loop
  airframe diverges within the record); the six derivatives the paper estimates;
- ``hfb320``: the HFB-320 nonlinear longitudinal model (V, alpha, theta, q; elevator), trimmed
  at V0, 20 s at 0.05 s; all 11 parameters.

Per case: the predicted worst relative CR bound of each input (targets: the designed one >= 2x
smaller than the 3211's and >= 1.3x smaller than the multisine's); then a Monte Carlo of
``--seeds`` noise realisations per input, estimated with ``ped_jax.estimate_batch`` from the
truth: the sample std of each estimate against its predicted CR std (target: within 25 %)
and the ranking of the inputs by their worst sample spread against the predicted one.  And the
cold design time of a 20 s two-input (elevator, thrust) multisine with 30 harmonics per input
on the HFB-320 (target <= 60 s, in a fresh process with the compile cache off).

    python benchmarks/input_design.py            # full run (100 seeds; several minutes)
    python benchmarks/input_design.py --quick    # smoke run: a 2-state short period only (4 s, 10 BFGS
                                                 # steps, 8 seeds), no timing case

Prints a table and writes benchmarks/results/input_design.json (``--quick``: input_design_quick.json).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

import _common as C  # noqa: I001  (puts the repository on sys.path)
import jax
import jax.numpy as jnp
import numpy as np

import ped_jax as pj
from ped_jax import aircraft, inputs
from ped_jax.models import hfb320

TARGETS = {"over_3211": 2.0, "over_multisine": 1.3, "mc_agreement": 0.25, "cold_design_s": 60.0}
DEG = math.pi / 180.0


# -- the fighter, closed loop ------------------------------------------------------------------
def fighter(quick: bool):
    rec = aircraft.simulate_3211(seed=0, noise=False)
    model = aircraft.linear_model(rec)
    c = aircraft.trim_constants(rec)
    fcs = aircraft.default_aircraft().fcs
    alpha0, delta0 = c.alpha0, float(rec.trim.delta_pitch)
    x0 = np.array([c.x0[s] for s in model.states])
    z0 = np.concatenate([x0, np.asarray(c.surfaces0), np.zeros(2)])  # airframe, 7 actuators, prefilter
    dt, substeps = float(rec.constants.dt), 4

    def closed_loop(v, p):
        """The estimation model flown through the FCS and actuators, the stick held over each sample."""
        def f(z, s):
            x, pos, xf = z[:4], z[4:11], z[11]
            cmd = aircraft.surface_commands(fcs, x[0], x[1], xf, alpha0, delta0)
            pdot, xfdot = aircraft.controller_rates(fcs, pos, xf, cmd, s)
            u = jnp.concatenate([pos[:6], jnp.ones(1)])
            return jnp.concatenate([model.state_fn(x, u, p), pdot, jnp.stack([xfdot])])

        def sample(z, s):
            h = dt / substeps

            def sub(_, z):
                k1 = f(z, s)
                k2 = f(z + 0.5 * h * k1, s)
                k3 = f(z + 0.5 * h * k2, s)
                return z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + f(z + h * k3, s))

            z1 = jax.lax.fori_loop(0, substeps, sub, z)
            return z1, z1

        _, Z = jax.lax.scan(sample, jnp.asarray(z0), v[:-1, 0])
        Z = jnp.concatenate([jnp.asarray(z0)[None], Z])
        U = jnp.concatenate([Z[:, 4:10], jnp.ones((Z.shape[0], 1))], axis=1)
        return U, Z[:, :4]

    levels = aircraft.NoiseLevels()
    noise = {o: getattr(levels, o) for o in model.outputs}
    kw = dict(noise=noise, amplitude=0.4, duration=235 * dt, dt=dt, inputs=("stick",), closed_loop=closed_loop,
              coupling="decoupled", t_start=0.3, period=2.4, step_3211=0.3, initial_state=dict(zip(model.states, x0)),
              excursions={"alpha": 5 * DEG}, f_min=0.0, f_max=6.0 if quick else 8.0,
              starts=4 if quick else 8, max_steps=60 if quick else 200)
    return model, kw, [("decoupled", 20)]


# -- the HFB-320, trimmed ----------------------------------------------------------------------
def hfb320_trim(model, V=hfb320.V0):
    """alpha = theta (level), q = 0, elevator and thrust that hold V: Newton on the equations."""
    p = {k: jnp.float64(v) for k, v in model.default_params().items()}

    def g(z):  # z = (alpha, delta_e, F_e)
        x = jnp.stack([V, z[0], z[0], 0.0])
        xdot = hfb320.state_fn(x, jnp.stack([z[1], z[2]]), p)
        return jnp.stack([xdot[0], xdot[1], xdot[3]])

    z = jnp.array([0.1, -0.05, 5000.0])
    for _ in range(30):
        z = z - jnp.linalg.solve(jax.jacfwd(g)(z), g(z))
    a, de, fe = (float(v) for v in z)
    return {"V": float(V), "alpha": a, "theta": a, "q": 0.0}, {"delta_e": de, "F_e": fe}


HFB_NOISE = {"V": 0.1, "alpha": 0.05 * DEG, "theta": 0.05 * DEG, "q": 0.1 * DEG, "qdot": 0.5 * DEG,
             "a_x": 0.05, "a_z": 0.1}


def hfb(quick: bool, two_inputs: bool = False, harmonics: int | None = None):
    model = hfb320.model()
    x0, u0 = hfb320_trim(model)
    dt, duration, t_start = 0.05, 8.0 if quick else 20.0, 0.5
    T = duration - 2 * t_start
    kw = dict(noise=HFB_NOISE, amplitude=2 * DEG, duration=duration, dt=dt, inputs=("delta_e",), t_start=t_start,
              f_min=0.05, f_max=0.6 if quick else 1.5, initial_state=x0, base_inputs=u0, step_3211=1.0,
              excursions={"alpha": 5 * DEG, "V": 10.0}, starts=2 if quick else 8, max_steps=10 if quick else 200)
    if two_inputs:
        k = harmonics or 30
        kw.update(inputs=("delta_e", "F_e"), amplitude={"delta_e": 2 * DEG, "F_e": 2000.0},
                  f_min=1.0 / T, f_max=(2 * k + 0.5) / T, starts=4, max_steps=100)
    return model, kw, None


# -- the smoke run's case: a stable short period (alpha, q; elevator) ------------------------------
def short_period(quick: bool = True):
    """The smallest case (``--quick``): a linear 2-state short period, 4 s, 3 harmonics."""
    model = pj.LinearModel(states=("alpha", "q"), inputs=("de",), outputs=("alpha", "q"),
                           parameters={"Za": -1.5, "Zde": -0.2, "Ma": -8.0, "Mq": -2.5, "Mde": -10.0},
                           F=[["Za", 1.0], ["Ma", "Mq"]], G=[["Zde"], ["Mde"]], name="short period")
    kw = dict(noise={"alpha": 2e-4, "q": 5e-4}, amplitude=0.02, duration=4.0, dt=0.05, t_start=0.5, f_min=0.3,
              f_max=1.0, excursions={"alpha": 0.01}, step_3211=0.4, starts=2, max_steps=10)
    return model, kw, "coupled"


# -- Monte Carlo --------------------------------------------------------------------------------
def monte_carlo(model, design, noise, schedule, seeds: int) -> dict:
    """Per input: the sample std of ``seeds`` estimates from the truth, against the predicted CR std."""
    out = {}
    for name, cand in design.candidates.items():
        ms = [design.maneuver(name, noise=noise, seed=10_000 + k, name=f"{name}{k}") for k in range(seeds)]
        results = pj.estimate_batch(model, ms, schedule=schedule, fixed=())
        ok = [r for r in results if r.status.name == "CONVERGED"]
        est = np.array([[r.params[p] for p in design.parameters] for r in ok])
        sd = est.std(axis=0, ddof=1)
        values = np.array([design.values[p] for p in design.parameters])
        pred = np.array([cand.std[p] for p in design.parameters])
        ratio = sd / pred
        own = np.median([[r.std[p] for p in design.parameters] for r in ok], axis=0)  # the estimator's CR std
        out[name] = {"converged": len(ok), "seeds": seeds,
                     "estimator_std_over_predicted": dict(zip(design.parameters, own / pred)),
                     "sample_std": dict(zip(design.parameters, sd)),
                     "predicted_std": dict(zip(design.parameters, pred)),
                     "sample_over_predicted": dict(zip(design.parameters, ratio)),
                     "max_deviation": float(np.max(np.abs(ratio - 1.0))),
                     "sample_worst_rel": float(np.max(sd / np.abs(values))),
                     "predicted_worst_rel": cand.worst,
                     "mean_offset_over_std": dict(zip(design.parameters, (est.mean(axis=0) - values) / pred))}
    return out


def run_case(name: str, quick: bool, seeds: int, out_dir=None) -> dict:
    cases = {"fighter": fighter, "hfb320": hfb, "short_period": short_period}
    if name not in cases:
        raise SystemExit(f"--cases: {name!r} is not one of {list(cases)}")
    model, kw, schedule = cases[name](quick)
    t = time.perf_counter()
    d = inputs.design(model, **kw)
    seconds = time.perf_counter() - t
    print(f"\n## {name}: {d.how}\n")
    print(d.table())
    worst = {n: c.worst for n, c in d.candidates.items()}
    mc = monte_carlo(model, d, kw["noise"], schedule, seeds)
    predicted_rank = sorted(worst, key=worst.get)
    sample_rank = sorted(mc, key=lambda n: mc[n]["sample_worst_rel"])
    d.plot(path=os.path.join(out_dir or C.RESULTS, f"input_design_{name}{'_quick' if quick else ''}.png"))
    return {"how": d.how, "design_s": seconds, "active": d.active, "worst_rel": worst,
            "over_3211": worst["3211"] / worst["designed"], "over_multisine": worst["multisine"] / worst["designed"],
            "rel_std": {n: c.rel_std for n, c in d.candidates.items()},
            "limits": {n: c.ratios for n, c in d.candidates.items()},
            "steps": d.steps, "objective": d.objective, "monte_carlo": mc,
            "predicted_rank": predicted_rank, "sample_rank": sample_rank, "rank_agrees": predicted_rank == sample_rank}


def cold_timing(harmonics: int) -> dict:
    """The two-input 30-harmonic design in a fresh process, compile cache off."""
    code = ("import sys, time, json; sys.argv=['x']; t=time.perf_counter(); import input_design as B, "
            "_common as C\n"
            "with C.compile_cache_off():\n"
            f"    m, kw, _ = B.hfb(False, two_inputs=True, harmonics={harmonics}); t1=time.perf_counter()\n"
            "    from ped_jax import inputs; d = inputs.design(m, **kw)\n"
            "print(json.dumps({'design_s': time.perf_counter()-t1, 'with_import_s': time.perf_counter()-t, "
            "'harmonics': [len(f) for f in d.frequencies], 'steps': d.steps.tolist()}))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=C.HERE, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--cases", default=None, help="fighter, hfb320, short_period (default: fighter,hfb320; "
                    "--quick: short_period)")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    seeds = args.seeds or (8 if args.quick else 100)
    cases = args.cases or ("short_period" if args.quick else "fighter,hfb320")
    report = {"machine": C.machine(), "targets": TARGETS, "seeds": seeds, "cases": {}}
    for name in cases.split(","):
        report["cases"][name] = run_case(name, args.quick, seeds, args.out)
    if not args.quick:
        report["cold_two_input_30_harmonics"] = cold_timing(30)
    rows = []
    for name, r in report["cases"].items():
        dev = max(r["monte_carlo"][n]["max_deviation"] for n in r["monte_carlo"])
        rows.append([name, f"{100 * r['worst_rel']['designed']:.3g} %", f"{r['over_3211']:.2f}×",
                     f"{r['over_multisine']:.2f}×", f"{100 * dev:.0f} %", "yes" if r["rank_agrees"] else "no",
                     ", ".join(r["active"])])
    print("\n" + C.machine_line(report["machine"]) + "\n")
    print(C.markdown_table(["case", "worst rel. CR (designed)", "3211 / designed", "multisine / designed",
                            "MC: largest |sample/predicted - 1|", "ranking as predicted", "active limits"], rows))
    if "cold_two_input_30_harmonics" in report:
        print(f"\ncold design, 20 s two-input multisine, 30 harmonics per input: "
              f"{report['cold_two_input_30_harmonics']['design_s']:.1f} s")
    path = C.write_json(f"input_design{'_quick' if args.quick else ''}.json", report, args.out)
    print(f"\nwrote {path}")
    return report


if __name__ == "__main__":
    main()
