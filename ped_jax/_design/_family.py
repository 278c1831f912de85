"""Input families: the designed input as a function of its parameter vector ``w``.

A family is a frozen dataclass (its fields are the compiled program's static structure) with
``signal(w) -> (N, m)``: the raw input on the record's samples, before the limits scale it
(:func:`ped_jax._design._information.scaled_input`).

* :class:`Multisines`: one set of harmonics k/T per input (dealt out in turn, as SIDPAC's
  ``mkmsswp`` does, so the inputs are mutually orthogonal over T); each harmonic a
  ``c cos(2π k τ/T) + s sin(2π k τ/T)`` with free ``c, s`` (an amplitude and a phase), τ the
  time since ``t_start``; zero outside [t_start, t_start + T].
* :class:`Steps`: free levels held for ``n_per_step`` samples each, from ``t_start`` (the
  family of the 3211: its steps are whole multiples of the switching time).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class Multisines:
    """Orthogonal multisines on ``n_samples`` samples, the period T = ``n_period`` samples from sample ``k0``."""

    n_samples: int
    k0: int
    n_period: int
    harmonics: tuple[tuple[int, ...], ...]

    name = "multisine"

    @property
    def n_inputs(self) -> int:
        return len(self.harmonics)

    @property
    def width(self) -> int:
        """Harmonics per input in the parameter vector (the longest set; shorter ones are padded)."""
        return max(len(k) for k in self.harmonics)

    @property
    def n_params(self) -> int:
        return 2 * self.n_inputs * self.width

    def _table(self):
        k = np.zeros((self.n_inputs, self.width))
        mask = np.zeros((self.n_inputs, self.width))
        for j, h in enumerate(self.harmonics):
            k[j, :len(h)], mask[j, :len(h)] = h, 1.0
        return k, mask

    def signal(self, w):
        k, mask = self._table()
        c, s = jnp.reshape(w, (2, self.n_inputs, self.width)) * mask[None]
        tau = np.arange(self.n_samples) - self.k0
        inside = (tau >= 0) & (tau <= self.n_period)
        # (k tau) mod N keeps the argument exact (sample N repeats sample 0), as inputs._cosines does
        arg = 2.0 * np.pi * (np.mod(k[:, :, None] * np.maximum(tau, 0)[None, None, :], self.n_period)
                             / self.n_period)
        u = jnp.einsum("jk,jkn->nj", c, np.cos(arg)) + jnp.einsum("jk,jkn->nj", s, np.sin(arg))
        return u * inside[:, None]

    def amplitudes_phases(self, w) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
        """Per input, the amplitude and phase φ of each harmonic: c cos + s sin = a cos(2π k τ/T + φ)."""
        c, s = np.reshape(np.asarray(w), (2, self.n_inputs, self.width))
        amps, phases = [], []
        for j, h in enumerate(self.harmonics):
            n = len(h)
            amps.append(np.hypot(c[j, :n], s[j, :n]))
            phases.append(np.arctan2(-s[j, :n], c[j, :n]))
        return tuple(amps), tuple(phases)

    def starts(self, n: int, seed: int) -> np.ndarray:
        """``n`` start vectors: flat spectra, Schroeder's phases first, then random phases."""
        rng = np.random.default_rng(seed)
        out = np.zeros((n, 2, self.n_inputs, self.width))
        for j, h in enumerate(self.harmonics):
            M = len(h)
            schroeder = _schroeder(np.asarray(h))
            for i in range(n):
                phi = schroeder if i == 0 else rng.uniform(-np.pi, np.pi, M)
                a = np.ones(M) / math.sqrt(M) if i < 2 else rng.uniform(0.3, 1.0, M) / math.sqrt(M)
                out[i, 0, j, :M], out[i, 1, j, :M] = a * np.cos(phi), -a * np.sin(phi)
        return out.reshape(n, -1)


def _schroeder(k: np.ndarray) -> np.ndarray:
    """Schroeder's phases for a flat spectrum (his Eq. 5, as ``ped_jax.inputs`` starts its multisines)."""
    M = k.size
    steps = -2.0 * np.pi * np.diff(k) * np.arange(1, M) / M
    return np.concatenate([[0.0], np.cumsum(steps)])


@dataclasses.dataclass(frozen=True)
class Steps:
    """``n_steps`` free levels per input, ``n_per_step`` samples each, from sample ``k0``."""

    n_samples: int
    k0: int
    n_per_step: int
    n_steps: int
    n_inputs: int

    name = "steps"

    @property
    def n_params(self) -> int:
        return self.n_inputs * self.n_steps

    def _index(self) -> np.ndarray:
        """The level of each sample (n_steps where the input is zero)."""
        k = (np.arange(self.n_samples) - self.k0) // self.n_per_step
        return np.where((k >= 0) & (k < self.n_steps), k, self.n_steps)

    def signal(self, w):
        levels = jnp.reshape(w, (self.n_inputs, self.n_steps))
        padded = jnp.concatenate([levels, jnp.zeros((self.n_inputs, 1))], axis=1)
        return padded[:, self._index()].T

    def levels(self, w) -> np.ndarray:
        return np.reshape(np.asarray(w), (self.n_inputs, self.n_steps))

    def starts(self, n: int, seed: int) -> np.ndarray:
        """``n`` start vectors: random signs with random magnitudes (the first ones whole ±1)."""
        rng = np.random.default_rng(seed)
        signs = rng.choice([-1.0, 1.0], size=(n, self.n_inputs, self.n_steps))
        mags = np.where(np.arange(n)[:, None, None] < 2, 1.0, rng.uniform(0.3, 1.0, signs.shape))
        return (signs * mags).reshape(n, -1)
