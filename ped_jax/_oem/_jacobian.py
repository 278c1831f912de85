"""The output errors and their Jacobian de/dθ, by forward-mode autodiff through the scan.

``jacobian="dense"`` is ``jax.jacfwd`` of the simulated output errors (every
parameter tangent through every state); ``"structured"`` is the forward
sensitivity recurrence of :mod:`ped_jax._oem._structured`.  Both take the coupling KO
as data, so one compiled program serves every coupling.
"""

from __future__ import annotations

import jax

from ._problem import Problem, Transform, residuals
from ._structured import structured_errors_and_jacobian


def errors_and_jacobian(problem: Problem, KO, theta, fixed, data, plain=None):
    """Output errors per maneuver, their divergences, and de/dθ, (N_m, ny, n_free) each
    (``plain``: a batch's flag, see :func:`ped_jax._oem._problem.simulate_data`)."""
    if problem.jacobian == "structured":
        return structured_errors_and_jacobian(problem, KO, theta, fixed, data, plain)

    def f(th):  # a diverged state is named afterwards, outside the Jacobian's program
        es, divs = residuals(problem, KO, th, fixed, data, plain, diagnose=False)
        return es, (es, divs)

    Js, (es, divs) = jax.jacfwd(f, has_aux=True)(theta)
    return es, divs, Js


def errors_and_jacobian_z(problem: Problem, KO, z, tr: Transform, fixed, data):
    """As :func:`errors_and_jacobian`, with respect to the solver's unbounded variables z."""
    es, divs, Js = errors_and_jacobian(problem, KO, tr.theta(problem.kinds, z), fixed, data)
    dtheta = tr.slope(problem.kinds, z)
    return es, divs, [J * dtheta[None, None, :] for J in Js]
