"""A design from checked arguments: the problem, the optimisation, the comparison inputs, the report."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._model._coupling import resolve_coupling
from .._model._fingerprint import fingerprint
from .._model._model import Model
from .._oem._problem import Problem, check_method
from ._family import Multisines, Steps
from ._information import CRITERIA, Arrays, Spec
from ._optimise import feasible, optimise
from ._report import Candidate, InputDesign

ACTIVE_TOL = 1e-3  # a limit used to within 0.1 % is active
SHARPNESS = 100.0  # of the smooth maxima of the limits, in units of the maximum


@dataclasses.dataclass(frozen=True)
class Request:
    """A design's checked arguments (see :func:`ped_jax.inputs.design`)."""

    model: Model
    parameters: tuple[str, ...]
    noise: dict[str, float]
    t: np.ndarray
    family: Multisines | Steps
    input_names: tuple[str, ...]
    peak: np.ndarray
    rms: np.ndarray | None
    excursions: dict[str, float]
    criterion: str
    targets: tuple[str, ...]
    weights: dict[str, float]
    coupling: object
    closed_loop: Callable | None
    initial_state: dict[str, float]
    base_inputs: dict[str, float]
    integrator: str
    starts: int
    seed: int
    max_steps: int
    t_start: float
    period: float
    comparisons: dict[str, np.ndarray]


def _spec_and_arrays(r: Request) -> tuple[Spec, Arrays]:
    model = r.model
    free = r.parameters
    fixed = tuple(n for n in model.parameter_names if n not in free)
    problem = Problem(model, model.structure_key, free, fixed, (0,) * len(free), check_method(r.integrator),
                      "diagonal")
    values = model.default_params()
    theta = np.array([values[n] for n in free], np.float64)
    scale = np.where(theta != 0.0, np.abs(theta), 1.0)
    designed = () if r.closed_loop is not None else tuple(model.inputs.index(n) for n in r.input_names)
    spec = Spec(problem, r.family, designed, tuple(model.states.index(s) for s in r.excursions), r.rms is not None,
                None if r.closed_loop is None else fingerprint(r.closed_loop), r.closed_loop)
    targets = np.array([n in r.targets for n in free], np.float64)
    N, m = r.t.size, len(r.input_names)
    U0 = np.zeros((N, len(model.inputs)))
    for n, value in r.base_inputs.items():
        U0[:, model.inputs.index(n)] = value
    window = np.zeros(N)
    k0 = r.family.k0
    window[k0:k0 + int(round(r.period / (r.t[1] - r.t[0]))) + 1] = 1.0
    arrays = Arrays(
        theta=theta, fixed=np.array([values[n] for n in fixed], np.float64),
        KO=np.asarray(resolve_coupling(r.coupling, model.states).KO, np.float64),
        x0=np.array([r.initial_state.get(s, 0.0) for s in model.states], np.float64), U0=U0,
        h=np.float64(r.t[1] - r.t[0]), inv_var=np.array([r.noise[o] ** -2 for o in model.outputs]),
        peak=np.asarray(r.peak, np.float64), rms=np.ones(m) if r.rms is None else np.asarray(r.rms, np.float64),
        window=window, excursion=np.array([r.excursions[s] for s in r.excursions], np.float64),
        X_base=np.zeros((N, len(model.states))), U_base=U0, scale=scale,
        weights=targets * np.array([r.weights.get(n, 1.0) for n in free]), targets=targets,
        criterion=np.float64(CRITERIA.index(r.criterion)), sharpness=np.float64(SHARPNESS),
    )
    return spec, arrays


def _candidate(r: Request, spec: Spec, arrays: Arrays, name: str, v: np.ndarray, fill: bool) -> Candidate:
    v, (U, X, Y, M, _), scale, ratios = feasible(spec, arrays, v, fill=fill)
    std, rel = _bounds(r, arrays, M)
    worst = max(r.targets, key=lambda n: rel[n])
    named = {"peak": r.input_names, "rms": r.input_names, "excursion": tuple(r.excursions)}
    table = {k: dict(zip(named[k], map(float, a))) for k, a in ratios.items()}
    active = tuple(f"{k} {n}" for k, d in table.items() for n, x in d.items() if x >= 1.0 - ACTIVE_TOL)
    return Candidate(name, v, U, X, Y, M, std, rel, rel[worst], worst, scale, table, active)


def _bounds(r: Request, arrays: Arrays, M: np.ndarray) -> tuple[dict, dict]:
    s = np.asarray(arrays.scale)
    try:
        cov = np.linalg.inv(s[:, None] * M * s[None, :]) * s[:, None] * s[None, :]
        sd = np.sqrt(np.where(np.diag(cov) > 0, np.diag(cov), np.inf))
    except np.linalg.LinAlgError:
        sd = np.full(len(r.parameters), np.inf)
    theta = np.asarray(arrays.theta)
    rel = np.where(theta != 0, sd / np.where(theta != 0, np.abs(theta), 1.0), np.inf)
    return dict(zip(r.parameters, map(float, sd))), dict(zip(r.parameters, map(float, rel)))


def _score(r: Request, c: Candidate) -> float:
    """The exact criterion of a candidate (lower is better), to pick the best start."""
    if r.criterion == "worst":
        return c.worst
    if r.criterion == "A":
        return sum(r.weights.get(n, 1.0) * c.rel_std[n] ** 2 for n in r.targets)
    sign, logdet = np.linalg.slogdet(c.information)
    return -logdet if sign > 0 else np.inf


def run(r: Request) -> InputDesign:
    """Optimise from ``r.starts`` starts at once, keep the best after the exact limits, assess the comparisons."""
    began = time.perf_counter()
    spec, arrays = _spec_and_arrays(r)
    zero = np.zeros((r.t.size, len(r.input_names)))
    base = feasible(spec, arrays, zero, fill=False)[1]
    # the zero-input response
    arrays = eqx.tree_at(lambda a: (a.U_base, a.X_base), arrays, (np.asarray(base[0]), np.asarray(base[1])))
    W, steps = (np.asarray(a) for a in optimise(spec, r.max_steps, arrays,
                                                 jnp.asarray(r.family.starts(r.starts, r.seed))))
    scored = []
    for i, w in enumerate(W):  # each start's input onto its limits exactly, then its exact criterion
        s = np.asarray(r.family.signal(w))
        if np.all(np.isfinite(s)) and np.abs(s).max() > 0:
            c = _candidate(r, spec, arrays, "designed", s, fill=True)
            scored.append((_score(r, c), i, c))
    if not scored:
        raise ValueError("design: every start diverged; check the model, the limits and initial_state")
    objective = np.full(len(W), np.inf)
    for score, i, _ in scored:
        objective[i] = score
    _, i_best, best = min(scored, key=lambda x: x[0])
    best_w, f = W[i_best], objective
    candidates = {"designed": best}
    for name, v in r.comparisons.items():
        candidates[name] = _candidate(r, spec, arrays, name, v, fill=False)
    return _report(r, candidates, best_w, f, steps, time.perf_counter() - began)


def _report(r: Request, candidates: dict, w: np.ndarray, f, steps, seconds: float) -> InputDesign:
    model, best = r.model, candidates["designed"]
    extra = {}
    if isinstance(r.family, Multisines):
        amps, phases = r.family.amplitudes_phases(w)
        # the raw amplitudes times the scale that put each input on its limits
        extra = dict(frequencies=tuple(np.asarray(k) / r.period for k in r.family.harmonics),
                     amplitudes=tuple(a * s for a, s in zip(amps, best.scale)), phases=phases)
    else:
        extra = dict(levels=r.family.levels(w) * best.scale[:, None], step=r.family.n_per_step * (r.t[1] - r.t[0]))
    coupling = resolve_coupling(r.coupling, model.states)
    loop = "closed loop (the design drives the loop's input)" if r.closed_loop is not None else "open loop"
    how = f"{loop}, information of the {coupling.label} equations"
    values = model.default_params()
    return InputDesign(
        t=r.t, u=best.v, input_names=r.input_names, family=r.family.name, criterion=r.criterion, how=how,
        parameters=r.parameters, values={n: float(values[n]) for n in r.parameters}, targets=r.targets,
        candidates=candidates, active=best.active, t_start=r.t_start, period=r.period,
        objective=np.asarray(f), steps=np.asarray(steps), seconds=seconds, model_inputs=model.inputs,
        states=model.states, outputs=model.outputs, initial_state={s: float(r.initial_state.get(s, 0.0))
                                                                    for s in model.states}, **extra)
