"""The built-in linear demo: coupled OEM diverges, decoupled OEM converges."""

from __future__ import annotations

import time

from .._oem._estimate import estimate
from ..examples import UNSTABLE_TRUTH, unstable_linear_maneuver, unstable_linear_model

START_OFFSETS_PCT = {"Za": 60.0, "Zeta": 50.0, "Ma": 70.0, "Mq": 100.0, "Meta": 125.0}
NOISE = {"alpha": 2e-4, "q": 5e-4, "theta": 1e-4}


def run(print_fn=print) -> dict:
    """Estimate the unstable linear fighter with three schedules; print a table."""
    model = unstable_linear_model()
    man = unstable_linear_maneuver(noise=NOISE, seed=1)
    start = {k: v * (1 + START_OFFSETS_PCT[k] / 100) for k, v in UNSTABLE_TRUTH.items()}
    schedules = {
        "coupled": [("coupled", 9)],
        "decoupled": [("decoupled", 9)],
        "decoupled -> q decoupled": [("decoupled", 3), ("q decoupled", 6)],
    }
    print_fn(f"unstable linear fighter: 236 samples at 0.0125 s, time to double "
             f"{_time_to_double(model):.3f} s, start offsets 50-125 %")
    results = {}
    for label, sched in schedules.items():
        print_fn(f"\n-- {label}")
        t0 = time.perf_counter()
        r = estimate(model, man, start=start, schedule=sched)
        results[label] = (r, time.perf_counter() - t0)
        print_fn(f"   {r.message}")
    names = list(UNSTABLE_TRUTH)
    head = f"{'schedule':<26}{'status':<16}{'iter':>5}" + "".join(f"{n + ' %':>10}" for n in names)
    print_fn("\nfinal offset from truth, % (CR std % below)\n" + head + "\n" + "-" * len(head))
    for label, (r, _) in results.items():
        print_fn(f"{label:<26}{r.status.value:<16}{r.iterations:>5}" + "".join(
            f"{100 * (r.params[n] / UNSTABLE_TRUTH[n] - 1):>10.3f}" for n in names))
        print_fn(f"{'':<47}" + "".join(f"{r.rel_std_pct[n]:>10.3f}" for n in names))
    return {k: r for k, (r, _) in results.items()}


def _time_to_double(model) -> float:
    import numpy as np

    lam = np.linalg.eigvals(model.matrices()[0]).real.max()
    return float(np.log(2) / lam)
