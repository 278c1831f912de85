"""The one status enumeration, from the stage loop inside jit to the result.

Inside the compiled program a status is an integer: its position in ``Status``.
"""

from __future__ import annotations

import enum


class Status(enum.Enum):
    """How an estimation (or one coupling stage of it) ended."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    DIVERGED = "diverged"
    SINGULAR = "singular"
    SKIPPED = "skipped"
    """A stage not run because an earlier one diverged or was singular (stages only)."""
    NOT_SEPARABLE = "not_separable"
    """The filter error method: the measurement noise R fell to its floor while the process noise
    absorbed it, a degenerate likelihood, not an estimate (no CR bounds)."""

    @property
    def message(self) -> str:
        return _MESSAGES[self]

    @property
    def code(self) -> int:
        """The integer the compiled program uses for this status."""
        return _ORDER.index(self)

    @classmethod
    def from_code(cls, code: int) -> Status:
        return _ORDER[int(code)]

    def __str__(self) -> str:
        return self.value


_ORDER = tuple(Status)
_MESSAGES = {
    Status.CONVERGED: "converged: the parameter or cost change fell below tolerance",
    Status.MAX_ITERATIONS: "stopped at the maximum number of iterations without converging",
    Status.DIVERGED: "the simulation diverged: no estimation is possible with this coupling",
    Status.SINGULAR: "the information matrix is singular: some parameters are not identifiable",
    Status.SKIPPED: "not run: an earlier stage diverged or was singular",
    Status.NOT_SEPARABLE: ("the measurement and process noise are not separable in these data: R is at its floor "
                           "while F absorbs it (a degenerate likelihood, not an estimate); no CR bounds"),
}

# The codes as the compiled stage loop uses them.
CONVERGED, MAX_ITERATIONS, DIVERGED, SINGULAR, SKIPPED, NOT_SEPARABLE = (s.code for s in _ORDER)
