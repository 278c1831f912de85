"""The parts of optimistix's solver state that ped_jax's OEM loop reads or re-weights.

ped_jax steps optimistix's GaussNewton / LevenbergMarquardt by hand (init/step) so
that R can be relaxed between steps; it reads ``y_eval`` and ``num_accepted_steps``
and replaces ``f_info.residual``.  If a new optimistix renames these, this test says
which field moved (pyproject pins optimistix below 0.2 for the same reason).
"""

import jax
import jax.numpy as jnp
import pytest

import ped_jax  # noqa: F401  (float64)
from ped_jax._oem._stage import _OPTIONS, _TAGS, _affine, make_solver


@pytest.mark.parametrize("name", ["gauss-newton", "levenberg-marquardt"])
def test_solver_state_has_the_fields_the_oem_loop_uses(name):
    solver = make_solver(name)
    z0 = jnp.array([1.0, 2.0])
    args = (jnp.array([1.0, -1.0, 0.5]), jnp.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), z0)
    state = solver.init(_affine, z0, args, _OPTIONS, jax.ShapeDtypeStruct((3,), z0.dtype), None, _TAGS)
    for field in ("y_eval", "num_accepted_steps", "f_info"):
        assert hasattr(state, field), f"optimistix {name} state has no field {field!r}: ped_jax._oem._stage needs updating"
    assert hasattr(state.f_info, "residual"), "optimistix f_info has no 'residual': ped_jax._oem._stage needs updating"
    z, state, _ = solver.step(_affine, z0, args, _OPTIONS, state, _TAGS)
    # One step on an affine residual r + J (z - z0) from z0 is the least-squares step.
    z, state, _ = solver.step(_affine, z, (args[0] + args[1] @ (state.y_eval - z0), args[1], state.y_eval),
                              _OPTIONS, state, _TAGS)
    assert int(state.num_accepted_steps) >= 1
