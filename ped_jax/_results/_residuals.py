"""Residual diagnostics and Cramér-Rao bounds corrected for coloured residuals.

The classical Cramér-Rao bound M⁻¹ assumes white output errors.  Real flight
data leave coloured residuals (unmodelled dynamics, turbulence, sensor
dynamics), and then M⁻¹ is too optimistic.  Morelli & Klein (J. Guidance 20(1),
1997; Klein & Morelli, *Aircraft System Identification*, AIAA 2006, ch. 6;
SIDPAC ``m_colores``) replace it by a sandwich built from the residuals' own
autocorrelation; :func:`coloured_information` forms its middle matrix.

That middle matrix is formed from the residuals at the estimate, and the estimate
has absorbed the part of the noise that looks like the model's sensitivities,
which is the part the bracket weighs.  Where the noise is the model's response to
process noise (turbulence), :func:`model_noise_information` fits that response's
intensities to the residuals and forms the bracket from the model (issue 28);
elsewhere :func:`projection_corrected` adds the absorbed part back in expectation in
the all-lags sense.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

WHITENESS_LAG_S = 1.0  # the residual autocorrelation is reported up to this lag
WHITE_LEVEL = 1.96  # the ±1.96/√N band of a white sequence's autocorrelation (95 %)


def coloured_information(J, r, shapes, spectra=None):
    """The middle matrix B of the coloured-residual covariance, summed over maneuvers.

    ``J`` (n_res, n) is the weighted Jacobian dr/dθ and ``r`` (n_res,) the weighted
    residuals, both as :func:`ped_jax._oem._problem.weighted` lays them out: maneuver
    after maneuver, each (N_m, ny) raveled; ``shapes`` the (N_m, ny) of each;
    ``spectra`` their :func:`jacobian_spectra`, if already made.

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
    matrix; zero-padded to L ≥ 2N samples (the least with no prime factor above 5)
    it is circulant and diagonal in Fourier space: with ĝ(ω) = Ĵ(ω)ᴴ r̂(ω) (an
    n-vector per frequency),
    B = (1/(N L)) Σ_ω Re ĝ(ω) ĝ(ω)ᴴ: O(n N log N) instead of O(n² N²).

    It runs once per estimation, after the iterations, on the host (NumPy).
    """
    J, r = np.asarray(J), np.asarray(r)
    n = J.shape[1]
    out, start = np.zeros((n, n)), 0
    for (N, ny), (L, Jh) in zip(shapes, spectra if spectra is not None else jacobian_spectra(J, shapes)):
        rh = np.fft.rfft(r[start:start + N * ny].reshape(N, ny), n=L, axis=0).T  # (ny, F)
        start += N * ny
        g = np.einsum("ykf,yf->kf", np.conj(Jh), rh)
        out = out + np.real(np.einsum("f,kf,lf->kl", _rfft_weights(L), g, np.conj(g))) / (N * L)
    return out


def jacobian_spectra(J, shapes) -> list:
    """Per maneuver (L, Ĵ): the weighted Jacobian's DFT along time, Ĵ (ny, n, L//2 + 1), zero-padded
    to L ≥ 2N (the least with no prime factor above 5), for :func:`coloured_information` and
    :func:`shift_products` (computed once for both; time last: contiguous FFTs)."""
    J = np.asarray(J)
    n, out, start = J.shape[1], [], 0
    for N, ny in shapes:
        L = _fft_length(2 * N)
        out.append((L, np.fft.rfft(J[start:start + N * ny].reshape(N, ny, n).transpose(1, 2, 0), n=L, axis=-1)))
        start += N * ny
    return out


PROJECTION_MAX_PARAMETERS = 48  # above this many bounded parameters the (n², n²) correction is skipped


def shift_products(J, shapes, spectra=None):
    """Per maneuver, D(s) = Σ_i Jᵢᵀ J_{i+s} for every shift s = -(N-1) … N-1, as one (Σ(2N-1), n, n) array
    with each maneuver's shifts scaled by 1/√N (so that Σ_s D(s) C D(s)ᵀ carries the 1/N of R̂).
    ``spectra``: :func:`jacobian_spectra` of ``J`` (L ≥ 2N - 1: the circular correlation is the linear one)."""
    out = []
    for (N, _), (L, Jh) in zip(shapes, spectra if spectra is not None else jacobian_spectra(J, shapes)):
        D = np.fft.irfft(np.einsum("yaf,ybf->abf", np.conj(Jh), Jh, optimize=True), n=L, axis=-1)  # shift s at index s mod L
        out.append(np.concatenate([D[..., L - N + 1:], D[..., :N]], axis=-1).transpose(2, 0, 1) / math.sqrt(N))
    return np.concatenate(out)


def _rfft_weights(L: int) -> np.ndarray:
    """The weight of each rfft bin of a length-L real sequence in a sum over all L frequencies:
    the negative ones are conjugates (weight 2), but for zero and, where L is even, Nyquist."""
    w = np.full(L // 2 + 1, 2.0)
    w[0] = 1.0
    if L % 2 == 0:
        w[-1] = 1.0
    return w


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


def projection_corrected(B, J, shapes, cov, spectra=None):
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
    returned unchanged.  ``spectra``: :func:`jacobian_spectra` of ``J``, if already made.
    """
    B, cov = np.asarray(B, dtype=np.float64), np.asarray(cov, dtype=np.float64)
    n = B.shape[0]
    if n == 0 or n > PROJECTION_MAX_PARAMETERS or not (np.all(np.isfinite(B)) and np.all(np.isfinite(cov))):
        return B
    D = shift_products(J, shapes, spectra)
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


MODEL_NOISE_LAG_S = 1.0  # the residual autocovariances fitted by model_noise_information: lags up to this
MODEL_NOISE_MISFIT = 0.4  # above this relative misfit of that fit the noise is not the model's: the fallback
MODEL_NOISE_HIGH_PASS_S = 1.0  # the corner of the high-passed process-noise sources (0.3 and 3 s do as well)


def noise_responses(F, H, W, dt: float, N: int):
    """The noise sources of :func:`model_noise_information` for one maneuver: (g, O, P).

    ``g`` (2 nx + ny, N, ny): the weighted output responses.  Source j < nx is unit white
    process noise on state j of x' = F x (+ w), discretised exactly (Φ = e^{F dt}, one step's
    noise ~ √dt): its response at lag u ≥ 1 is √dt O(u − 1) eⱼ, O(t) = W H Φᵗ (``W`` the
    residual weighting, WᵀW = R⁻¹).  Source nx + c is white noise on weighted output c (lag 0
    only); together those make any white output noise, R included.  Source nx + ny + j is
    source j high-passed (τs/(τs + 1), τ = :data:`MODEL_NOISE_HIGH_PASS_S`): process noise
    with little power at low frequency, as a gust gives in air-relative states (the
    derivative of the wind enters the equations, and the vane sees the wind).
    ``O`` (N, ny, nx): O(t), the free response to an initial state.
    ``P`` (nx, nx, nx): Pⱼ = dt Σ_{u<N} Φᵘ eⱼ eⱼᵀ Φᵘᵀ, the state covariance that source j built
    up before the record (a noise that started N samples earlier).
    Φᵘ is built in blocks of ~√N (two short loops).
    """
    # scipy.linalg: loaded with the scipy.optimize of the fit anyway (not at import)
    import scipy.linalg  # noqa: PLC0415

    F, H, W = (np.asarray(a, dtype=np.float64) for a in (F, H, W))
    nx, ny = F.shape[0], W.shape[0]
    Phi = scipy.linalg.expm(F * dt)
    b = max(1, int(math.ceil(math.sqrt(N))))
    head = np.empty((b, nx, nx))
    head[0] = np.eye(nx)
    for u in range(1, b):
        head[u] = head[u - 1] @ Phi
    step, blocks, M = head[-1] @ Phi, [], np.eye(nx)
    for _ in range(-(-N // b)):
        blocks.append(head @ M)
        M = M @ step
    powers = np.concatenate(blocks)[:N]  # Φᵘ, u < N
    O = (W @ H) @ powers
    g = np.zeros((2 * nx + ny, N, ny))
    g[:nx, 1:] = math.sqrt(dt) * O[:-1].transpose(2, 0, 1)
    g[nx + np.arange(ny), 0, np.arange(ny)] = 1.0
    c = math.exp(-dt / MODEL_NOISE_HIGH_PASS_S)  # g − its first-order low-pass (unit gain at ω = 0)
    g[nx + ny:] = g[:nx] - _one_pole(g[:nx], c)
    P = dt * np.einsum("uaj,ubj->jab", powers, powers)
    return g, O, P


def _one_pole(x, c: float):
    """y[n] = c y[n-1] + (1 - c) x[n] along axis 1 (from rest): the convolution with its impulse
    response (1 - c) cᵏ, by FFT (scipy.signal's lfilter: a 1.3 s import for this one filter)."""
    N = x.shape[1]
    L = _fft_length(2 * N - 1)  # the circular convolution is the linear one
    h = np.fft.rfft((1.0 - c) * c ** np.arange(N), n=L)
    return np.fft.irfft(np.fft.rfft(x, n=L, axis=1) * h[:, None], n=L, axis=1)[:, :N]


def model_noise_information(J, r, shapes, cov, sources, max_lags):
    """The middle matrix B = Jᵀ Σ J for output noise that is the model's response to process
    noise plus white output noise, Σ = Σⱼ qⱼ Σⱼ, the intensities qⱼ ≥ 0 fitted to the residuals'
    autocovariances with the part of the noise the estimate absorbed accounted for (issue 28).

    ``J``, ``r``, ``shapes`` as in :func:`coloured_information`, ``cov`` = M⁻¹; ``sources`` per
    maneuver: its :func:`noise_responses`; ``max_lags`` per maneuver: the lags fitted, k = 0 … K.
    Returns (B, misfit), misfit = ‖A q − b‖/‖b‖ of the fit below; (None, inf) where it fails.

    Why.  Under turbulence the estimate absorbs most of the noise (three quarters of its energy
    for the side gust of tests/results/test_coloured_bounds.py), and the absorbed part, v's component
    along the sensitivities, is what the sandwich weighs.  The residuals cannot show it; the
    model's dynamics can: they say how a disturbance of the states shows in the outputs, hence
    how much of it looks like the sensitivities.

    Derivation.  To first order r̂ = (I − P) v, P = J M⁻¹ Jᵀ, v the weighted noise.  A stationary
    source j with response gⱼ has lag covariances Rⱼ(d) = Σ_u gⱼ(u + d) gⱼ(u)ᵀ (block Toeplitz Σⱼ);
    the autocovariance sums m(k)_ab = Σ_{t<N−k} r̂_{t+k,a} r̂_{t,b} then have, with S_k that
    selector, the expectation

        E m(k) = tr S_k Σ − tr S_k PΣ − tr S_k ΣP + tr S_k PΣP,

    linear in q, each term a correlation formed in Fourier space (zero-padded to L ≥ 2N, so the
    Toeplitz products are exact): tr S_k Σ = (N − k) R(k); tr S_k PΣP = Σ_t J_{t+k,a}·(J Z)_{t,b},
    Z = M⁻¹ Yⱼ M⁻¹, Yⱼ = Jᵀ Σⱼ J = (1/L) Σ_ω Re (Ĵᴴ ĝⱼ)(ĝⱼᴴ Ĵ) (exact); tr S_k PΣ = Σ_d Σ_c
    R(d)_cb Ξ(k − d)_ac, Ξ(e) = Σ_s J_{s+e}·(J M⁻¹)_s, the spectrum Ξ̂ S (ΣP: its transpose).  That
    last one counts the terms of t ∈ [−k, 0) as well: an O(k/N) error of the absorbed part (a
    few % at K/N = 1/30), which saves an FFT of Σⱼ J per source.  A source that starts with the
    record (from rest; a gust that begins at t = 0) is Σⱼ minus the part built up before,
    O Pⱼ Oᵀ (:func:`noise_responses`), of rank nx: its residual part is ρ Pⱼ ρᵀ, ρ = (I − P) O;
    both versions are columns, so the fit chooses.  The fit is non-negative least squares of the
    observed autocovariances m(k)/(N − k) on those columns, and B = Σⱼ qⱼ Yⱼ.

    Where the noise is such a response B is about unbiased (tests/results/test_coloured_bounds.py).
    Where it is not (colour added to the outputs, as an AR(1) sensor noise) the columns miss
    the residuals: the misfit tells, and the caller keeps :func:`projection_corrected`.  White
    residuals also keep it: NNLS would keep the positive part of their sampling noise in q.
    """
    import scipy.optimize  # noqa: PLC0415 - a dependency of jax, loaded only here (not at import)

    J, r, cov = np.asarray(J), np.asarray(r), np.asarray(cov)
    n, start = J.shape[1], 0
    rows, obs, Ys = [], [], None
    for (N, ny), src, K in zip(shapes, sources, max_lags):
        Jm = J[start:start + N * ny].reshape(N, ny, n)
        rm = r[start:start + N * ny].reshape(N, ny)
        start += N * ny
        cols, Y = _noise_terms(Jm, rm, cov, src, int(K))
        rows.append(cols[0])
        obs.append(cols[1])
        Ys = Y if Ys is None else Ys + Y
    A, b = np.concatenate(rows), np.concatenate(obs)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))) or not np.any(b):
        return None, math.inf
    scale = np.sqrt((A ** 2).sum(axis=0))
    scale[scale == 0] = 1.0
    try:
        q = scipy.optimize.nnls(A / scale, b)[0] / scale
    except (RuntimeError, ValueError):
        return None, math.inf
    misfit = float(np.linalg.norm(A @ q - b) / np.linalg.norm(b))
    B = np.einsum("j,jkl->kl", q, Ys)
    if not (np.all(np.isfinite(B)) and np.all(np.diag(B) > 0)):
        return None, math.inf
    return 0.5 * (B + B.T), misfit


def _noise_terms(J, r, cov, sources, K):
    """One maneuver's rows of the fit of :func:`model_noise_information`: ((rows, sources) columns,
    observed autocovariances (rows,)) and the sources' Yⱼ = Jᵀ Σⱼ J, (sources, n, n); the
    sources are those of ``g`` (stationary), then the first nx of them from rest."""
    N, ny, n = J.shape
    g, O, Pj = sources
    L = _fft_length(2 * N)
    wf = _rfft_weights(L)
    Jh = np.fft.rfft(J, n=L, axis=0)  # (F, ny, n)
    JhH = np.conj(Jh).transpose(0, 2, 1)
    Xi = Jh @ cov @ JhH  # Ξ̂ = Ĵ M⁻¹ Ĵᴴ, (F, ny, ny)
    rh = np.fft.rfft(r, n=L, axis=0)
    lag = np.arange(K + 1)
    m = np.fft.irfft(rh[:, :, None] * np.conj(rh)[:, None, :], n=L, axis=0)[:K + 1]
    gh = np.fft.rfft(g, n=L, axis=1).transpose(1, 2, 0)  # ĝ (F, ny, sources): batches over F only (fast)
    a = JhH @ gh  # Ĵᴴ ĝ, (F, n, sources)
    aT = a.transpose(2, 1, 0)
    Y = np.real(aT @ (wf[:, None] * np.conj(aT).transpose(0, 2, 1))) / L  # (sources, n, n)
    ns = Y.shape[0]
    Z = (cov @ Y @ cov).transpose(1, 0, 2).reshape(n, ns * n)
    PSP = ((Jh.reshape(-1, n) @ Z).reshape(-1, ny * ns, n) @ JhH).reshape(-1, ny, ns, ny)  # Ĵ Zⱼ Ĵᴴ
    S = gh.transpose(0, 2, 1)[..., :, None] * np.conj(gh).transpose(0, 2, 1)[..., None, :]  # ĝ ĝᴴ (F, sources, ny, ny): DFT of Rⱼ(d)
    XiS = (Xi @ gh).transpose(0, 2, 1)[..., :, None] * np.conj(gh).transpose(0, 2, 1)[..., None, :]  # Ξ̂ ĝ ĝᴴ
    # tr S_k PΣP − tr S_k PΣ − tr S_k ΣP; the last is the conjugate transpose of the middle (S, Ξ̂ Hermitian)
    absorbed = PSP.transpose(0, 2, 1, 3) - XiS - np.conj(XiS).transpose(0, 1, 3, 2)
    S, absorbed = S.transpose(1, 0, 2, 3), absorbed.transpose(1, 0, 2, 3)  # (sources, F, ny, ny)
    E = np.fft.irfft(absorbed, n=L, axis=1)[:, :K + 1]  # (sources, K + 1, ny, ny)
    E += (N - lag)[:, None, None] * np.fft.irfft(S, n=L, axis=1)[:, :K + 1]  # tr S_k Σ = (N − k) R(k)
    # The same process noise started at the record's first sample (from rest): Σ minus the part
    # built up before, O Pⱼ Oᵀ, of rank nx: its residual part is ρ Pⱼ ρᵀ, ρ = (I − P) O.
    JO = np.einsum("tyk,tyx->kx", J, O)
    rho = O - (J.reshape(N * ny, n) @ (cov @ JO)).reshape(N, ny, -1)
    rh_ = np.fft.rfft(rho, n=L, axis=0)
    pre = np.fft.irfft(rh_ @ Pj[:, None] @ np.conj(rh_).transpose(0, 2, 1), n=L, axis=1)[:, :K + 1]
    nx = Pj.shape[0]
    E = np.concatenate([E, E[:nx] - pre])
    Y = np.concatenate([Y, Y[:nx] - JO @ Pj @ JO.T])
    w = 1.0 / (N - lag)[:, None, None]
    return ((E * w).reshape(E.shape[0], -1).T, (m * w).ravel()), Y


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
        L = _fft_length(2 * N)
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
