"""`estimate` and `estimate_batch`: the coupling schedule around the OEM stages."""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterable, Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._coupling import Coupling, resolve_coupling
from ._maneuver import Maneuver
from ._model import Model
from ._oem import (
    CONVERGED, DIVERGED, MAX_ITERATIONS, SINGULAR, SKIPPED, SOLVERS, Settings,
    covariance, information, run_stage,
)
from ._problem import (
    Structure, Transform, check_coupling, check_method, describe_divergence, make_transform,
    measured_channels, noise_covariance, prepare, residuals, transform_kinds,
)
from ._per_maneuver import layout, qualified
from ._structured import check_jacobian, make_sparsity
from ._results import EstimationResult, History, StageRecord, Status

logger = logging.getLogger("ped_jax")

_CODE = {CONVERGED: Status.CONVERGED, MAX_ITERATIONS: Status.MAX_ITERATIONS,
         DIVERGED: Status.DIVERGED, SINGULAR: Status.SINGULAR}
_COVARIANCES = ("diagonal", "full")
SINGULAR_RCOND = 1e-12  # smallest/largest eigenvalue of the scaled information matrix
DEFAULT_DECOUPLED_ITERATIONS = 4
DEFAULT_MAX_ITERATIONS = 20

ScheduleSpec = Sequence[tuple[Coupling | str | Iterable[Iterable[str]], int]]


# -- the pure, jittable and vmappable solve -----------------------------------------
def _solve(struct, schedule, method, settings, z0, fixed, tr, data):
    Z = jnp.concatenate([d.Z for d in data])
    floor = (1e-9 * jnp.sqrt(jnp.mean(Z * Z, axis=0)) + 1e-150) ** 2
    stages = []
    z, active = z0, jnp.array(True)
    final = jnp.array(-1)
    for s, (coupling, n_iter) in enumerate(schedule):
        out = run_stage(struct, coupling, method, settings, n_iter, z, fixed, tr, data, floor, active)
        usable = active & (out.status != DIVERGED)
        z = jnp.where(usable, out.z, z)
        final = jnp.where(usable, s, final)
        active = usable & (out.status != SINGULAR)
        stages.append(out)

    theta = tr.theta(struct.kinds, z)
    ny, nf = len(struct.model.outputs), struct.n_free

    def branch(s):
        def at_stage(_):
            coupling = schedule[s][0]
            R = stages[s].R
            es, _ = residuals(struct, coupling, theta, fixed, data)
            return information(struct, coupling, theta, fixed, data, R), R, es
        return at_stage

    def nothing(_):
        es, _ = residuals(struct, schedule[0][0], theta, fixed, data)
        return jnp.full((nf, nf), jnp.nan), noise_covariance(struct, es, floor), es

    branches = [nothing] + [branch(s) for s in range(len(schedule))]
    Mfi, R, es = jax.lax.switch(final + 1, branches, None)
    cov = covariance(Mfi)
    return dict(theta=theta, final=final, information=Mfi, cov=cov, R=R, residuals=es, stages=stages)


_solve_jit = eqx.filter_jit(_solve)


@eqx.filter_jit
def _solve_batch(struct, schedule, method, settings, z0, fixed, tr, data):
    def one(z, t, d):
        return _solve(struct, schedule, method, settings, z, fixed, t, d)

    return jax.vmap(one)(z0, tr, data)


# -- setting up ----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Setup:
    struct: Structure
    schedule: tuple
    method: str
    settings: Settings
    maneuvers: tuple
    start: dict  # free name (qualified for per-maneuver) -> start value
    maneuver_free: tuple  # qualified names of the free per-maneuver parameters
    maneuver_values: dict  # maneuver -> per-maneuver parameter -> start value
    z0: jax.Array
    fixed_values: jax.Array
    tr: Transform


@dataclasses.dataclass(frozen=True)
class _Options:
    start: Mapping[str, float] | None
    fixed: Sequence[str]
    schedule: object
    method: str
    covariance: str
    integrator: str
    max_iterations: int
    rtol: float
    divergence_factor: float
    initial_states: object
    output_biases: object
    state_biases: object
    R_per_maneuver: bool
    jacobian: str = "dense"


def _as_maneuvers(maneuvers) -> tuple[Maneuver, ...]:
    if isinstance(maneuvers, Maneuver):
        return (maneuvers,)
    if isinstance(maneuvers, Iterable) and not isinstance(maneuvers, (str, Mapping)):
        ms = tuple(maneuvers)
        if ms and all(isinstance(m, Maneuver) for m in ms):
            return ms
    raise TypeError("maneuvers: expected a Maneuver or a non-empty sequence of Maneuvers")


def resolve_schedule(model: Model, schedule, maneuvers: Sequence[Maneuver], max_iterations: int):
    """The schedule as ((Coupling, iterations), ...), checked against the data."""
    if schedule is None:
        measured = all(len(measured_channels(model, m)) == len(model.states) for m in maneuvers)
        schedule = (
            [("decoupled", DEFAULT_DECOUPLED_ITERATIONS), ("coupled", max_iterations)]
            if measured else [("coupled", max_iterations)]
        )
    elif isinstance(schedule, (Coupling, str)):
        schedule = [(schedule, max_iterations)]
    out = []
    for k, stage in enumerate(schedule):
        if not (isinstance(stage, (tuple, list)) and len(stage) == 2):
            raise TypeError(f"schedule[{k}]: expected (coupling, iterations), got {stage!r}")
        spec, n = stage
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"schedule[{k}]: iterations must be an integer >= 1, got {n!r}")
        try:
            coupling = resolve_coupling(spec, model.states)
        except (TypeError, ValueError) as err:
            raise type(err)(f"schedule[{k}]: {err}") from None
        check_coupling(model, maneuvers, coupling)
        out.append((coupling, int(n)))
    if not out:
        raise ValueError("schedule: needs at least one (coupling, iterations) stage")
    return tuple(out)


def _setup(model, maneuvers, o: _Options) -> tuple[_Setup, list]:
    if not isinstance(model, Model):
        raise TypeError(f"model: expected a ped_jax.Model, got {type(model).__name__}")
    maneuvers = _as_maneuvers(maneuvers)
    names = model.parameter_names
    start = dict(o.start or {})
    for n, v in start.items():
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(float(v)):
            raise ValueError(f"start[{n!r}]: expected a finite number, got {v!r}")
    fixed = [o.fixed] if isinstance(o.fixed, str) else list(o.fixed or ())
    if o.method not in SOLVERS:
        raise ValueError(f"method: {o.method!r} is not one of {list(SOLVERS)}")
    if o.covariance not in _COVARIANCES:
        raise ValueError(f"covariance: {o.covariance!r} is not one of {list(_COVARIANCES)}")
    mi = o.max_iterations
    if isinstance(mi, bool) or not isinstance(mi, int) or mi < 1:
        raise ValueError(f"max_iterations: must be an integer >= 1, got {mi!r}")
    if not 0 < float(o.rtol) < 1:
        raise ValueError(f"rtol: must be in (0, 1), got {o.rtol}")
    check_method(o.integrator)
    check_jacobian(o.jacobian)
    sched = resolve_schedule(model, o.schedule, maneuvers, mi)
    data = prepare(model, maneuvers, o.divergence_factor)

    free = tuple(n for n in names if model.parameters[n].free and n not in fixed)
    fixed_names = tuple(n for n in names if n not in free)
    lay, data, used = layout(model, maneuvers, data, len(free), o.initial_states, o.output_biases,
                             o.state_biases, start, fixed)
    for field, keys in (("start", start), ("fixed", fixed)):
        for n in keys:
            if n not in names and n not in used:
                raise ValueError(
                    f"{field}: {n!r} is not a parameter of model {model.name!r} nor a per-maneuver "
                    f"parameter; parameters are {list(names)}"
                    + (f", per-maneuver {list(lay.names)}" if lay.names else "")
                )
    if not free and not lay.free:
        raise ValueError("fixed: every parameter is fixed; nothing to estimate")
    values = {**model.default_params(), **{k: float(v) for k, v in start.items() if k in names}}
    struct = Structure(model, id(model), free, fixed_names, transform_kinds(model, free) + (0,) * len(lay.free),
                       o.integrator, o.covariance, len(lay.free), bool(o.R_per_maneuver))
    theta0 = np.concatenate([np.array([values[n] for n in free], dtype=np.float64), lay.start])
    tr, z0 = make_transform(model, free, theta0, lay.scale)
    if o.jacobian == "structured":
        struct = dataclasses.replace(struct, jacobian="structured", sparsity=make_sparsity(
            struct, theta0[:len(free)], [values[n] for n in fixed_names], data))
    setup = _Setup(
        struct=struct, schedule=sched, method=o.method, settings=Settings(rtol=float(o.rtol)),
        maneuvers=maneuvers, start=dict(zip(free + lay.free, theta0.tolist())),
        maneuver_free=lay.free, maneuver_values=lay.values, z0=z0,
        fixed_values=jnp.asarray([values[n] for n in fixed_names], dtype=jnp.float64), tr=tr,
    )
    return setup, data


def estimate(
    model: Model,
    maneuvers: Maneuver | Sequence[Maneuver],
    start: Mapping[str, float] | None = None,
    fixed: Sequence[str] = (),
    schedule: ScheduleSpec | Coupling | str | None = None,
    method: str = "gauss-newton",
    *,
    initial_states: Sequence[str] | Mapping[str, float] | None = None,
    output_biases: Sequence[str] | Mapping[str, float] | None = None,
    state_biases: Sequence[str] | Mapping[str, float] | None = None,
    covariance: str = "diagonal",
    R_per_maneuver: bool = False,
    integrator: str = "rk4",
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    rtol: float = 1e-6,
    divergence_factor: float = 10.0,
    jacobian: str = "dense",
) -> EstimationResult:
    """Estimate the model parameters from one or several maneuvers (output error, ML).

    Arguments:
        model: a :class:`Model` or :class:`LinearModel`.
        maneuvers: one :class:`Maneuver` or several, estimated jointly: the model
            parameters are shared, states are re-initialised for each.
        start: start values by parameter name (default: the model's values).  A
            per-maneuver parameter is named plain (all maneuvers) or qualified,
            ``"x0_q[m2]"`` (one maneuver).
        fixed: names of parameters held at their start values (same naming).
        schedule: ``[(coupling, iterations), ...]``; a coupling is a :class:`Coupling`,
            ``"decoupled"``, ``"coupled"``, ``"q decoupled"`` or a list of groups.
            Each stage runs until converged or its iteration count; a stage whose
            simulation diverges falls back to the previous stage.  Default:
            decoupled for 4 iterations then coupled (coupled only where a state is
            not measured).
        method: ``"gauss-newton"`` or ``"levenberg-marquardt"`` (optimistix).
        initial_states: states whose initial value ``x0_<state>`` is estimated per
            maneuver (start: the first measured sample, or the value given here).
            The others are fixed at the first measured sample or
            ``Maneuver.initial_state``.
        output_biases: outputs with a per-maneuver bias ``bias_<output>`` added
            (a sensor offset); start 0 or the value given.
        state_biases: states with a per-maneuver bias ``bias_<state>_dot`` added to
            their state equation (a trim error); start 0 or the value given.
        covariance: measurement noise covariance R, ``"diagonal"`` or ``"full"``.
        R_per_maneuver: one R per maneuver instead of a common one.
        integrator: ``"rk4"``, ``"rk2"`` or ``"euler"`` at the sample rate.
        max_iterations: iterations of a stage given without a count.
        rtol: convergence on the relative parameter change.
        divergence_factor: a state more than this many times its measured
            amplitude away from its measurement counts as diverged.
        jacobian: ``"dense"`` (``jacfwd`` through the integration) or
            ``"structured"``: forward sensitivities that exploit the coupling
            groups (a parameter moves only the states of the groups whose
            equations it enters), the same values at a lower cost when decoupled.
    """
    o = _Options(start, fixed, schedule, method, covariance, integrator, max_iterations, rtol,
                 divergence_factor, initial_states, output_biases, state_biases, R_per_maneuver,
                 jacobian)
    setup, data = _setup(model, maneuvers, o)
    settings = dataclasses.replace(setup.settings, progress=logger.isEnabledFor(logging.INFO))
    out = _solve_jit(setup.struct, setup.schedule, setup.method, settings,
                     setup.z0, setup.fixed_values, setup.tr, data)
    out = jax.tree_util.tree_map(np.asarray, out)
    result = _to_result(setup, out, data)
    logger.info("%s after %d iterations (%s)", result.status.value, result.iterations, result.coupling)
    if result.fallback:
        logger.warning("fallback: %s", result.fallback)
    return result


def estimate_batch(
    model: Model,
    maneuvers: Sequence[Maneuver],
    start: Mapping[str, float] | None = None,
    fixed: Sequence[str] = (),
    schedule: ScheduleSpec | Coupling | str | None = None,
    method: str = "gauss-newton",
    *,
    initial_states: Sequence[str] | Mapping[str, float] | None = None,
    output_biases: Sequence[str] | Mapping[str, float] | None = None,
    state_biases: Sequence[str] | Mapping[str, float] | None = None,
    covariance: str = "diagonal",
    integrator: str = "rk4",
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    rtol: float = 1e-6,
    divergence_factor: float = 10.0,
    jacobian: str = "dense",
) -> list[EstimationResult]:
    """Estimate each maneuver on its own, all in one vmapped, jitted call.

    The maneuvers must have the same number of samples.  Arguments as for
    :func:`estimate` (per-maneuver parameters are named plain); returns one
    result per maneuver.
    """
    ms = _as_maneuvers(maneuvers)
    lengths = {m.n_samples for m in ms}
    if len(lengths) != 1:
        raise ValueError(f"maneuvers: estimate_batch needs equal lengths, got {sorted(lengths)} samples")
    o = _Options(start, fixed, schedule, method, covariance, integrator, max_iterations, rtol,
                 divergence_factor, initial_states, output_biases, state_biases, False, jacobian)
    setups, datas = zip(*(_setup(model, [m], o) for m in ms))
    s0 = setups[0]
    if s0.struct.sparsity is not None:  # one static sparsity for all: the union of the probes
        sp = s0.struct.sparsity
        for s in setups[1:]:
            sp = sp.union(s.struct.sparsity)
        s0 = dataclasses.replace(s0, struct=dataclasses.replace(s0.struct, sparsity=sp))
    stack = lambda *a: jnp.stack(a)  # noqa: E731
    z0 = jnp.stack([s.z0 for s in setups])
    tr = jax.tree_util.tree_map(stack, *[s.tr for s in setups])
    data = [jax.tree_util.tree_map(stack, *[d[0] for d in datas])]
    out = _solve_batch(s0.struct, s0.schedule, s0.method, s0.settings, z0, s0.fixed_values, tr, data)
    out = jax.tree_util.tree_map(np.asarray, out)
    return [
        _to_result(s, jax.tree_util.tree_map(lambda a: a[b], out), d)
        for b, (s, d) in enumerate(zip(setups, datas))
    ]


# -- results ---------------------------------------------------------------------------
def _to_result(setup: _Setup, out: dict, data) -> EstimationResult:
    struct, model = setup.struct, setup.struct.model
    free, nf = struct.free + setup.maneuver_free, struct.n_free
    theta = out["theta"]
    params = dict(zip(struct.fixed, np.asarray(setup.fixed_values).tolist()))
    params.update(dict(zip(free, theta.tolist())))
    maneuver_params = {
        m: {n: params.get(qualified(n, m), v) for n, v in vals.items()}
        for m, vals in setup.maneuver_values.items()
    }
    params = {n: params[n] for n in model.parameter_names}

    # History across stages: row 0 = start, then each accepted iteration.
    it, st, cp, cost, detR, step = [], [], [], [], [], []
    hist_theta = []
    records = []
    fallback, divergence = None, None
    final = int(out["final"])
    k = 0
    for s, ((coupling, n_iter), so) in enumerate(zip(setup.schedule, out["stages"])):
        code = int(so.status)
        rows = int(np.sum(np.isfinite(so.cost)))
        for r in range(rows):
            k += r > 0  # a stage's row 0 re-evaluates its start under the new coupling
            it.append(k)
            st.append(s)
            cp.append(coupling.label)
            cost.append(so.cost[r])
            detR.append(so.det_R[r])
            step.append(so.step_norm[r])
            hist_theta.append(so.theta[r])
        if code == SKIPPED:
            status, msg = "skipped", "not run: an earlier stage diverged or was singular"
        else:
            status = _CODE[code].value
            msg = _CODE[code].message
            if code == DIVERGED:
                where = _where(model, setup.maneuvers, data, so)
                msg = f"diverged: {where['text']}"
                if divergence is None or s > final:
                    divergence = {**where, "stage": s, "coupling": coupling.label}
                if s > 0 and final >= 0:
                    fallback = (
                        f"stage {s} ({coupling.label}) diverged ({where['text']}); estimates are "
                        f"from stage {final} ({setup.schedule[final][0].label})"
                    )
        records.append(StageRecord(coupling.label, coupling.group_names, n_iter,
                                   int(so.iterations) if code != SKIPPED else 0, status, msg))
    it_arr = np.array(it, dtype=int)
    history = History(
        iteration=it_arr, stage=np.array(st, dtype=int), coupling=tuple(cp),
        cost=np.array(cost), det_R=np.array(detR), step_norm=np.array(step),
        params={n: np.array([h[i] for h in hist_theta]) for i, n in enumerate(free)},
    )

    Mfi, cov = out["information"], out["cov"]
    singular = _singular(free, Mfi) if final >= 0 else []
    status, message = _final_status(records, final, singular)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0)) if final >= 0 else np.full(nf, np.nan)
    if singular:  # CR bounds of the identifiable parameters only
        keep = np.flatnonzero(~np.isin(np.array(free), singular))
        cov = np.full((nf, nf), np.nan)
        if keep.size:
            cov[np.ix_(keep, keep)] = np.asarray(covariance(jnp.asarray(Mfi[np.ix_(keep, keep)])))
        std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
        rel = 100.0 * std / np.abs(theta)
    np.fill_diagonal(corr, 1.0)

    e = [np.asarray(x) for x in out["residuals"]]
    yhat = [np.asarray(d.Z) - x for d, x in zip(data, e)]
    n_model = len(struct.free)
    maneuver_std = {m: {} for m in setup.maneuver_values}
    for q, sd in zip(setup.maneuver_free, std[n_model:]):
        name, m = q[:-1].split("[", 1)
        maneuver_std[m][name] = float(sd)
    R = np.asarray(out["R"])
    return EstimationResult(
        model=model.name, free=struct.free, fixed=struct.fixed, params=params,
        start={n: setup.start[n] for n in struct.free},
        std=dict(zip(struct.free, std[:n_model].tolist())),
        rel_std_pct=dict(zip(struct.free, rel[:n_model].tolist())),
        maneuver_free=setup.maneuver_free, maneuver_params=maneuver_params, maneuver_std=maneuver_std,
        correlation=corr, information=Mfi, R=R if struct.R_per_maneuver else R[0], outputs=model.outputs,
        maneuvers=tuple(m.name for m in setup.maneuvers), residuals=tuple(e),
        model_outputs=tuple(yhat), iterations=int(k), history=history,
        stages=tuple(records),
        coupling=setup.schedule[final][0].label if final >= 0 else "none",
        status=status, message=message, fallback=fallback, divergence=divergence,
    )


def _where(model, maneuvers, data, so) -> dict:
    """Maneuver, time and state of the first diverged maneuver of a stage."""
    idx = np.flatnonzero(so.div_maneuver)
    m = int(idx[0]) if idx.size else 0
    sample = int(so.div_sample[m])
    t = float(data[m].t0 + sample * data[m].h)
    return describe_divergence(model, maneuvers[m].name, t, sample, int(so.div_state[m]))


def _singular(free, M) -> list[str]:
    """Free parameters involved in a (near) singular information matrix."""
    d = np.sqrt(np.clip(np.diag(M), 0, None))
    if not np.all(np.isfinite(M)):
        return list(free)
    zero = [free[i] for i in np.flatnonzero(d <= 0)]
    s = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
    w, V = np.linalg.eigh(M * np.outer(s, s))
    small = w < SINGULAR_RCOND * max(w.max(), 1e-300)
    involved = {free[i] for j in np.flatnonzero(small) for i in np.flatnonzero(np.abs(V[:, j]) > 0.2)}
    return sorted(set(zero) | involved, key=free.index)


def _final_status(records, final, singular):
    if final < 0:
        return Status.DIVERGED, f"{records[0].message}; no estimation was possible"
    if singular:
        return Status.SINGULAR, f"{Status.SINGULAR.message}: {', '.join(singular)}"
    return Status(records[final].status), records[final].message
