"""The Kalman filter behind a filter error estimate, kept with its :class:`EstimationResult`."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class FilterInfo:
    """The filter of a filter error estimate (:func:`ped_jax.estimate_fem`), at the estimates.

    Per maneuver (the model linearised at its first sample): ``gain`` K (nx, ny),
    ``prediction_covariance`` P (nx, nx), ``innovation_covariance`` G = C P Cᵀ + R,
    ``riccati_error`` (relative residual of the Riccati equation), ``spectral_radius``
    of the error dynamics Φ(I - KC) (< 1: the filter is stable) and ``kc_max``, the
    largest diagonal entry of KC.  ``F`` is the process-noise distribution matrix
    (nx, nx) in state order, ``process_noise`` the states it drives.  ``kc_active``:
    the constraint diag(KC) ≤ 1 (a correction may not overshoot its measurement)
    held the estimate on its boundary.
    """

    form: str
    states: tuple[str, ...]
    process_noise: tuple[str, ...]
    F: np.ndarray
    gain: tuple[np.ndarray, ...]
    prediction_covariance: tuple[np.ndarray, ...]
    innovation_covariance: tuple[np.ndarray, ...]
    riccati_error: tuple[float, ...]
    spectral_radius: tuple[float, ...]
    kc_max: tuple[float, ...]
    kc_active: bool = False

    def innovation_lines(self, outputs, maneuvers) -> list[str]:
        """The summary's lines on the innovation covariance G beside R, per maneuver: sqrt(diag G),
        det G and det diag(G) (the figure a filter with a diagonal innovation covariance reports as det R)."""
        lines = []
        for k, G in enumerate(self.innovation_covariance):
            G = np.asarray(G)
            label = f" [{maneuvers[k]}]" if len(self.innovation_covariance) > 1 and k < len(maneuvers) else ""
            if G.ndim != 2 or G.shape[0] != len(outputs):
                continue
            d = np.diag(G)
            std = ", ".join(f"{o} {np.sqrt(v):.4g}" if v >= 0 else f"{o} n/a" for o, v in zip(outputs, d))
            lines.append(f"innovation std (sqrt diag G, G = C P Cᵀ + R){label}: {std}")
            lines.append(f"  det G: {np.linalg.det(G):.4g}   det diag(G): {np.prod(d):.4g}")
        return lines

    def to_dict(self) -> dict:
        """Plain data (lists), read back by :meth:`from_dict`."""
        d = dataclasses.asdict(self)
        d["F"] = self.F.tolist()
        for k in ("gain", "prediction_covariance", "innovation_covariance"):
            d[k] = [np.asarray(a).tolist() for a in getattr(self, k)]
        for k in ("states", "process_noise", "riccati_error", "spectral_radius", "kc_max"):
            d[k] = list(getattr(self, k))
        return d

    @classmethod
    def from_dict(cls, d: dict) -> FilterInfo:
        arr = lambda v: np.array(v, dtype=np.float64)  # noqa: E731  (null -> nan)
        num = lambda vs: tuple(float("nan") if v is None else float(v) for v in vs)  # noqa: E731
        return cls(
            form=str(d["form"]), states=tuple(d["states"]), process_noise=tuple(d["process_noise"]),
            F=arr(d["F"]), gain=tuple(arr(a) for a in d["gain"]),
            prediction_covariance=tuple(arr(a) for a in d["prediction_covariance"]),
            innovation_covariance=tuple(arr(a) for a in d["innovation_covariance"]),
            riccati_error=num(d["riccati_error"]),
            spectral_radius=num(d["spectral_radius"]),
            kc_max=num(d["kc_max"]), kc_active=bool(d.get("kc_active", False)),
        )
