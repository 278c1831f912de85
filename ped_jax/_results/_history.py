"""What the iterations did: the per-iteration :class:`History` and the :class:`StageRecord` of each stage.

Inside the compiled stage loop (:mod:`ped_jax._oem._stage`) each history row gets a small
integer ``outcome``, how the step that led to it changed the cost, and a count ``rejected``
of the trial steps rejected before that step was accepted (Levenberg-Marquardt); the host
turns them into text (:meth:`History.steps`), as the reference toolbox prints "iteration 1: cost rose;
step halved".  ped_jax halves no step: Gauss-Newton keeps the full step (optimistix's
``GaussNewton`` has no line search), Levenberg-Marquardt rejects a trial step whose cost
falls by less than 1 % of the fall its linear model predicts (a rise included) and raises
its damping fourfold (optimistix's ``ClassicalTrustRegion``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

STEP_START, STEP_FELL, STEP_ROSE = 0, 1, 2
"""``History.outcome``: a stage's first row (no step), the step lowered the cost, it raised it."""
STEP_OUTCOMES = ("start", "cost fell", "cost rose")


@dataclasses.dataclass(frozen=True)
class History:
    """One row per accepted iteration (row 0: the start values of the first stage).

    ``params`` holds the free model parameters; ``maneuver_params`` the free per-maneuver
    ones (initial states, biases), qualified as in ``correlation_names``: ``"x0_q[m1]"``.
    ``outcome[k]`` says how the step to row k changed the ML cost (:data:`STEP_OUTCOMES`:
    ``"start"`` for a stage's first row, which re-evaluates its start under the stage's
    coupling; ``"cost fell"``; ``"cost rose"``: the cost at row k is above row k-1's, and the
    step was accepted); ``rejected[k]`` counts the trial steps from row k - 1 that the solver
    rejected before it accepted the step to row k (Levenberg-Marquardt; always 0 for
    Gauss-Newton and on a stage's first row).  Trial steps rejected after a stage's last
    accepted one, until it stopped at its limit of passes, are not counted.  :meth:`steps`
    gives them as text.
    Both are None where not recorded: the filter and equation error methods, and documents
    written before they were.
    """

    iteration: np.ndarray
    stage: np.ndarray
    coupling: tuple[str, ...]
    cost: np.ndarray
    det_R: np.ndarray
    step_norm: np.ndarray
    params: dict[str, np.ndarray]
    maneuver_params: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    outcome: np.ndarray | None = None
    rejected: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.iteration.size)

    def rows(self) -> list[dict]:
        """The rows as plain data (with ``"outcome"`` as text and ``"rejected"`` where recorded)."""
        return [
            {
                "iteration": int(self.iteration[k]), "stage": int(self.stage[k]),
                "coupling": self.coupling[k], "cost": float(self.cost[k]),
                "det_R": float(self.det_R[k]), "step_norm": float(self.step_norm[k]),
                "params": {n: float(v[k]) for n, v in self.params.items()},
            } | ({} if self.outcome is None else {"outcome": STEP_OUTCOMES[int(self.outcome[k])],
                                                    "rejected": self._rejected(k)})
            for k in range(len(self))
        ]

    def steps(self) -> list[str]:
        """The iterations whose step raised the cost or was rejected, one line each, e.g.
        ``"iteration 1 (coupled): cost rose (812.4 -> 815.9); step accepted"`` (Gauss-Newton
        takes every step) or ``"iteration 4 (coupled): step rejected twice (the cost did not
        fall as predicted), damping raised; then step accepted"`` (Levenberg-Marquardt).  Empty
        where nothing of the kind happened, or where it was not recorded (``outcome`` None)."""
        if self.outcome is None:
            return []
        lines = []
        for k in range(len(self)):
            if self.outcome[k] == STEP_START:
                continue
            rejected, rose = _rejections(self._rejected(k)), self.outcome[k] == STEP_ROSE
            accepted = (f"cost rose ({self.cost[k - 1]:.7g} -> {self.cost[k]:.7g}); step accepted" if rose
                        else "then step accepted")
            if rejected or rose:
                lines.append(f"iteration {int(self.iteration[k])} ({self.coupling[k]}): "
                             + "; ".join(filter(None, [rejected, accepted])))
        return lines

    def _rejected(self, k: int) -> int:
        return 0 if self.rejected is None else int(self.rejected[k])

    def to_dict(self) -> dict:
        """The history as plain data, as :meth:`ped_jax.EstimationResult.to_json` writes it."""
        codes = {} if self.outcome is None else {"outcome": self.outcome.tolist()}
        codes |= {} if self.rejected is None else {"rejected": self.rejected.tolist()}
        return {
            "iteration": self.iteration.tolist(), "stage": self.stage.tolist(),
            "coupling": list(self.coupling), "cost": self.cost.tolist(),
            "det_R": self.det_R.tolist(), "step_norm": self.step_norm.tolist(),
            "params": {k: v.tolist() for k, v in self.params.items()},
            "maneuver_params": {k: v.tolist() for k, v in self.maneuver_params.items()},
        } | codes

    @classmethod
    def from_dict(cls, h: dict) -> History:
        """What :meth:`to_dict` wrote (null read as NaN; older documents lack the last three keys)."""
        arr = lambda v: np.array(v, dtype=np.float64)  # noqa: E731
        ints = lambda key: None if h.get(key) is None else np.array(h[key], dtype=int)  # noqa: E731
        return cls(
            iteration=np.array(h["iteration"], dtype=int), stage=np.array(h["stage"], dtype=int),
            coupling=tuple(h["coupling"]), cost=arr(h["cost"]), det_R=arr(h["det_R"]),
            step_norm=arr(h["step_norm"]), params={k: arr(v) for k, v in h["params"].items()},
            maneuver_params={k: arr(v) for k, v in h.get("maneuver_params", {}).items()},
            outcome=ints("outcome"), rejected=ints("rejected"),
        )


def _rejections(n: int) -> str:
    """What ``n`` rejected trial steps did ("" for none)."""
    times = {0: "", 1: "once", 2: "twice"}.get(n, f"{n} times")
    return f"step rejected {times} (the cost did not fall as predicted), damping raised" if n else ""


@dataclasses.dataclass(frozen=True)
class StageRecord:
    """One stage of the coupling schedule as it ran."""

    coupling: str
    groups: tuple[tuple[str, ...], ...]
    max_iterations: int
    iterations: int
    status: str  # a Status value (a stage may be "skipped")
    message: str
