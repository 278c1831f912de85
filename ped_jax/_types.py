"""jaxtyping aliases used across ped_jax (float64 throughout)."""

from typing import Callable, Mapping, Union

from jaxtyping import Array, ArrayLike, Bool, Float, Int

Scalar = Float[Array, ""]
ScalarLike = Union[float, Float[ArrayLike, ""]]
Params = Mapping[str, Scalar]
"""Parameter name -> scalar value, as passed to `state_fn` and `output_fn`."""

StateVector = Float[Array, " n_states"]
InputVector = Float[Array, " n_inputs"]
OutputVector = Float[Array, " n_outputs"]
StateHistory = Float[Array, "n_samples n_states"]
InputHistory = Float[Array, "n_samples n_inputs"]
OutputHistory = Float[Array, "n_samples n_outputs"]
TimeVector = Float[Array, " n_samples"]
Matrix = Float[Array, "rows cols"]

StateFn = Callable[[StateVector, InputVector, Params], StateVector]
"""`state_fn(x, u, p) -> xdot`."""
OutputFn = Callable[[StateVector, InputVector, Params], OutputVector]
"""`output_fn(x, u, p) -> y`."""

__all__ = [
    "Array", "ArrayLike", "Bool", "Float", "Int", "Scalar", "ScalarLike", "Params",
    "StateVector", "InputVector", "OutputVector", "StateHistory", "InputHistory",
    "OutputHistory", "TimeVector", "Matrix", "StateFn", "OutputFn",
]
