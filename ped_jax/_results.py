"""Estimation results: status codes, per-iteration history, CR bounds, JSON."""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from pathlib import Path

import numpy as np


class Status(enum.Enum):
    """How an estimation (or a coupling stage) ended."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    DIVERGED = "diverged"
    SINGULAR = "singular"

    @property
    def message(self) -> str:
        return _MESSAGES[self]

    def __str__(self) -> str:
        return self.value


_MESSAGES = {
    Status.CONVERGED: "converged: the parameter or cost change fell below tolerance",
    Status.MAX_ITERATIONS: "stopped at the maximum number of iterations without converging",
    Status.DIVERGED: "the simulation diverged: no estimation is possible with this coupling",
    Status.SINGULAR: "the information matrix is singular: some parameters are not identifiable",
}

CORRELATION_FLAG = 0.9


@dataclasses.dataclass(frozen=True)
class History:
    """One row per accepted iteration (row 0: the start values of the first stage)."""

    iteration: np.ndarray
    stage: np.ndarray
    coupling: tuple[str, ...]
    cost: np.ndarray
    det_R: np.ndarray
    step_norm: np.ndarray
    params: dict[str, np.ndarray]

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


@dataclasses.dataclass(frozen=True)
class StageRecord:
    """One stage of the coupling schedule as it ran."""

    coupling: str
    groups: tuple[tuple[str, ...], ...]
    max_iterations: int
    iterations: int
    status: str  # a Status value, or "skipped"
    message: str


@dataclasses.dataclass(frozen=True)
class EstimationResult:
    """The outcome of :func:`ped_jax.estimate`.

    ``params`` holds every model parameter (free ones estimated, fixed ones as
    given); ``std`` and ``rel_std_pct`` the Cramér-Rao standard deviations of the
    free ones.  Per-maneuver initial states and biases are kept apart, in
    ``maneuver_params[maneuver][name]`` and ``maneuver_std[maneuver][name]``.
    ``correlation`` covers every free parameter, in the order of
    ``correlation_names`` (the model's, then the qualified per-maneuver ones).
    ``R`` is (n_outputs, n_outputs), or (n_maneuvers, n_outputs, n_outputs) when
    estimated per maneuver.
    """

    model: str
    free: tuple[str, ...]
    fixed: tuple[str, ...]
    params: dict[str, float]
    start: dict[str, float]
    std: dict[str, float]
    rel_std_pct: dict[str, float]
    maneuver_free: tuple[str, ...]
    maneuver_params: dict[str, dict[str, float]]
    maneuver_std: dict[str, dict[str, float]]
    correlation: np.ndarray
    information: np.ndarray
    R: np.ndarray
    outputs: tuple[str, ...]
    maneuvers: tuple[str, ...]
    residuals: tuple[np.ndarray, ...]
    model_outputs: tuple[np.ndarray, ...]
    iterations: int
    history: History
    stages: tuple[StageRecord, ...]
    coupling: str
    status: Status
    message: str
    fallback: str | None = None
    divergence: dict | None = None

    @property
    def converged(self) -> bool:
        return self.status is Status.CONVERGED

    @property
    def cost(self) -> float:
        return float(self.history.cost[-1]) if len(self.history) else math.nan

    @property
    def det_R(self) -> float:
        """det R (per maneuver: the product of the det R_m)."""
        return float(np.prod(np.linalg.det(self.R))) if np.all(np.isfinite(self.R)) else math.nan

    @property
    def correlation_names(self) -> tuple[str, ...]:
        return self.free + self.maneuver_free

    @property
    def estimates(self) -> dict[str, float]:
        """The free parameters only."""
        return {n: self.params[n] for n in self.free}

    @property
    def high_correlations(self) -> list[tuple[str, str, float]]:
        """Pairs of free parameters with |correlation| above 0.9."""
        names, out = self.correlation_names, []
        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                rho = float(self.correlation[i, j])
                if abs(rho) > CORRELATION_FLAG:
                    out.append((names[i], names[j], rho))
        return out

    # -- reporting -----------------------------------------------------------------
    def summary(self) -> str:
        """A table a flight-test engineer can read."""
        w = max([9] + [len(n) for n in self.free])
        lines = [
            f"ped_jax estimation: {self.model}  ({len(self.maneuvers)} maneuver(s), "
            f"{sum(r.shape[0] for r in self.residuals)} samples)",
            f"status: {self.status.value} - {self.message}",
        ]
        if self.fallback:
            lines.append(f"fallback: {self.fallback}")
        lines.append(
            f"iterations: {self.iterations}   final coupling: {self.coupling}   "
            f"cost: {self.cost:.6g}   det R: {self.det_R:.4g}"
        )
        lines.append("schedule: " + ";  ".join(
            f"{s.coupling} {s.iterations}/{s.max_iterations} ({s.status})" for s in self.stages
        ))
        lines += ["", f"{'parameter':<{w}}  {'start':>13}  {'estimate':>13}  {'CR std':>11}  {'std %':>8}",
                  "-" * (w + 54)]
        for n in self.free:
            lines.append(
                f"{n:<{w}}  {self.start[n]:>13.6g}  {self.params[n]:>13.6g}  "
                f"{self.std[n]:>11.4g}  {self.rel_std_pct[n]:>8.3g}"
            )
        if self.fixed:
            lines.append("fixed: " + ", ".join(f"{n} = {self.params[n]:.6g}" for n in self.fixed))
        if any(self.maneuver_params.values()):
            lines += ["", f"{'maneuver':<14}{'parameter':<18}{'value':>13}  {'CR std':>11}", "-" * 58]
            for m, vals in self.maneuver_params.items():
                for n, v in vals.items():
                    sd = self.maneuver_std.get(m, {}).get(n)
                    lines.append(f"{m:<14}{n:<18}{v:>13.6g}  " + (f"{sd:>11.4g}" if sd is not None else f"{'fixed':>11}"))
        Rs = self.R if self.R.ndim == 3 else self.R[None]
        for k, Rm in enumerate(Rs):
            label = "" if self.R.ndim == 2 else f" [{self.maneuvers[k]}]"
            lines += [("" if k else "\n") + f"output noise std (sqrt diag R){label}: " + ", ".join(
                f"{o} {math.sqrt(max(Rm[i, i], 0.0)):.4g}" for i, o in enumerate(self.outputs))]
        hc = self.high_correlations
        lines.append(
            "correlations above 0.9: " + (", ".join(f"{a}/{b} {r:+.3f}" for a, b, r in hc) if hc else "none")
        )
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()

    # -- JSON ----------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "format": "ped_jax.EstimationResult/1",
            "model": self.model, "free": list(self.free), "fixed": list(self.fixed),
            "params": self.params, "start": self.start, "std": self.std,
            "rel_std_pct": self.rel_std_pct, "maneuver_free": list(self.maneuver_free),
            "maneuver_params": self.maneuver_params, "maneuver_std": self.maneuver_std,
            "correlation": self.correlation.tolist(), "information": self.information.tolist(),
            "R": self.R.tolist(), "outputs": list(self.outputs), "maneuvers": list(self.maneuvers),
            "residuals": [r.tolist() for r in self.residuals],
            "model_outputs": [y.tolist() for y in self.model_outputs],
            "iterations": self.iterations,
            "history": {
                "iteration": self.history.iteration.tolist(), "stage": self.history.stage.tolist(),
                "coupling": list(self.history.coupling), "cost": self.history.cost.tolist(),
                "det_R": self.history.det_R.tolist(), "step_norm": self.history.step_norm.tolist(),
                "params": {k: v.tolist() for k, v in self.history.params.items()},
            },
            "stages": [dataclasses.asdict(s) for s in self.stages],
            "coupling": self.coupling, "status": self.status.value, "message": self.message,
            "fallback": self.fallback, "divergence": self.divergence,
        }

    def to_json(self, path: str | Path | None = None) -> str:
        """The result as JSON text (non-finite numbers as null); written to ``path`` if given."""
        text = json.dumps(_nulls(self.to_dict()), indent=1)
        if path is not None:
            Path(path).write_text(text)
        return text

    @classmethod
    def from_json(cls, source: str | Path) -> EstimationResult:
        """Read a result written by :meth:`to_json` (JSON text or a file path)."""
        text = str(source)
        if not text.lstrip().startswith("{"):
            text = Path(source).read_text()
        d = json.loads(text)
        if d.get("format") != "ped_jax.EstimationResult/1":
            raise ValueError("from_json: not a ped_jax EstimationResult document")
        arr = lambda v: np.array(v, dtype=np.float64)  # noqa: E731  (None -> nan)
        fl = lambda m: {k: (math.nan if v is None else float(v)) for k, v in m.items()}  # noqa: E731
        h = d["history"]
        n_all = len(d["free"]) + len(d["maneuver_free"])
        return cls(
            model=d["model"], free=tuple(d["free"]), fixed=tuple(d["fixed"]),
            params=fl(d["params"]), start=fl(d["start"]), std=fl(d["std"]),
            rel_std_pct=fl(d["rel_std_pct"]), maneuver_free=tuple(d["maneuver_free"]),
            maneuver_params={m: fl(v) for m, v in d["maneuver_params"].items()},
            maneuver_std={m: fl(v) for m, v in d["maneuver_std"].items()},
            correlation=arr(d["correlation"]).reshape((n_all, n_all)),
            information=arr(d["information"]).reshape((n_all, n_all)),
            R=arr(d["R"]), outputs=tuple(d["outputs"]), maneuvers=tuple(d["maneuvers"]),
            residuals=tuple(arr(r) for r in d["residuals"]),
            model_outputs=tuple(arr(y) for y in d["model_outputs"]),
            iterations=int(d["iterations"]),
            history=History(
                iteration=np.array(h["iteration"], dtype=int), stage=np.array(h["stage"], dtype=int),
                coupling=tuple(h["coupling"]), cost=arr(h["cost"]), det_R=arr(h["det_R"]),
                step_norm=arr(h["step_norm"]), params={k: arr(v) for k, v in h["params"].items()},
            ),
            stages=tuple(StageRecord(**{**s, "groups": tuple(tuple(g) for g in s["groups"])}) for s in d["stages"]),
            coupling=d["coupling"], status=Status(d["status"]), message=d["message"],
            fallback=d["fallback"], divergence=d["divergence"],
        )


def _nulls(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _nulls(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nulls(v) for v in obj]
    return obj
