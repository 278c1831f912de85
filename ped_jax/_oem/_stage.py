"""The output error method: optimistix steps on θ, relaxed R between them.

One OEM iteration simulates the model once at the solver's next point, with its
Jacobian (forward mode, :mod:`ped_jax._oem._jacobian`), sets R = (1/N) Σ e eᵀ from
those residuals, and lets the optimistix solver (Gauss-Newton or
Levenberg-Marquardt) take its step on the residuals weighted by R^-1/2.  The
solver sees the weighted residuals as the affine function r + J (z - z_k): exact
at z_k, the only point where a step evaluates it, so optimistix does the solving
without simulating the model a second time.  Gauss-Newton gets that problem
compressed to n + 1 rows with the same normal equations (:func:`_compressed`).

The coupling KO, the iteration counts and the tolerances are data: one compiled
stage serves every coupling and every schedule of a problem.

Each recorded iteration keeps what its step did to the cost (:data:`STEP_OUTCOMES` of
:mod:`ped_jax._results._history`) and the number of trial steps the solver rejected before
it: optimistix's Gauss-Newton takes every step (no line search, no halving), its
Levenberg-Marquardt rejects one that lowers the cost by less than 1 % of the predicted
fall and raises its damping (``ClassicalTrustRegion``).  A stage that converged
keeps which rule stopped it (``STOP_*``).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

from .._results._history import STEP_FELL, STEP_ROSE, STEP_START
from .._status import CONVERGED, DIVERGED, MAX_ITERATIONS, SINGULAR
from .._types import Array, Bool, Float, Int
from ._jacobian import errors_and_jacobian
from ._problem import Problem, Transform, diag_of, noise_covariance, weighted, weighted_jacobian, weighting

SOLVERS = ("gauss-newton", "levenberg-marquardt")
STOP_CHANGE, STOP_DET_R = 1, 2
"""Which rule a converged stage stopped on: the parameter or cost change, or det R's change."""
NO_DET_R_RULE = -1.0
"""``Settings.det_R_rtol`` without the det R rule (no relative change is <= -1)."""
_OPTIONS = {"jac": "fwd"}
_TAGS = frozenset()


def make_solver(name: str):
    """The optimistix least-squares solver for ``name``.

    Its own tolerances are switched off (0): the OEM stops on its own rule, the
    relative parameter change or the cost change, after each R relaxation.  The
    steps solve the normal equations, i.e. with the information matrix JᵀJ as
    the classical OEM does: Gauss-Newton by an SVD of JᵀJ (a pseudo-inverse, so an
    unidentifiable direction takes no step), Levenberg-Marquardt by a Cholesky
    factor of JᵀJ + λI.  For a tall J (thousands of residuals) that is 10-20x
    cheaper than factorising J itself, and it matches it to 1e-12 on the estimates.
    """
    if name == "gauss-newton":
        return optx.GaussNewton(rtol=0.0, atol=0.0, linear_solver=lx.Normal(lx.SVD()))
    if name == "levenberg-marquardt":
        return optx.LevenbergMarquardt(rtol=0.0, atol=0.0, linear_solver=lx.Normal(lx.Cholesky()))
    raise ValueError(f"method: {name!r} is not one of {list(SOLVERS)}")


class Settings(eqx.Module):
    """Convergence settings of the OEM iterations (data, but for the static flags)."""

    rtol: Float[Array, ""]
    """Converged when every free parameter changes by less than rtol relative."""
    cost_tol: Float[Array, ""]
    """... or when the ML cost changes by less than cost_tol * (1 + |cost|)."""
    det_R_rtol: Float[Array, ""] = NO_DET_R_RULE
    """... or when det R changes by at most det_R_rtol relative (|det R - det R_prev| / det R), as the
    reference toolbox stops (1e-4); :data:`NO_DET_R_RULE`: never."""
    max_rejections: int = eqx.field(static=True, default=20)
    """Levenberg-Marquardt: rejected trial steps allowed on top of the iterations."""


class History(eqx.Module):
    """Rows of accepted iterations across all stages, in a buffer of fixed capacity."""

    theta: Float[Array, "H n"]
    cost: Float[Array, " H"]
    det_R: Float[Array, " H"]
    step_norm: Float[Array, " H"]
    stage: Int[Array, " H"]
    outcome: Int[Array, " H"]  # what the step to the row did to the cost: STEP_START, STEP_FELL, STEP_ROSE
    rejected: Int[Array, " H"]  # trial steps the solver rejected before it accepted the step to the row
    rows: Int[Array, ""]


class Divergences(eqx.Module):
    """Per maneuver: diverged, first divergent sample, state (-1: an output; UNNAMED: a state
    that :func:`ped_jax._oem._simulate.name_divergence` names afterwards), cause; and the
    parameters θ of the evaluation that diverged."""

    maneuver: Bool[Array, " M"]
    sample: Int[Array, " M"]
    state: Int[Array, " M"]
    cause: Int[Array, " M"]
    theta: Float[Array, " n"]


def strong(tree):
    """``tree`` with no weakly typed arrays (``jnp.array(0)``, ``jnp.full(n, jnp.nan)`` are weak).

    A loop's carry that starts weak and comes back strong is traced twice (JAX joins the
    types and traces again), and a batch's next round, fed the strong one, compiles its
    program again: 2.4 s of tracing and 6 s of compiling, for nothing."""
    return jax.tree_util.tree_map(lambda a: jax.lax.convert_element_type(a, a.dtype), tree)


def no_divergences(lead: tuple, M: int, n: int) -> Divergences:
    """Divergences of shape ``lead`` + (M,) (θ: ``lead`` + (n,)) with none diverged."""
    return Divergences(jnp.zeros(lead + (M,), bool), jnp.zeros(lead + (M,), int), jnp.full(lead + (M,), -1, int),
                       jnp.zeros(lead + (M,), int), jnp.full(lead + (n,), jnp.nan))


class StageState(eqx.Module):
    """The carry of one stage's iteration loop."""

    z: Float[Array, " n"]
    solver: list  # the arrays of optimistix's solver state but its f_info (see Stage.iterate)
    e_acc: list  # output errors at the last accepted point
    J_acc: Float[Array, "n_res n"] | None  # LM: the weighted dr/dθ there (GN: None, see iterate)
    e_start: list  # output errors at the stage's first evaluation
    R: Float[Array, "M ny ny"]
    k: Int[Array, ""]  # loop passes (LM: rejected trial steps included)
    n_acc: Int[Array, ""]  # recorded rows of this stage
    base: Int[Array, ""]  # the history row of its first
    done: Bool[Array, ""]
    status: Int[Array, ""]
    rule: Int[Array, ""]  # a converged stage's STOP_* (0 before)
    ld_acc: Float[Array, ""]  # ln det R (mean over maneuvers, as det_R) at the last accepted point
    div: Divergences
    history: History


def log_det(R):
    """ln det R, robust to the data's scale: R = D C D with C the correlation matrix.

    ln det R = 2 Σ ln d_i + 2 Σ ln L_ii (L the Cholesky factor of C), so that
    outputs of 1e-100 or 1e100 do not under- or overflow as det R itself would.
    """
    d = jnp.sqrt(diag_of(R))
    L = jnp.linalg.cholesky(R / (d[:, None] * d[None, :]))
    return 2.0 * jnp.sum(jnp.log(d)) + 2.0 * jnp.sum(jnp.log(diag_of(L)))


def log_dets(problem: Problem, R):
    """ln det R_m of each maneuver's R (M,): once for a common R; for a diagonal R the
    correlation matrix is I, so only the first term of :func:`log_det` remains."""
    Rs = R if problem.R_per_maneuver else R[:1]
    if problem.covariance == "diagonal":
        ld = 2.0 * jnp.sum(jnp.log(jnp.sqrt(diag_of(Rs))), axis=-1)
    else:
        ld = jnp.stack([log_det(r) for r in Rs])
    return jnp.broadcast_to(ld, (R.shape[0],))


def ml_cost(es, r, ld):
    """Negative log-likelihood Σ_m [1/2 Σ eᵀR⁻¹e + N_m/2 ln det R_m] (without 2π); ``r``: the
    weighted residuals, ``ld``: the ln det R_m."""
    return 0.5 * jnp.sum(r * r) + 0.5 * sum(e.shape[0] * ld[m] for m, e in enumerate(es))


def mean_log_det(es, ld):
    """ln det R; per maneuver, the sample-weighted mean of the ln det R_m (``ld``), so that det R is the
    geometric mean of the det R_m."""
    N = sum(e.shape[0] for e in es)
    return sum(e.shape[0] * ld[m] for m, e in enumerate(es)) / N


def _compressed(r, J):
    """The Gauss-Newton problem min ‖r + J dz‖ in n + 1 rows instead of N: [b; ρ] + [L; 0] dz
    with LᵀL = JᵀJ, Lᵀb = Jᵀr and ‖b‖² + ρ² = ‖r‖², so that every quantity the solver
    forms (its step, cost, gradient) is the same, on arrays of the parameters' size.
    L = S^½Vᵀ from the SVD JᵀJ = V S Vᵀ; b is 0 along null directions (they take no step)."""
    n = J.shape[1]
    g = J.T @ r
    _, s, Vt = jnp.linalg.svd(J.T @ J)
    root = jnp.sqrt(s)
    keep = s > s[0] * n * jnp.finfo(s.dtype).eps
    b = jnp.where(keep, (Vt @ g) / jnp.where(keep, root, 1.0), 0.0)
    rho = jnp.sqrt(jnp.maximum(r @ r - b @ b, 0.0))
    return jnp.concatenate([b, rho[None]]), jnp.concatenate([root[:, None] * Vt, jnp.zeros((1, n))])


def _affine(z, args):
    """The weighted residuals as the solver sees them: r + J (z - z_k)."""
    r, J, z_k = args
    return r + J @ (z - z_k), None


class Stage(eqx.Module):
    """One coupling stage: up to ``n_iter`` OEM iterations with coupling ``KO``."""

    problem: Problem = eqx.field(static=True)
    solver_name: str = eqx.field(static=True)
    settings: Settings
    tr: Transform
    fixed: Float[Array, " m"]
    data: list
    floor: Float[Array, " ny"]
    plain: Bool[Array, ""] | None = None
    """In a batch: every lane is coupled, so the plain equations serve (see simulate_data)."""

    def evaluate(self, KO, z):
        """At z, by one simulation: output errors, divergences, R, W, the ln det R_m, the cost,
        the weighted residuals r, and their Jacobians in θ and in z."""
        problem, tr = self.problem, self.tr
        es, divs, Js = errors_and_jacobian(problem, KO, tr.theta(problem.kinds, z), self.fixed, self.data,
                                           self.plain)
        R = noise_covariance(problem, es, self.floor)
        W = weighting(problem, R)
        J_theta = weighted_jacobian(Js, W, diagonal=problem.covariance == "diagonal")
        J_z = jnp.where(jnp.isfinite(J_theta), J_theta, 0.0) * tr.slope(problem.kinds, z)[None, :]
        ld, r = log_dets(problem, R), weighted(es, W)
        return es, divs, R, W, ld, ml_cost(es, r, ld), r, J_theta, J_z

    def _solver(self, z0):
        """The optimistix solver, its state's arrays at z0 and the static rest."""
        solver = make_solver(self.solver_name)
        # Gauss-Newton sees the compressed problem (see _compressed); LM all the residuals.
        n_res = z0.shape[0] + 1 if self.solver_name == "gauss-newton" else sum(d.Z.size for d in self.data)
        args = (jnp.zeros(n_res), jnp.zeros((n_res, z0.shape[0])), z0)
        state0 = solver.init(_affine, z0, args, _OPTIONS, jax.ShapeDtypeStruct((n_res,), z0.dtype), None, _TAGS)
        dyn, static = eqx.partition(state0, eqx.is_array)
        return solver, dyn, static

    @staticmethod
    def _carried(dyn) -> list:
        """The solver state's arrays a pass carries to the next: all but its f_info (the last
        accepted point's residual and Jacobian), which the next pass rebuilds."""
        return jax.tree_util.tree_leaves(eqx.tree_at(lambda s: s.f_info, dyn, None))

    def start(self, z0, history: History) -> StageState:
        """A stage from z0; its rows go to the history after the current ones."""
        _, dyn0, _ = self._solver(z0)
        M, ny, n = len(self.data), self.floor.shape[0], z0.shape[0]
        n_res = sum(d.Z.size for d in self.data)
        J_acc = None if self.solver_name == "gauss-newton" else jnp.full((n_res, n), jnp.nan)
        return strong(StageState(
            z=z0, solver=self._carried(dyn0), e_acc=[jnp.zeros(d.Z.shape) for d in self.data], J_acc=J_acc,
            e_start=[jnp.zeros(d.Z.shape) for d in self.data],
            R=jnp.broadcast_to(jnp.eye(ny), (M, ny, ny)), k=jnp.array(0), n_acc=jnp.array(0),
            base=history.rows, done=jnp.array(False), status=jnp.array(MAX_ITERATIONS), rule=jnp.array(0),
            ld_acc=jnp.array(0.0), div=no_divergences((), M, n),
            history=history,
        ))

    def _converged(self, c: StageState, later, theta, cost, ldm):
        """Whether an accepted iteration after a stage's first (``later``) converged, and the
        stage's STOP_* then: the relative parameter change or the cost change below tolerance
        (:data:`STOP_CHANGE`), or det R's relative change (:data:`STOP_DET_R`)."""
        h, prev = c.history, jnp.maximum(c.base + c.n_acc - 1, 0)
        dtheta = (jnp.max(jnp.abs(theta - h.theta[prev]) / jnp.maximum(jnp.abs(theta), 1e-300))
                  if theta.shape[0] else 0.0)
        change = ((dtheta <= self.settings.rtol)
                  | (jnp.abs(cost - h.cost[prev]) <= self.settings.cost_tol * (1 + jnp.abs(cost))))
        # |det R - det R_prev| / det R, from the logs (det R itself may under- or overflow)
        det_R = jnp.abs(jnp.expm1(c.ld_acc - ldm)) <= self.settings.det_R_rtol
        converged = later & (change | det_R)
        return converged, jnp.where(converged, jnp.where(change, STOP_CHANGE, STOP_DET_R), c.rule)

    def iterate(self, c: StageState, s, KO, n_iter):
        """One pass of stage ``s`` (coupling KO, at most n_iter iterations): one simulation
        with its Jacobian at the solver's next point, R relaxed there, one optimistix step.

        Returns the new state and the weighted dr/dθ at the last accepted point.  GN accepts
        every pass that does not fail, so that is this pass's: it is not carried (under vmap a
        carried array is copied on every pass); LM's rejected steps keep the one carried."""
        solver, dyn0, static = self._solver(c.z)
        treedef = jax.tree_util.tree_structure(eqx.tree_at(lambda s_: s_.f_info, dyn0, None))
        c_solver = jax.tree_util.tree_unflatten(treedef, c.solver)
        is_gn = self.solver_name == "gauss-newton"
        k_rows = n_iter + 1
        k_max = k_rows + (0 if is_gn else self.settings.max_rejections)
        H = c.history.cost.shape[0]

        y_eval = c_solver.y_eval
        es, divs, R, W, ld, cost, r, J_theta, J = self.evaluate(KO, y_eval)
        # The solver's f_info at the last accepted point, rebuilt rather than carried: its
        # residual re-weighted under this R, so that LM compares costs under one R; its
        # Jacobian read by LM only, whose descent state holds the same one (GN: zeros).
        jac = dyn0.f_info.jac if is_gn else c_solver.descent_state.f_info.jac
        r_acc = weighted(c.e_acc, W)
        if is_gn:  # its cost only counts (the compressed rows keep the norm)
            r_acc = jnp.zeros(J.shape[1] + 1).at[-1].set(jnp.linalg.norm(r_acc))
            r, J = _compressed(r, J)
        f_info = eqx.tree_at(lambda f: (f.residual, f.jac), dyn0.f_info, (r_acc, jac))
        c_solver = eqx.tree_at(lambda s_: s_.f_info, c_solver, f_info, is_leaf=lambda x: x is None)
        div_m = jnp.stack([d.diverged for d in divs])
        diverged = jnp.any(div_m)
        first = c.n_acc == 0
        stop = diverged & (first | is_gn)

        def step(dyn):
            st = eqx.combine(dyn, static)
            z_new, st, _ = solver.step(_affine, c.z, (r, J, y_eval), _OPTIONS, st, _TAGS)
            return z_new, eqx.partition(st, eqx.is_array)[0]

        z_new, dyn = jax.lax.cond(stop, lambda d: (c.z, d), step, c_solver)
        accepted = ~stop & ((dyn.num_accepted_steps > c_solver.num_accepted_steps) | first)
        failed = stop | (accepted & diverged)
        accept = accepted & ~failed

        h = c.history
        theta = self.tr.theta(self.problem.kinds, y_eval)
        i = c.base + c.n_acc
        prev = jnp.maximum(i - 1, 0)
        step_norm = jnp.where(first, 0.0, jnp.linalg.norm(theta - h.theta[prev]))
        ldm = mean_log_det(es, ld)
        converged, rule = self._converged(c, accept & ~first, theta, cost, ldm)
        nonfinite = accept & ~jnp.all(jnp.isfinite(eqx.combine(dyn, static).y_eval))
        record = (accept | (first & stop)) & (i < H)  # a diverged start is recorded too
        outcome = jnp.where(first, STEP_START, jnp.where(cost > h.cost[prev], STEP_ROSE, STEP_FELL))
        # the trial steps rejected since the last accepted one: optimistix's own count (GN: 0)
        rejected = c_solver.num_steps_since_acceptance
        history = _recorded(h, i, record, (theta, cost, jnp.exp(ldm), step_norm, s, outcome, rejected))
        n_acc = c.n_acc + record
        k = c.k + 1
        out_of_steps = (n_acc >= k_rows) | (k >= k_max)
        status = jnp.select([failed, converged, nonfinite, out_of_steps],
                            [DIVERGED, CONVERGED, SINGULAR, MAX_ITERATIONS], c.status)
        pick = lambda new, old: jnp.where(failed, new, old)  # noqa: E731
        J_acc = None if is_gn else jnp.where(accept, J_theta, c.J_acc)
        return StageState(
            z=jnp.where(accept, z_new, c.z), solver=self._carried(dyn),
            e_acc=[jnp.where(accept, a, b) for a, b in zip(es, c.e_acc)], J_acc=J_acc,
            e_start=[jnp.where(first, a, b) for a, b in zip(es, c.e_start)],
            R=jnp.where(accept, R, c.R), k=k, n_acc=n_acc, base=c.base,
            done=failed | converged | nonfinite | out_of_steps, status=status, rule=rule,
            ld_acc=jnp.where(accept, ldm, c.ld_acc),
            div=Divergences(pick(div_m, c.div.maneuver), pick(jnp.stack([d.sample for d in divs]), c.div.sample),
                            pick(jnp.stack([d.state for d in divs]), c.div.state),
                            pick(jnp.stack([d.cause for d in divs]), c.div.cause), pick(theta, c.div.theta)),
            history=history,
        ), (J_theta if is_gn else J_acc)



def _recorded(h: History, i, record, row) -> History:
    """``h`` with ``row`` (θ, cost, det R, step norm, stage, outcome, rejected trial steps) as row i
    where ``record``.

    Each field is written alike, and nothing else: the batch's programs (rounds and one plain
    vmap) stay bit-identical to each other and to the history without the last two fields;
    writing the rejections onto the row they started from (one more scatter), or keeping those
    after a stage's last accepted step, changed XLA's fusion there and the estimates by 1 ulp."""
    def put(arr, v):
        return jnp.where(record, arr.at[i].set(v), arr)

    theta, cost, det_R, step_norm, stage, outcome, rejected = row
    return History(put(h.theta, theta), put(h.cost, cost), put(h.det_R, det_R), put(h.step_norm, step_norm),
                   put(h.stage, stage), put(h.outcome, outcome), put(h.rejected, rejected), h.rows + record)
