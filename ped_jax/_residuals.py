"""Residual diagnostics and Cramér-Rao bounds corrected for coloured residuals.

The classical Cramér-Rao bound M⁻¹ assumes white output errors.  Real flight
data leave coloured residuals (unmodelled dynamics, turbulence, sensor
dynamics), and then M⁻¹ is too optimistic.  Morelli & Klein (J. Guidance 20(1),
1997; Klein & Morelli, *Aircraft System Identification*, AIAA 2006, ch. 6;
SIDPAC ``m_colores``) replace it by a sandwich built from the residuals' own
autocorrelation; :func:`coloured_information` forms its middle matrix.

That middle matrix is formed from the residuals at the estimate, and the estimate
has absorbed the part of the noise that looks like the model's sensitivities,
which is the part the bracket weighs.  :func:`projection_corrected` adds that part
back in expectation (issue 28).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

WHITENESS_LAG_S = 1.0  # the residual autocorrelation is reported up to this lag
WHITE_LEVEL = 1.96  # the ±1.96/√N band of a white sequence's autocorrelation (95 %)


def coloured_information(J, r, shapes):
    """The middle matrix B of the coloured-residual covariance, summed over maneuvers.

    ``J`` (n_res, n) is the weighted Jacobian dr/dθ and ``r`` (n_res,) the weighted
    residuals, both as :func:`ped_jax._problem.weighted` lays them out: maneuver
    after maneuver, each (N_m, ny) raveled; ``shapes`` the (N_m, ny) of each.

    Derivation.  Near the estimate θ̂ the ML normal equations give
    θ̂ - θ = M⁻¹ Σ_i Sᵢᵀ R⁻¹ vᵢ, with Sᵢ = ∂yᵢ/∂θ the output sensitivities, vᵢ the
    output noise and M = Σ_i Sᵢᵀ R⁻¹ Sᵢ the information matrix.  Its covariance is
    then, with no assumption on the noise's colour,

        Cov θ̂ = M⁻¹ [Σ_i Σ_j Sᵢᵀ R⁻¹ E(vᵢ vⱼᵀ) R⁻¹ Sⱼ] M⁻¹,

    and for white noise (E vᵢvⱼᵀ = R δᵢⱼ) the bracket is M: the classical bound.
    Morelli & Klein estimate E(vᵢ vⱼᵀ) by the residuals' autocorrelation
    R̂(k) = (1/N) Σ_t e_{t+k} e_tᵀ, k = i - j, over all lags.  With W the weighting
    (WᵀW = R⁻¹), Jᵢ = W Sᵢ and rᵢ = W eᵢ the bracket is Σ_i Σ_j Jᵢᵀ R̂_r(i-j) Jⱼ, R̂_r
    the autocorrelation of r.  That double sum is a quadratic form in a Toeplitz
    matrix; zero-padded to L ≥ 2N samples it is circulant and diagonal in
    Fourier space: with ĝ(ω) = Ĵ(ω)ᴴ r̂(ω) (an n-vector per frequency),
    B = (1/(N L)) Σ_ω Re ĝ(ω) ĝ(ω)ᴴ: O(n N log N) instead of O(n² N²).

    It runs once per estimation, after the iterations, on the host (NumPy).
    """
    J, r = np.asarray(J), np.asarray(r)
    out, start = np.zeros((J.shape[1], J.shape[1])), 0
    n = J.shape[1]
    for N, ny in shapes:
        size = N * ny
        Jm = J[start:start + size].reshape(N, ny, n)
        rm = r[start:start + size].reshape(N, ny)
        start += size
        L = 1 << int(math.ceil(math.log2(2 * N)))
        Jh = np.fft.rfft(Jm, n=L, axis=0)  # (F, ny, n)
        rh = np.fft.rfft(rm, n=L, axis=0)  # (F, ny)
        g = np.einsum("fyk,fy->fk", np.conj(Jh), rh)
        # rfft keeps the non-negative frequencies: the others are conjugates (weight 2).
        w = np.full(Jh.shape[0], 2.0)
        w[0] = w[-1] = 1.0
        out = out + np.real(np.einsum("f,fk,fl->kl", w, g, np.conj(g))) / (N * L)
    return out


PROJECTION_MAX_PARAMETERS = 48  # above this many bounded parameters the (n², n²) correction is skipped


def shift_products(J, shapes):
    """Per maneuver, D(s) = Σ_i Jᵢᵀ J_{i+s} for every shift s = -(N-1) … N-1, as one (Σ(2N-1), n, n) array
    with each maneuver's shifts scaled by 1/√N (so that Σ_s D(s) C D(s)ᵀ carries the 1/N of R̂)."""
    J = np.asarray(J)
    n, out, start = J.shape[1], [], 0
    for N, ny in shapes:
        Jm = J[start:start + N * ny].reshape(N, ny, n).transpose(1, 2, 0)  # time last: contiguous FFTs
        start += N * ny
        L = _fft_length(2 * N - 1)  # >= 2N - 1: the circular correlation is the linear one
        Jh = np.fft.rfft(Jm, n=L, axis=-1)
        D = np.fft.irfft(np.einsum("yaf,ybf->abf", np.conj(Jh), Jh, optimize=True), n=L, axis=-1)  # shift s at index s mod L
        out.append(np.concatenate([D[..., L - N + 1:], D[..., :N]], axis=-1).transpose(2, 0, 1) / math.sqrt(N))
    return np.concatenate(out)


def _fft_length(k: int) -> int:
    """The least length >= k with no prime factor above 5 (fast for pocketfft)."""
    while True:
        m = k
        for p in (2, 3, 5):
            while m % p == 0:
                m //= p
        if m == 1:
            return k
        k += 1


def projection_corrected(B, J, shapes, cov):
    """The coloured middle matrix with the part of the noise that the estimate absorbed put back.

    Near the estimate the residuals are r̂ = r − J δ, δ = θ̂ − θ (to first order), and
    :func:`coloured_information` is a quadratic form Q(·) of them.  Of Q(r), which
    estimates the bracket B of the sandwich, the residuals keep Q(r̂); the part
    Q(J δ) went into the estimate.  Its expectation is linear in Cov δ = M⁻¹ B M⁻¹:

        E Q(J δ) = 𝓛(M⁻¹ B M⁻¹),   𝓛(C) = Σ_m (1/N_m) Σ_s D(s) C D(s)ᵀ,   D(s) = Σ_i Jᵢᵀ J_{i+s},

    so B solves B = Q(r̂) + 𝓛(M⁻¹ B M⁻¹): an (n², n²) linear system (the cross terms of
    r̂ and J δ are left out).  For white noise it returns M in expectation, as the
    classical bound; for a long record with short correlations 𝓛 is small and B ≈ Q(r̂).
    ``cov`` is M⁻¹ (of the same parameters as ``J``'s columns).  Where the solution is
    not positive semi-definite (𝓛 M⁻¹·M⁻¹ has a spectral radius ≥ 1: the residuals
    cannot tell the noise's size) or n > :data:`PROJECTION_MAX_PARAMETERS`, ``B`` is
    returned unchanged.
    """
    B, cov = np.asarray(B, dtype=np.float64), np.asarray(cov, dtype=np.float64)
    n = B.shape[0]
    if n == 0 or n > PROJECTION_MAX_PARAMETERS or not (np.all(np.isfinite(B)) and np.all(np.isfinite(cov))):
        return B
    D = shift_products(J, shapes)
    D2 = D.reshape(D.shape[0], n * n)
    # Σ_s D[a,b] D[c,d] -> the operator on row-major vec C: vec(D C Dᵀ)[(a,c)] = Σ_(b,d) D[a,b] D[c,d] C[b,d]
    op = (D2.T @ D2).reshape(n, n, n, n).transpose(0, 2, 1, 3).reshape(n * n, n * n)
    T = op @ np.kron(cov, cov)
    try:
        Bc = np.linalg.solve(np.eye(n * n) - T, B.ravel()).reshape(n, n)
    except np.linalg.LinAlgError:
        return B
    Bc = 0.5 * (Bc + Bc.T)
    w = np.linalg.eigvalsh(Bc) if np.all(np.isfinite(Bc)) else np.array([-1.0])
    if w.min() < -1e-9 * max(abs(w).max(), 1e-300):
        return B
    return Bc


def sandwich(cov, B):
    """M⁻¹ B M⁻¹, symmetrised (``cov`` = M⁻¹)."""
    C = cov @ B @ cov
    return 0.5 * (C + C.T)


def covariance(M) -> np.ndarray:
    """The classical Cramér-Rao covariance M⁻¹, by a Cholesky factor of the scaled M (NumPy).

    M is scaled to a unit diagonal first (D⁻¹ M D⁻¹, D = √diag M), so that parameters of
    very different sizes do not spoil the factor.  All NaN where M is not positive
    definite (a zero diagonal entry included) or not finite.
    """
    M = np.asarray(M, dtype=np.float64)
    n = M.shape[0]
    if not np.all(np.isfinite(M)):
        return np.full((n, n), np.nan)
    d = np.sqrt(np.maximum(np.diag(M), 0.0))
    s = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
    try:
        L = np.linalg.cholesky(M * s[:, None] * s[None, :])
    except np.linalg.LinAlgError:
        return np.full((n, n), np.nan)
    L_inv = np.linalg.solve(L, np.eye(n))
    inv = L_inv.T @ L_inv
    return inv * (s[:, None] * s[None, :])


@dataclasses.dataclass(frozen=True)
class ResidualDiagnostics:
    """How white the output residuals are, per output (maneuvers pooled).

    ``autocorrelation[k, i]`` is output i's residual autocorrelation at lag k
    samples (k = 0 … ``max_lag``, 1 at lag 0); ``lag1`` its lag-1 value;
    ``outside`` the fraction of lags 1 … ``max_lag`` outside ±``limit``
    (= 1.96/√N, the 95 % band of a white sequence); ``white`` whether that many
    lags outside is plausible for white residuals (no more than a white
    sequence gives in 99 of 100 cases, by the binomial law with p = 0.05).
    """

    outputs: tuple[str, ...]
    dt: float
    max_lag: int
    n_samples: int
    limit: float
    autocorrelation: np.ndarray
    lag1: dict[str, float]
    outside: dict[str, float]
    white: dict[str, bool]

    @property
    def coloured(self) -> tuple[str, ...]:
        """The outputs whose residuals fail the whiteness test."""
        return tuple(o for o in self.outputs if not self.white[o])

    def to_dict(self) -> dict:
        return {"outputs": list(self.outputs), "dt": self.dt, "max_lag": self.max_lag,
                "n_samples": self.n_samples, "limit": self.limit,
                "autocorrelation": self.autocorrelation.tolist(), "lag1": self.lag1,
                "outside": self.outside, "white": self.white}

    @classmethod
    def from_dict(cls, d: dict) -> ResidualDiagnostics:
        return cls(tuple(d["outputs"]), float(d["dt"]), int(d["max_lag"]), int(d["n_samples"]),
                   float(d["limit"]), np.array(d["autocorrelation"], dtype=np.float64),
                   {k: float(v) for k, v in d["lag1"].items()},
                   {k: float(v) for k, v in d["outside"].items()},
                   {k: bool(v) for k, v in d["white"].items()})


def autocorrelation(residuals, max_lag: int) -> np.ndarray:
    """The pooled, normalised residual autocorrelation, (max_lag + 1, ny).

    Each maneuver contributes Σ_t e_{t+k} e_t over its own samples (lags never
    cross maneuvers); the sums are divided by the pooled lag-0 value.  A channel
    with zero residuals gets 0 beyond lag 0.
    """
    ny = residuals[0].shape[1]
    acc = np.zeros((max_lag + 1, ny))
    for e in residuals:
        e = np.asarray(e, dtype=np.float64)
        N = e.shape[0]
        L = 1 << int(math.ceil(math.log2(2 * N)))
        spec = np.fft.rfft(e, n=L, axis=0)
        acov = np.fft.irfft(spec * np.conj(spec), n=L, axis=0)[:max_lag + 1]
        acc[:min(max_lag + 1, N)] += acov[:min(max_lag + 1, N)]
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = np.where(acc[0] > 0, acc / np.where(acc[0] > 0, acc[0], 1.0), 0.0)
    rho[0] = 1.0
    return rho


def _binomial_quantile(n: int, p: float, q: float) -> int:
    """The smallest c with P(X ≤ c) ≥ q, X ~ Binomial(n, p)."""
    total = 0.0
    for c in range(n + 1):
        total += math.comb(n, c) * p**c * (1 - p) ** (n - c)
        if total >= q:
            return c
    return n


def diagnose(residuals, outputs, dt: float, lag_s: float = WHITENESS_LAG_S) -> ResidualDiagnostics:
    """The whiteness diagnostics of residuals (a list of (N_m, ny)) sampled every ``dt`` s."""
    N = int(sum(np.asarray(e).shape[0] for e in residuals))
    shortest = min(np.asarray(e).shape[0] for e in residuals)
    max_lag = int(max(1, min(round(lag_s / dt), shortest - 1)))
    rho = autocorrelation(residuals, max_lag)
    limit = WHITE_LEVEL / math.sqrt(N)
    allowed = _binomial_quantile(max_lag, 0.05, 0.99)
    count = np.sum(np.abs(rho[1:]) > limit, axis=0)
    return ResidualDiagnostics(
        outputs=tuple(outputs), dt=float(dt), max_lag=max_lag, n_samples=N, limit=limit,
        autocorrelation=rho, lag1={o: float(rho[1, i]) for i, o in enumerate(outputs)},
        outside={o: float(count[i] / max_lag) for i, o in enumerate(outputs)},
        white={o: bool(count[i] <= allowed) for i, o in enumerate(outputs)},
    )
