"""The per-iteration :class:`History` of an estimation and the :class:`StageRecord` of each stage."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class History:
    """One row per accepted iteration (row 0: the start values of the first stage).

    ``params`` holds the free model parameters; ``maneuver_params`` the free per-maneuver
    ones (initial states, biases), qualified as in ``correlation_names``: ``"x0_q[m1]"``.
    """

    iteration: np.ndarray
    stage: np.ndarray
    coupling: tuple[str, ...]
    cost: np.ndarray
    det_R: np.ndarray
    step_norm: np.ndarray
    params: dict[str, np.ndarray]
    maneuver_params: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.iteration.size)

    def rows(self) -> list[dict]:
        return [
            {
                "iteration": int(self.iteration[k]), "stage": int(self.stage[k]),
                "coupling": self.coupling[k], "cost": float(self.cost[k]),
                "det_R": float(self.det_R[k]), "step_norm": float(self.step_norm[k]),
                "params": {n: float(v[k]) for n, v in self.params.items()},
            }
            for k in range(len(self))
        ]

    def to_dict(self) -> dict:
        """The history as plain data, as :meth:`ped_jax.EstimationResult.to_json` writes it."""
        return {
            "iteration": self.iteration.tolist(), "stage": self.stage.tolist(),
            "coupling": list(self.coupling), "cost": self.cost.tolist(),
            "det_R": self.det_R.tolist(), "step_norm": self.step_norm.tolist(),
            "params": {k: v.tolist() for k, v in self.params.items()},
            "maneuver_params": {k: v.tolist() for k, v in self.maneuver_params.items()},
        }

    @classmethod
    def from_dict(cls, h: dict) -> History:
        """What :meth:`to_dict` wrote (null read as NaN; older documents lack ``maneuver_params``)."""
        arr = lambda v: np.array(v, dtype=np.float64)  # noqa: E731
        return cls(
            iteration=np.array(h["iteration"], dtype=int), stage=np.array(h["stage"], dtype=int),
            coupling=tuple(h["coupling"]), cost=arr(h["cost"]), det_R=arr(h["det_R"]),
            step_norm=arr(h["step_norm"]), params={k: arr(v) for k, v in h["params"].items()},
            maneuver_params={k: arr(v) for k, v in h.get("maneuver_params", {}).items()},
        )


@dataclasses.dataclass(frozen=True)
class StageRecord:
    """One stage of the coupling schedule as it ran."""

    coupling: str
    groups: tuple[tuple[str, ...], ...]
    max_iterations: int
    iterations: int
    status: str  # a Status value (a stage may be "skipped")
    message: str
