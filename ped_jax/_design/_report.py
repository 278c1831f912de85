"""The result of :func:`ped_jax.inputs.design`: the designed input, its predicted bounds beside
those of the comparison inputs, the active limits, a table and plots."""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping, Sequence

import numpy as np

from .._data._maneuver import Maneuver


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One input and what the model predicts for it (all on the record's samples).

    ``v`` is the input as flown (n_samples, n_inputs); ``U``, ``X``, ``Y`` the model's inputs,
    states and outputs (with a closed loop, ``U`` are the surfaces it moves); ``std`` and
    ``rel_std`` the predicted Cramér-Rao standard deviations (absolute, and relative to the
    prior value); ``worst`` the largest relative one over the design's target parameters;
    ``scale`` the factor per input that brought it onto its limits; ``ratios`` each limit's
    use (1 = on it); ``active`` the limits it is on.
    """

    name: str
    v: np.ndarray
    U: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    information: np.ndarray
    std: dict[str, float]
    rel_std: dict[str, float]
    worst: float
    worst_parameter: str
    scale: np.ndarray
    ratios: dict[str, dict[str, float]]
    active: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class InputDesign:
    """A designed input (see :func:`ped_jax.inputs.design`).

    ``t`` [s] and ``u`` (one column per designed input, ``input_names``) are the input,
    ready for a :class:`ped_jax.Maneuver` (:meth:`inputs`, or :meth:`maneuver` for the
    estimation model's channels).  ``candidates`` holds the designed input (``"designed"``)
    and the comparison inputs (``"3211"``, ``"multisine"``) with their predicted CR bounds;
    ``active`` names the limits the designed input is on; ``how`` says which model the
    design used (open loop or closed loop, coupled or decoupled equations).  A multisine
    design gives ``frequencies`` [Hz], ``amplitudes`` and ``phases`` [rad] per input (each
    harmonic ``a cos(2π f (t - t_start) + φ)``); a step design its ``levels`` (per input, in
    the input's unit) of ``step`` seconds each.  ``objective`` holds each start's exact criterion (worst relative
    CR bound, weighted sum of relative variances, or -log det M) and ``steps`` its
    final criterion value and BFGS steps; ``seconds`` the design's wall time.
    """

    t: np.ndarray
    u: np.ndarray
    input_names: tuple[str, ...]
    family: str
    criterion: str
    how: str
    parameters: tuple[str, ...]
    values: dict[str, float]
    targets: tuple[str, ...]
    candidates: dict[str, Candidate]
    active: tuple[str, ...]
    t_start: float
    period: float
    frequencies: tuple[np.ndarray, ...] = ()
    amplitudes: tuple[np.ndarray, ...] = ()
    phases: tuple[np.ndarray, ...] = ()
    levels: np.ndarray | None = None
    step: float | None = None
    objective: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    steps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))
    seconds: float = math.nan
    model_inputs: tuple[str, ...] = ()
    states: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    initial_state: dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def designed(self) -> Candidate:
        return self.candidates["designed"]

    def inputs(self, names: Sequence[str] | None = None, which: str = "designed") -> dict[str, np.ndarray]:
        """The input by channel name (default: ``input_names``), for a :class:`ped_jax.Maneuver`."""
        names = self.input_names if names is None else tuple(names)
        if isinstance(names, str) or len(names) != len(self.input_names):
            raise ValueError(f"names: expected {len(self.input_names)} channel names, got {names!r}")
        v = self._candidate(which).v
        return {n: v[:, j].copy() for j, n in enumerate(names)}

    def maneuver(self, which: str = "designed", noise: Mapping[str, float] | None = None, seed: int = 0,
                 name: str | None = None) -> Maneuver:
        """The predicted maneuver for the estimation model: its inputs (with a closed loop, the
        surfaces it moves), its outputs as predicted, plus white ``noise`` (output -> std, drawn
        with ``seed``) if given, and the initial state."""
        c = self._candidate(which)
        rng = np.random.default_rng(seed)
        outputs = {o: c.Y[:, i].copy() for i, o in enumerate(self.outputs)}
        for o, s in dict(noise or {}).items():
            if o not in outputs:
                raise ValueError(f"noise: {o!r} is not an output; outputs are {list(self.outputs)}")
            outputs[o] = outputs[o] + float(s) * rng.standard_normal(self.t.size)
        return Maneuver(self.t, {n: c.U[:, j].copy() for j, n in enumerate(self.model_inputs)}, outputs,
                        name=name or which, initial_state=dict(self.initial_state))

    def _candidate(self, which: str) -> Candidate:
        if which not in self.candidates:
            raise ValueError(f"which: {which!r} is not one of {list(self.candidates)}")
        return self.candidates[which]

    def table(self) -> str:
        """The predicted CR std of each parameter (% of its prior value) for every input, the
        worst one, and the limits each input is on."""
        names = list(self.candidates)
        width = max(12, *(len(n) for n in self.parameters))
        head = f"{'parameter':{width}s} {'prior':>11s} " + " ".join(f"{n + ' %':>12s}" for n in names)
        lines = [f"predicted CR std (% of the prior value); {self.how}", head, "-" * len(head)]
        for p in self.parameters:
            cells = " ".join(f"{100 * self.candidates[n].rel_std[p]:12.4g}" for n in names)
            lines.append(f"{p:{width}s} {self.values[p]:11.4g} {cells}")
        lines.append(f"{'worst':{width}s} {'':11s} "
                     + " ".join(f"{100 * self.candidates[n].worst:12.4g}" for n in names))
        ref = self.designed.worst
        lines.append(f"{'worst / designed':{width}s} {'':11s} "
                     + " ".join(f"{self.candidates[n].worst / ref:12.3g}" for n in names))
        for n in names:
            lines.append(f"{n}: on the limits {', '.join(self.candidates[n].active) or 'none'}")
        return "\n".join(lines)

    def plot(self, path: str | os.PathLike | None = None, states: Sequence[str] | None = None, dpi: int = 150):
        """The inputs side by side (one column per candidate) over the predicted response of
        ``states`` (default: the limited ones, else all), as a matplotlib Figure; saved to ``path``."""
        from .._results import _plot_style as S  # matplotlib only when plotting

        names = list(self.candidates)
        show = list(states) if states is not None else list(self.states)
        bad = [s for s in show if s not in self.states]
        if bad:
            raise ValueError(f"states: {bad} are not states of the model {list(self.states)}")
        rows = len(self.input_names) + len(show)
        fig, axes = S.panels(rows, f"Designed input against 3211 and multisine ({self.how})", width=11.0)
        for j, n in enumerate(names):
            c, style = self.candidates[n], S.series_style(j)
            style = dict(color=style["color"], ls=S.STYLES[j % len(S.STYLES)] if j else "-", lw=1.1)
            label = f"{n} (worst CR {100 * c.worst:.3g} %)"
            for i, inp in enumerate(self.input_names):
                axes[i].plot(self.t, c.v[:, i], label=label, **style)
                axes[i].set_ylabel(inp)
            for k, s in enumerate(show):
                axes[len(self.input_names) + k].plot(self.t, c.X[:, self.states.index(s)], **style)
                axes[len(self.input_names) + k].set_ylabel(s)
        axes[-1].set_xlabel("t [s]")
        S.legend(fig, axes)
        return S.finish(fig, path, dpi)
