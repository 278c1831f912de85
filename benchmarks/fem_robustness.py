"""The filter error method from poor starts (issue 24 items 1 and 2).

Two cases:

- ``gust``: the lateral gust example (``ped_jax.examples.lateral_gust_maneuver``, seeds
  0..15), the twelve derivatives started 30-50 % off the truth (offsets and signs drawn
  per seed), process noise in β, p, r.  Estimated (a) by ``estimate_fem`` alone from that
  start, and (b) by the output error method's default schedule (decoupled, then coupled)
  and the filter error method started from its result (``estimate_fem(..., start=oem)``).
  Reported: status, iterations (OEM and FEM), and the rms of the standardised errors
  (estimate - truth) / CR std over the seeds that converged.
- ``unstable``: the built-in unstable fighter, noise free, F_q fixed at 5e-6, from the
  start offsets 60-125 % (Gauss-Newton and Levenberg-Marquardt): iterations.

    python benchmarks/fem_robustness.py            # both (a few minutes)
    python benchmarks/fem_robustness.py --seeds 4  # fewer seeds
"""

from __future__ import annotations

import argparse

import _common as C  # noqa: F401  (puts the repository on sys.path)
import numpy as np

import ped_jax as pj
from ped_jax import examples

TRUTH = examples.LATERAL_TRUTH
NOISE = ["beta", "p", "r"]
UNSTABLE_OFFSETS = {"Za": 60.0, "Zeta": 50.0, "Ma": 70.0, "Mq": 100.0, "Meta": 125.0}


def gust_start(seed: int) -> dict[str, float]:
    rng = np.random.default_rng(100 + seed)
    signs = rng.choice([-1, 1], len(TRUTH))
    return {k: v * (1 + s * rng.uniform(0.3, 0.5)) for (k, v), s in zip(TRUTH.items(), signs)}


def _z(r) -> np.ndarray:
    return np.array([(r.params[k] - v) / r.std[k] for k, v in TRUTH.items()])


def gust(seeds: int, max_iterations: int) -> dict:
    model = examples.lateral_model()
    rows = []
    for seed in range(seeds):
        man, start = examples.lateral_gust_maneuver(seed), gust_start(seed)
        alone = pj.estimate_fem(model, man, start=start, process_noise=NOISE, max_iterations=max_iterations)
        oem = pj.estimate(model, man, start=start)
        fem = pj.estimate_fem(model, man, start=oem, process_noise=NOISE, max_iterations=max_iterations)
        row = dict(seed=seed, alone=(alone.status.value, alone.iterations), oem=(oem.status.value, oem.iterations),
                   fem=(fem.status.value, fem.iterations - oem.iterations), total=fem.iterations,
                   z=_z(fem).tolist(), F={s: fem.params[f"F_{s}"] for s in NOISE})
        print(seed, row["alone"], row["oem"], row["fem"], "total", row["total"],
              "max|z| %.2f" % np.abs(row["z"]).max(), {k: round(v, 5) for k, v in row["F"].items()}, flush=True)
        rows.append(row)
    ok = [r for r in rows if r["fem"][0] == "converged" and r["total"] <= 40]
    z = np.array([r["z"] for r in rows if r["fem"][0] == "converged"])
    out = dict(rows=rows, converged_le_40=len(ok), seeds=seeds,
               alone_converged=sum(r["alone"][0] == "converged" for r in rows),
               rms_z=float(np.sqrt(np.mean(z ** 2))) if z.size else float("nan"),
               rms_z_per_parameter=dict(zip(TRUTH, np.sqrt(np.mean(z ** 2, axis=0)).tolist())) if z.size else {})
    print(f"gust: OEM -> FEM converged in <= 40 iterations on {out['converged_le_40']} of {seeds}; FEM alone "
          f"converged on {out['alone_converged']}; rms of the standardised errors {out['rms_z']:.3f}")
    return out


def unstable() -> dict:
    import sys
    sys.path.insert(0, str(C.ROOT / "tests"))
    import helpers as H
    model, man = H.unstable_model(), examples.unstable_linear_maneuver()
    start = H.offsets(H.UNSTABLE_TRUTH, UNSTABLE_OFFSETS)
    out = {}
    for method in ("gauss-newton", "levenberg-marquardt"):
        r = pj.estimate_fem(model, man, start=start, process_noise={"q": 5e-6}, fixed=["F_q"], method=method,
                            max_iterations=100)
        out[method] = (r.status.value, r.iterations)
        print("unstable, noise free, F_q fixed:", method, r.status.value, r.iterations, flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--max-iterations", type=int, default=40)
    ap.add_argument("--case", choices=["gust", "unstable", "both"], default="both")
    a = ap.parse_args()
    res = {}
    if a.case in ("unstable", "both"):
        res["unstable"] = unstable()
    if a.case in ("gust", "both"):
        res["gust"] = gust(a.seeds, a.max_iterations)
    C.write_json("fem_robustness", res) if hasattr(C, "write_json") else None


if __name__ == "__main__":
    main()
