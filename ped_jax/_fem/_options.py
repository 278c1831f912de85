"""The options of the filter error method: :class:`FilterErrorOptions`, the output error method's
:class:`~ped_jax._oem._options.EstimationOptions` (the fields both estimators share, under the same
names and checks) with the filter's own fields.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

from .._oem._options import METHOD_ALIASES, EstimationOptions
from .._oem._problem import check_method

METHODS = ("gauss-newton", "levenberg-marquardt")
NOISE_FORMS = ("diagonal", "full")
FILTER_FORMS = ("steady-state", "extended")
FORMULATIONS = ("discrete", "continuous")
DEFAULT_MAX_ITERATIONS = 30


@dataclasses.dataclass(frozen=True, kw_only=True)
class FilterErrorOptions(EstimationOptions):
    """The options of :func:`ped_jax.estimate_fem` and :func:`ped_jax.estimate_fem_batch`."""

    max_iterations: int = DEFAULT_MAX_ITERATIONS
    """Gauss-Newton (or Levenberg-Marquardt) steps at most."""
    process_noise: Sequence[str] | Mapping[str, float] | str | None = None
    """The states driven by process noise: None (all), state names, or state -> start value of F."""
    process_noise_form: str = "diagonal"
    """``"diagonal"`` (one ``F_<state>`` per noisy state) or ``"full"`` (F lower triangular)."""
    filter_form: str = "steady-state"
    """``"steady-state"`` (one gain per maneuver) or ``"extended"`` (the time-varying filter)."""
    formulation: str = "discrete"
    """``"discrete"`` (the exact discrete filter, R joint) or ``"continuous"`` (the reference toolbox's)."""

    def checked(self) -> FilterErrorOptions:
        """A copy with ``start`` as floats, ``fixed`` a tuple and the method's alias resolved, once every
        option that can be wrong without the model is checked: a ValueError or TypeError naming it."""
        start, fixed = self.checked_start(), self.checked_fixed()
        if self.process_noise_form not in NOISE_FORMS:
            raise ValueError(f"process_noise_form: {self.process_noise_form!r} is not one of {list(NOISE_FORMS)}")
        if self.filter_form not in FILTER_FORMS:
            raise ValueError(f"filter_form: {self.filter_form!r} is not one of {list(FILTER_FORMS)}")
        method = METHOD_ALIASES.get(self.method, self.method) if isinstance(self.method, str) else self.method
        if method not in METHODS:
            raise ValueError(f"method: {method!r} is not one of {list(METHODS)}")
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"formulation: {self.formulation!r} is not one of {list(FORMULATIONS)}")
        if self.formulation == "continuous":
            for field, value, only in (("filter_form", self.filter_form, "steady-state"),
                                       ("process_noise_form", self.process_noise_form, "diagonal"),
                                       ("method", method, "gauss-newton")):
                if value != only:
                    raise ValueError(f"{field}: formulation='continuous' takes {field}={only!r}, got {value!r}")
        self.check_iterations()
        check_method(self.integrator)
        return dataclasses.replace(self, start=start, fixed=fixed, method=method)

    @property
    def full(self) -> bool:
        return self.process_noise_form == "full"

    @property
    def per_maneuver(self) -> tuple:
        """(initial_states, output_biases, state_biases), as :func:`ped_jax._oem._per_maneuver.layout` takes them."""
        return self.initial_states, self.output_biases, self.state_biases

    @property
    def capacity(self) -> int:
        """History rows: a bucket of 64, so that ``max_iterations`` is data."""
        return 64 * (1 + int(self.max_iterations) // 64)
