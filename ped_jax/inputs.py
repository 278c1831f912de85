"""Input design: multisteps (3211, 2-1-1, doublet, pulse) and orthogonal multisines.

Every function returns sampled arrays ready for a :class:`ped_jax.Maneuver`:
``t`` from 0 with the sample time ``dt``, the input zero for ``t_start`` seconds
before it starts and zero after it ends, up to ``duration``.  Amplitudes are in
the input's own unit (radians for a control surface).

The multisines are the design of SIDPAC's ``mkmsswp`` (Morelli, *Multiple input
design for real-time parameter estimation in the frequency domain*, IFAC SYSID
2003): harmonics of the base frequency 1/T over a band, given to the inputs in
turn, so that the inputs are mutually orthogonal over T; Schroeder phases, then
phases optimised for a low relative peak factor; each signal shifted in time to
start and end at zero.

:func:`design` designs an input for a model: the multisine amplitudes and phases (or the levels
of steps) that maximise the Fisher information of chosen parameters under limits on the peak,
the rms and the excursions of the states (``ped_jax._design``).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.scipy.special import logsumexp

from ._compile import program
from ._data._maneuver import real_array, real_number

from ._design._report import InputDesign

if TYPE_CHECKING:
    from ._model._model import Model

__all__ = ["InputDesign", "Multisine", "design", "doublet", "multisine", "multistep", "multistep_211", "multistep_3211", "pulse",
           "relative_peak_factor"]

_EDGE_TOL = 1e-9  # a sample within 1e-9 dt of an edge is on it (rounding of t = k dt)


# -- multisteps ----------------------------------------------------------------------
def multistep(pattern: Sequence[float] | str, amplitude: float, step: float, *, dt: float | None = None,
              t_start: float = 1.0, duration: float | None = None,
              t: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A multistep input: steps of alternating sign, ``pattern`` giving their lengths.

    On the grid of ``dt`` a level starts at the first sample at or after its edge
    (a sample on the edge to rounding included), so steps that are whole multiples
    of ``dt`` have exact sample counts.  On given times ``t`` the level at each time
    is the input's there (edge <= t < next edge).

    Arguments:
        pattern: the step lengths in units of ``step``, the first one +amplitude,
            then alternating: ``(3, 2, 1, 1)`` or ``"3211"`` / ``"3-2-1-1"`` is a
            3211, ``(1, 1)`` a doublet, ``(1,)`` a pulse.
        amplitude: the level of the first step (negative: start downward).
        step: the time unit of the pattern [s].
        dt: the sample time [s] (not with ``t``).
        t_start: when the first step begins [s]; the input is zero before.
        duration: the length of the record [s]; default: the input's end plus as long
            again, for the free response (not with ``t``).
        t: sample on these times instead of ``dt`` and ``duration``; like ``duration`` they must
            cover the input (from ``t_start`` to its end), with a time in every step.

    Returns:
        ``(t, u)``: the times [s] and the input, float64 arrays of equal length.
    """
    lengths = _pattern(pattern)
    amp = real_number("amplitude", amplitude)
    unit = _positive("step", step)
    t0 = _non_negative("t_start", t_start)
    edges = t0 + unit * np.cumsum(np.r_[0.0, lengths])
    given = t is not None
    t = _times(dt, duration, t, edges[-1], 2 * edges[-1] - t0, shortest=unit)
    if given:
        _check_span(t, t0, edges[-1], unit)
    return t, _levels(t, edges, amp, 0.0 if given else _EDGE_TOL * float(dt), every_step=given)


def _sampled_multistep(pattern, amplitude: float, step: float, t, t_start: float) -> np.ndarray:
    """The multistep's levels at the times ``t`` as they are, cut where they end or begin.

    For a record cut from a longer input (``examples.multistep_3211``, as it always was); the
    public functions refuse such times.
    """
    lengths = _pattern(pattern)
    edges = _non_negative("t_start", t_start) + _positive("step", step) * np.cumsum(np.r_[0.0, lengths])
    t = _times(None, None, t, edges[-1], edges[-1], shortest=step)
    return _levels(t, edges, real_number("amplitude", amplitude), 0.0, every_step=False)


def _levels(t: np.ndarray, edges: np.ndarray, amp: float, tol: float, every_step: bool) -> np.ndarray:
    u = np.zeros_like(t)
    for k in range(edges.size - 1):
        level = (t >= edges[k] - tol) & (t < edges[k + 1] - tol)
        if every_step and not level.any():  # on the grid of dt every step has samples
            raise ValueError(f"t: no time falls in the step of pattern[{k}] ({edges[k]:g} s <= t < "
                             f"{edges[k + 1]:g} s): the times are too sparse for the input")
        u[level] = amp * (1.0 if k % 2 == 0 else -1.0)
    return u


def _check_span(t: np.ndarray, start: float, end: float, unit: float) -> None:
    """Given times must cover the input from ``start`` to ``end``, as ``duration`` must."""
    tol = 1e-9 * max(abs(end), unit)
    if t.max() < end - tol:
        raise ValueError(f"t: the times end at {t.max():g} s, before the input does (at {end:g} s; "
                         f"it starts at t_start = {start:g} s)")
    if t.min() > start + tol:
        raise ValueError(f"t: the times start at {t.min():g} s, after the input begins (t_start = {start:g} s)")


def multistep_3211(amplitude: float, step: float, **timing) -> tuple[np.ndarray, np.ndarray]:
    """A 3-2-1-1: +A for 3 ``step``, -A for 2, +A for 1, -A for 1; ``timing`` as :func:`multistep`."""
    return multistep((3, 2, 1, 1), amplitude, step, **timing)


def multistep_211(amplitude: float, step: float, **timing) -> tuple[np.ndarray, np.ndarray]:
    """A 2-1-1: +A for 2 ``step``, -A for 1, +A for 1; ``timing`` as :func:`multistep`."""
    return multistep((2, 1, 1), amplitude, step, **timing)


def doublet(amplitude: float, step: float, **timing) -> tuple[np.ndarray, np.ndarray]:
    """A doublet: +A for ``step``, then -A for ``step``; ``timing`` as :func:`multistep`."""
    return multistep((1, 1), amplitude, step, **timing)


def pulse(amplitude: float, width: float, **timing) -> tuple[np.ndarray, np.ndarray]:
    """A pulse: +A for ``width`` seconds; ``timing`` as :func:`multistep`."""
    return multistep((1,), amplitude, _positive("width", width), **timing)


# -- multisines ----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Multisine:
    """Orthogonal multisine inputs (see :func:`multisine`).

    ``t`` [s] and ``u`` (one column per input) are the record; the multisine runs
    from ``t_start`` for one ``period`` T.  Input j is a sum of cosines at
    ``frequencies[j]`` [Hz] = ``harmonics[j]`` / T with ``phases[j]`` [rad], time
    measured from ``t_start``.  ``relative_peak_factor[j]`` is input j's
    (max - min) / (2 sqrt(2) rms) over the period, ``schroeder_peak_factor[j]``
    the same with Schroeder's phases, before the optimisation.
    """

    t: np.ndarray
    u: np.ndarray
    period: float
    t_start: float
    harmonics: tuple[np.ndarray, ...]
    frequencies: tuple[np.ndarray, ...]
    phases: tuple[np.ndarray, ...]
    relative_peak_factor: np.ndarray
    schroeder_peak_factor: np.ndarray

    @property
    def n_inputs(self) -> int:
        return self.u.shape[1]

    def inputs(self, names: Sequence[str]) -> dict[str, np.ndarray]:
        """The inputs by name, for ``Maneuver(design.t, design.inputs(["de", "da"]), ...)``.

        Arguments:
            names: one channel name per input, in order.

        Returns:
            name -> the input's time history.
        """
        if isinstance(names, str) or len(names) != self.n_inputs:
            raise ValueError(f"names: expected {self.n_inputs} channel names (one per input), got {names!r}")
        return {n: self.u[:, j].copy() for j, n in enumerate(names)}


def multisine(n_inputs: int, amplitude: float | Sequence[float], f_min: float, f_max: float, period: float,
              *, dt: float, t_start: float = 1.0, duration: float | None = None) -> Multisine:
    """Mutually orthogonal multisines for ``n_inputs`` inputs at once (SIDPAC's ``mkmsswp``).

    The harmonics k/T of the base frequency 1/T (T = ``period``) inside
    [``f_min``, ``f_max``] are dealt to the inputs in turn (input 0 gets the 1st,
    (n+1)th, ... harmonic), so each input covers the band evenly and, as distinct
    harmonics are orthogonal over T (exactly, on the sample grid), the inputs are
    uncorrelated over the multisine.  Each input is a flat-spectrum sum of
    cosines: Schroeder's phases, then optimised for a low relative peak factor
    (a smooth max - min minimised by BFGS at increasing sharpness, from
    Schroeder's phases and from seven fixed perturbations of them), then shifted in
    time to the zero crossing that keeps the peak factor lowest, so that the input
    starts and ends at zero.  Each input is scaled so that its largest |u| is its
    amplitude (``mkmsswp`` scales the sum of unit components instead).  The design
    is deterministic.

    Arguments:
        n_inputs: how many inputs.
        amplitude: the peak |u| of every input, or one per input.
        f_min, f_max: the band [Hz]; ``f_max`` below the Nyquist frequency 1/(2 dt).
        period: T [s], the length of the multisine, a whole number of samples.
        dt: the sample time [s].
        t_start: when the multisine begins [s] (rounded to a sample); zero before.
        duration: the record length [s]; default ``t_start`` + T + ``t_start``.

    Returns:
        A :class:`Multisine`: ``.t``, ``.u`` (n_samples, n_inputs), the harmonics,
        frequencies, phases and relative peak factors.
    """
    m, amps, T, h, k0, N, harmonics = _multisine_args(n_inputs, amplitude, f_min, f_max, period, dt, t_start)
    t = _times(h, duration, None, k0 * h + T, 2 * k0 * h + T, shortest=h)
    u = np.zeros((t.size, m))
    phases, rpf, rpf0 = [], np.zeros(m), np.zeros(m)
    for j, k in enumerate(harmonics):
        phi0 = _schroeder(k)
        rpf0[j] = relative_peak_factor(_cosines(k, phi0, N))
        phi = _zero_start(k, _optimise(k, phi0, N), N)
        period_u = _cosines(k, phi, N, N + 1)  # the last sample is t = T: the first again (0)
        u[k0:k0 + N + 1, j] = amps[j] * period_u / np.abs(period_u).max()
        rpf[j] = relative_peak_factor(period_u[:N])
        phases.append(phi)
    return Multisine(t=t, u=u, period=T, t_start=k0 * h, harmonics=tuple(harmonics),
                     frequencies=tuple(k / T for k in harmonics), phases=tuple(phases),
                     relative_peak_factor=rpf, schroeder_peak_factor=rpf0)


def relative_peak_factor(u) -> float | np.ndarray:
    """RPF = (max u - min u) / (2 sqrt(2) rms u): 1 for a sine, 1/sqrt(2) for a square wave.

    Arguments:
        u: a signal (1-D), or signals in the columns of a 2-D array.

    Returns:
        The relative peak factor (a float; one per column for 2-D ``u``).
    """
    a = real_array("u", u)
    if a.ndim not in (1, 2) or a.shape[0] < 2:
        raise ValueError(f"u: expected a 1-D signal or signals in columns, with 2 samples or more; got shape "
                         f"{a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("u: holds non-finite values")
    rms = np.sqrt(np.mean(a ** 2, axis=0))
    if np.any(rms == 0):
        raise ValueError("u: a signal is zero throughout; its peak factor is not defined")
    rpf = (a.max(axis=0) - a.min(axis=0)) / (2.0 * math.sqrt(2.0) * rms)
    return float(rpf) if a.ndim == 1 else rpf


def _multisine_args(n_inputs, amplitude, f_min, f_max, period, dt, t_start):
    if isinstance(n_inputs, (bool, np.bool_)) or not isinstance(n_inputs, (int, np.integer)) or n_inputs < 1:
        raise ValueError(f"n_inputs: expected a whole number >= 1, got {n_inputs!r}")
    m = int(n_inputs)
    if np.ndim(amplitude) == 0:
        amps = [real_number("amplitude", amplitude)] * m
    else:
        amps = [real_number(f"amplitude[{j}]", a) for j, a in enumerate(amplitude)]
        if len(amps) != m:
            raise ValueError(f"amplitude: expected one value or {m} (one per input), got {len(amps)}")
    h, T = _positive("dt", dt), _positive("period", period)
    N = round(T / h)
    if N < 2 or abs(N * h - T) > 1e-6 * T:
        raise ValueError(f"period: must be a whole number of samples dt = {h:g} s, got T/dt = {T / h:.6g}")
    T = N * h
    lo, hi = _non_negative("f_min", f_min), _positive("f_max", f_max)
    if not hi > lo:
        raise ValueError(f"f_max: must be above f_min = {lo:g} Hz, got {hi:g} Hz")
    if hi >= 0.5 / h:
        raise ValueError(f"f_max: {hi:g} Hz is not below the Nyquist frequency 1/(2 dt) = {0.5 / h:g} Hz")
    k = np.arange(max(1, math.ceil(lo * T - 1e-9)), math.floor(hi * T + 1e-9) + 1)
    if k.size < m:
        raise ValueError(f"f_max: the band [{lo:g}, {hi:g}] Hz holds {k.size} harmonic(s) of 1/T = {1 / T:.4g} Hz, "
                         f"fewer than the {m} input(s): widen the band or lengthen the period")
    k0 = round(_non_negative("t_start", t_start) / h)
    return m, amps, T, h, k0, N, [k[j::m] for j in range(m)]


def _schroeder(k: np.ndarray) -> np.ndarray:
    """Schroeder's phases for a flat spectrum (his Eq. 5, as in ``mkmsswp``), n = 1 ... M:
    φ_n = φ_{n-1} - 2π (f_n - f_{n-1}) T Σ_{i<n} p_i with f = k/T and powers p_i = 1/M."""
    M = k.size
    phi = np.zeros(M)
    for n in range(1, M):
        phi[n] = phi[n - 1] - 2.0 * np.pi * (k[n] - k[n - 1]) * n / M
    return phi


def _cosines(k: np.ndarray, phi: np.ndarray, N: int, n: int | None = None) -> np.ndarray:
    """Σ cos(2π k i/N + φ) at the samples i < n (default N) of a period of N samples.

    ``(k i) mod N`` keeps the argument exact, so that sample N repeats sample 0 bit for bit.
    """
    i = np.arange(N if n is None else n)
    return np.cos(2.0 * np.pi * ((np.outer(k, i) % N) / N) + phi[:, None]).sum(axis=0)


_BETAS = (8.0, 32.0, 128.0, 512.0)  # sharpness of the smooth max, in units of the rms
_STARTS = 8  # Schroeder's phases and seven fixed perturbations of them


def _smooth_range(phi, args):
    """(1/β) log Σ exp(βu) + (1/β) log Σ exp(-βu) ≈ max u - min u, u at unit rms on the fine grid."""
    beta, bins, amp, n_grid = args
    X = jnp.zeros(n_grid // 2 + 1, jnp.complex128).at[bins].add(amp * jnp.exp(1j * phi))
    u = jnp.fft.irfft(X, n=n_grid) * (n_grid / 2)  # = Σ amp cos(2π k l/L + φ)
    return (logsumexp(beta * u) + logsumexp(-beta * u)) / beta


def _minimise(phis, beta, bins, amp, n_grid):
    solver = optx.BFGS(rtol=1e-7, atol=1e-7)
    one = lambda p: optx.minimise(_smooth_range, solver, p, args=(beta, bins, amp, n_grid),  # noqa: E731
                                  max_steps=300, throw=False).value
    return jax.vmap(one)(phis)


_minimise_jit = program(_minimise, jit=jax.jit, static_argnums=4)


def _optimise(k: np.ndarray, phi0: np.ndarray, N: int) -> np.ndarray:
    """Phases of low peak factor on the N-sample grid, never worse there than ``phi0``.

    The search runs on a fine grid of L >= 16 points per cycle of the highest
    harmonic (the peaks between samples count too); the phase vector is padded to a
    power of two, so that one compiled program serves many designs.
    """
    M = k.size
    Mp = max(16, 1 << (M - 1).bit_length())
    L = max(512, 1 << int(16 * k.max() - 1).bit_length())
    bins, amp = np.zeros(Mp, int), np.zeros(Mp)
    bins[:M], amp[:M] = k, math.sqrt(2.0 / M)
    rng = np.random.default_rng(0)
    starts = np.zeros((_STARTS, Mp))
    starts[:, :M] = phi0 + np.r_[np.zeros((1, M)), rng.uniform(-np.pi, np.pi, (_STARTS - 1, M))]
    phis = jnp.asarray(starts)
    for beta in _BETAS:
        phis = _minimise_jit(phis, jnp.float64(beta), jnp.asarray(bins), jnp.asarray(amp), L)
    candidates = [phi0] + [p[:M] for p in np.asarray(phis) if np.all(np.isfinite(p))]
    return min(candidates, key=lambda p: relative_peak_factor(_cosines(k, p, N)))


def _zero_start(k: np.ndarray, phi: np.ndarray, N: int) -> np.ndarray:
    """The phases of the signal shifted in time to start at a zero crossing (the one of lowest
    sampled peak factor): φ + 2π k τ/N for a root τ [samples] of Σ cos(2π k τ/N + φ)."""
    f = lambda tau: np.cos(2.0 * np.pi * np.outer(tau, k) / N + phi).sum(axis=1)  # noqa: E731
    grid = np.linspace(0.0, N, 16 * int(k.max()) + 1)
    v = f(grid)
    idx = np.flatnonzero(np.sign(v[:-1]) != np.sign(v[1:]))
    a, b, fa = grid[idx], grid[idx + 1], v[idx]
    for _ in range(60):  # bisection of every bracket at once
        c = 0.5 * (a + b)
        fc = f(c)
        left = np.sign(fc) == np.sign(fa)
        a, fa, b = np.where(left, c, a), np.where(left, fc, fa), np.where(left, b, c)
    shifted = [np.angle(np.exp(1j * (phi + 2.0 * np.pi * k * tau / N))) for tau in 0.5 * (a + b)]
    return min(shifted, key=lambda p: relative_peak_factor(_cosines(k, p, N)))


# -- designed inputs -----------------------------------------------------------------
def design(
    model: Model, parameters: Sequence[str] | None = None, *, noise: Mapping[str, float],
    amplitude: float | Sequence[float] | Mapping[str, float], duration: float, dt: float,
    inputs: Sequence[str] | None = None, family: str = "multisine", f_min: float = 0.0,
    f_max: float | None = None, period: float | None = None, t_start: float = 1.0, step: float | None = None,
    rms: float | Sequence[float] | Mapping[str, float] | None = None, excursions: Mapping[str, float] | None = None,
    criterion: str = "worst", targets: Sequence[str] | None = None, weights: Mapping[str, float] | None = None,
    coupling: object = "coupled", closed_loop: Callable | None = None,
    initial_state: Mapping[str, float] | None = None, base_inputs: Mapping[str, float] | None = None,
    step_3211: float | None = None, integrator: str = "rk4", starts: int = 8, seed: int = 0, max_steps: int = 200,
) -> InputDesign:
    """An input that maximises the Fisher information of ``parameters`` (Mehra 1974).

    The information matrix M = Σ Sᵀ R⁻¹ S is that of the output-error estimate of the
    parameters at the model's values (the prior), with R = diag(``noise``²): S are the output
    sensitivities that :func:`ped_jax.estimate` uses, by forward-mode differentiation through
    the integration, and the gradient of the criterion with respect to the input parameters is
    one more differentiation of the same program.  optimistix's BFGS minimises the criterion
    from ``starts`` starts at once (one vmapped program per model structure and family shape).
    The limits hold at every iterate: each input is scaled to its peak (and rms) limit, then all
    down where a state would pass its excursion limit; at the end they are checked on the
    samples.  A 3211 (on each input in turn) and the :func:`multisine` of the band, with the same
    peak, duration and limits, are assessed beside it.

    Arguments:
        model: the estimation model (a :class:`ped_jax.Model` or :class:`ped_jax.LinearModel`),
            its parameter values the prior.
        parameters: the parameters to be estimated (default: the model's free ones).
        noise: output -> the expected white-noise std, for every model output.
        amplitude: the peak |u| of the designed inputs: one value, one per input, or by name.
        duration, dt: the record length and sample time [s]; the samples are 0, dt, ... duration.
        inputs: the designed inputs: model inputs (default: all of them), or with
            ``closed_loop`` the names of the loop's inputs (e.g. ``("stick",)``).
        family: ``"multisine"`` (amplitude and phase of each harmonic k/T in [``f_min``,
            ``f_max``], dealt to the inputs in turn as in :func:`multisine`) or ``"steps"``
            (free levels held for ``step`` seconds each, the family of the 3211).
        f_min, f_max: the multisine band [Hz] (``f_max`` below the Nyquist frequency).
        period: the time T [s] the input runs, from ``t_start`` (default: ``duration`` - 2 ``t_start``).
        t_start: when the input begins [s]; it is zero before and after.
        step: the switching time of ``"steps"`` [s], a whole number of samples.
        rms: the largest rms of each input over T (one value, one per input, or by name).
        excursions: state -> the largest |x - x(no input)|, e.g. ``{"alpha": math.radians(5)}``.
        criterion: ``"worst"`` (the largest relative CR bound std/|θ| of ``targets``), ``"D"``
            (log det M) or ``"A"`` (Σ ``weights`` · relative variance of ``targets``).
        targets, weights: the parameters of the worst-bound and A criteria (default:
            ``parameters``); parameter -> its weight in the A criterion (default 1).
        coupling: the equations whose information counts: ``"coupled"``, ``"decoupled"`` or any
            coupling of :func:`ped_jax.estimate` (for an unstable airframe, decoupled: the
            states of the other equations are the measured ones, here the predicted response).
        closed_loop: for an aircraft flown through its control system: a pure JAX function
            ``closed_loop(v, p) -> (U, X)`` from the designed input samples ``v`` (n_samples,
            n_inputs) and the model's parameter dict ``p`` to the model's input samples U
            (n_samples, n_model_inputs: the surfaces the loop moves) and state samples X.
            The information is then the model's on that U, its measured states X.
        initial_state, base_inputs: state -> initial value (default 0); model input -> the
            constant value (trim) the designed input is added to.
        step_3211: the time unit of the comparison 3211 [s] (default: T / (7 n_inputs)).
        integrator: the model's integration, as in :func:`ped_jax.estimate`.
        starts, seed, max_steps: how many starting points are optimised at once (Schroeder's
            phases first, then random ones, drawn with ``seed``), and BFGS steps per start.

    Returns:
        An :class:`InputDesign`: ``.t``, ``.u`` (and ``.inputs()``, ``.maneuver()``), the
        predicted CR bounds of the designed, 3211 and multisine inputs (``.candidates``,
        ``.table()``), the active limits, and ``.plot()``.
    """
    from ._design import _arguments as A
    from ._design._run import run
    names = A.design_inputs(model, inputs, closed_loop)
    t, t0, T = A.timing(dt, duration, t_start, period)
    peak = A.per_input("amplitude", amplitude, names)
    fam, f_hi = A.family(family, t.size, peak, f_min, f_max, step, T, dt, t0, deal=_multisine_args)
    unit = T / (7 * len(names)) if step_3211 is None else _positive("step_3211", step_3211)
    comparisons = {"3211": _sequential_3211(peak, unit, t, t0), "multisine": multisine(
        len(names), list(peak), f_min, f_hi, T, dt=dt, t_start=t0, duration=t[-1]).u}
    return run(A.request(
        model, parameters, noise=noise, t=t, family=fam, names=names, peak=peak, rms=rms, excursions=excursions,
        criterion=criterion, targets=targets, weights=weights, coupling=coupling, closed_loop=closed_loop,
        initial_state=initial_state, base_inputs=base_inputs, integrator=integrator, starts=starts, seed=seed,
        max_steps=max_steps, t_start=t0, period=T, comparisons=comparisons))


def _sequential_3211(peak, unit: float, t: np.ndarray, t0: float) -> np.ndarray:
    """A 3211 on each input in turn: input j's from t0 + 7 j ``unit``."""
    return np.stack([multistep((3, 2, 1, 1), float(a), unit, dt=float(t[1] - t[0]), t_start=t0 + 7 * j * unit,
                               duration=float(t[-1]))[1] for j, a in enumerate(peak)], axis=1)


# -- argument checks -----------------------------------------------------------------
def _pattern(pattern) -> np.ndarray:
    if isinstance(pattern, str):
        text = pattern.strip()
        parts = text.split("-") if "-" in text else list(text)
        if not text or not all(re.fullmatch(r"\s*[1-9]\d*\s*", p) for p in parts):
            raise ValueError(f"pattern: expected step lengths such as \"3211\" or \"3-2-1-1\", got {pattern!r}")
        return np.array([float(p) for p in parts])
    if not isinstance(pattern, Sequence) or not len(pattern):
        raise ValueError(f"pattern: expected a non-empty sequence of step lengths, got {pattern!r}")
    lengths = np.array([real_number(f"pattern[{i}]", v) for i, v in enumerate(pattern)])
    bad = np.flatnonzero(lengths <= 0)
    if bad.size:
        raise ValueError(f"pattern[{bad[0]}]: a step length must be > 0, got {lengths[bad[0]]:g}")
    return lengths


def _times(dt, duration, t, end: float, default_end: float, shortest: float) -> np.ndarray:
    """The sample times: ``t`` as given, or 0, dt, ... up to ``duration`` (default ``default_end``)."""
    if t is not None:
        if dt is not None or duration is not None:
            raise ValueError("t: give either t (the times to sample on) or dt and duration, not both")
        times = real_array("t", t)
        if times.ndim != 1 or times.size < 1 or not np.all(np.isfinite(times)):
            raise ValueError(f"t: expected a 1-D array of finite times, got shape {times.shape}")
        return times
    if dt is None:
        raise ValueError("dt: the sample time is needed (or t, the times to sample on)")
    h = _positive("dt", dt)
    if shortest < h * (1 - 1e-9):
        raise ValueError(f"dt: the sample time {h:g} s is longer than the shortest step ({shortest:g} s)")
    total = default_end if duration is None else _positive("duration", duration)
    if total < end - 1e-9 * max(end, h):
        raise ValueError(f"duration: {total:g} s ends before the input does (at {end:g} s)")
    return np.arange(math.floor(total / h + 1e-9) + 1) * h


def _positive(field: str, value) -> float:
    x = real_number(field, value)
    if not x > 0:
        raise ValueError(f"{field}: must be > 0, got {x:g}")
    return x


def _non_negative(field: str, value) -> float:
    x = real_number(field, value)
    if x < 0:
        raise ValueError(f"{field}: must be >= 0, got {x:g}")
    return x

