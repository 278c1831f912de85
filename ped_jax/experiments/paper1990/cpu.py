"""The CPU claim: decoupled against completely coupled time per Jacobian and per iteration.

The paper: "Due to this reduction of model complexity [fewer sensitivity equations], the CPU
time consumption is also reduced to about 50 % as compared with the completely coupled case."

Measured on the estimation problem itself, set up as :func:`ped_jax.estimate` sets it up
(through the engine's documented internal seam, :mod:`ped_jax._seam`): the weighted
residuals (one simulation) and their Jacobian, dense (``jax.jacfwd`` through the scan) and
structured (the sensitivity equations, compressed when completely decoupled). The coupling
is data, so each function is compiled once and serves both couplings. An iteration of the
Gauss-Newton estimator evaluates one simulation and one Jacobian; its 6 x 6 step costs
nothing beside them. Medians over interleaved rounds, in one process.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from ..._compile import program
from ..._model._coupling import Coupling
from ..._seam import functions, prepare_problem

COUPLINGS = ("coupled", "decoupled")
PARTS = ("residual", "jacobian_dense", "jacobian_structured")


def _timed(fn, args, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        jax.block_until_ready(fn(*args))
    return (time.perf_counter() - t0) / n


def timing_problem(model, maneuver, start) -> dict:
    """The residual and the two Jacobians, each jitted and compiled (the first call, timed), with
    their arguments per coupling: what :func:`decoupling_cpu` times."""
    prep = prepare_problem(model, maneuver, start=start)
    f = functions(prep)
    ny = len(model.outputs)
    # built on the host and transferred (jnp operations compiled a program per operation and
    # shape), on the device before the timing as before
    W = jax.device_put(np.broadcast_to(np.eye(ny), (len(prep.data), ny, ny)))
    KO = {"coupled": Coupling.coupled(model.states).KO, "decoupled": Coupling.decoupled(model.states).KO}
    args = {c: (prep.z0, jax.device_put(np.asarray(KO[c], np.float64)), W, prep.setup.tr,
                prep.setup.fixed_values, prep.data) for c in COUPLINGS}
    fns = {k: program(f[k], jit=jax.jit) for k in PARTS}
    compile_s = {}
    for k, fn in fns.items():
        compile_s[k] = _timed(fn, args["coupled"], 1)  # compiles: the coupling is data
        for c in COUPLINGS:
            _timed(fn, args[c], 2)
    return {"model": model.name, "free_parameters": int(prep.z0.shape[0]), "samples": int(maneuver.n_samples),
            "functions": fns, "arguments": args, "compile_s": compile_s}


def decoupling_cpu(model, maneuver, start, repeats: int = 7, batch: int = 20, problem: dict | None = None) -> dict:
    """Seconds per residual and per Jacobian, completely coupled and completely decoupled.

    Returns ``per_call_ms[part][coupling]``, ``compile_s[part]`` and the ratios decoupled /
    coupled: ``jacobian_dense``, ``jacobian_structured``, ``iteration_dense`` and
    ``iteration_structured`` (residual + Jacobian), and ``iteration_structured_vs_dense``
    (decoupled structured against coupled dense: the best of each).  ``problem``: the
    :func:`timing_problem` of the same model, maneuver and start, if made already (its compile
    times are then those it measured).
    """
    problem = problem or timing_problem(model, maneuver, start)
    fns, args = problem["functions"], problem["arguments"]
    times = {(k, c): [] for k in PARTS for c in COUPLINGS}
    for _ in range(repeats):
        for (k, c), ts in times.items():
            ts.append(_timed(fns[k], args[c], batch))
    ms = {k: {c: 1e3 * float(np.median(times[(k, c)])) for c in COUPLINGS} for k in PARTS}

    def per_iteration(jac, c):
        return ms["residual"][c] + ms[jac][c]

    ratios = {
        "jacobian_dense": ms["jacobian_dense"]["decoupled"] / ms["jacobian_dense"]["coupled"],
        "jacobian_structured": ms["jacobian_structured"]["decoupled"] / ms["jacobian_structured"]["coupled"],
        "iteration_dense": (per_iteration("jacobian_dense", "decoupled")
                            / per_iteration("jacobian_dense", "coupled")),
        "iteration_structured": (per_iteration("jacobian_structured", "decoupled")
                                 / per_iteration("jacobian_structured", "coupled")),
        "iteration_structured_vs_dense": (per_iteration("jacobian_structured", "decoupled")
                                          / per_iteration("jacobian_dense", "coupled")),
    }
    return {"model": problem["model"], "free_parameters": problem["free_parameters"],
            "samples": problem["samples"], "per_call_ms": ms, "compile_s": problem["compile_s"],
            "ratios": ratios, "repeats": repeats, "batch": batch,
            "backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()]}


__all__ = ["COUPLINGS", "PARTS", "decoupling_cpu", "timing_problem"]
