"""Fixed-step integration in `jax.lax.scan`, with divergence detection.

Inputs u and measured states y are linear between samples, so the mid-point of
an interval sees the mean of its two samples.  Once a step diverges (non-finite,
overflow, a state limit, or a runaway from the measurement) the state is frozen
there: no overflow, no NaN, and the first divergent sample and state are kept.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from ._types import Array, Bool, Float, Int

METHODS = ("rk4", "rk2", "euler")
OVERFLOW = 1e30  # |x| beyond this is overflow, whatever the limits


class Divergence(eqx.Module):
    """Where a simulation diverged: flag, first divergent sample, state (or -1)."""

    diverged: Bool[Array, ""]
    sample: Int[Array, ""]
    state: Int[Array, ""]


def _step(method: str, f: Callable, x, h, u0, u1, y0, y1):
    if method == "euler":
        return x + h * f(x, y0, u0)
    um, ym = 0.5 * (u0 + u1), 0.5 * (y0 + y1)
    if method == "rk2":
        k1 = f(x, y0, u0)
        return x + h * f(x + 0.5 * h * k1, ym, um)
    k1 = f(x, y0, u0)
    k2 = f(x + 0.5 * h * k1, ym, um)
    k3 = f(x + 0.5 * h * k2, ym, um)
    k4 = f(x + h * k3, y1, u1)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def integrate(
    f: Callable,
    x0: Float[Array, " nx"],
    U: Float[Array, "N nu"],
    Y: Float[Array, "N nx"],
    h: Float[Array, ""],
    limits: Float[Array, " nx"],
    runaway: Float[Array, " nx"],
    method: str = "rk4",
    freeze: bool = True,
) -> tuple[Float[Array, "N nx"], Divergence]:
    """Integrate ``x' = f(x, y, u)`` over the samples.

    ``limits`` bound |x|; ``runaway`` bounds |x - y| (inf where y is not measured).
    The first violation is reported.  The state freezes at a non-finite value or
    overflow always, and at any violation when ``freeze`` is set.
    """
    if method not in METHODS:
        raise ValueError(f"integrator: {method!r} is not one of {METHODS}")

    def body(carry, xs):
        x, div, frozen = carry
        k, u0, u1, y0, y1 = xs
        x_new = _step(method, f, x, h, u0, u1, y0, y1)
        finite = jnp.isfinite(x_new)
        hard = ~finite | (jnp.abs(x_new) > OVERFLOW)
        ratio = jnp.maximum(jnp.abs(x_new) / limits, jnp.abs(x_new - y1) / runaway)
        ratio = jnp.where(hard, jnp.inf, ratio)
        bad = jnp.any(ratio > 1.0)
        first = bad & ~div.diverged
        div = Divergence(
            diverged=div.diverged | bad,
            sample=jnp.where(first, k + 1, div.sample),
            state=jnp.where(first, jnp.argmax(ratio), div.state),
        )
        frozen = frozen | jnp.any(hard) | (bad & freeze)
        x_out = jnp.where(frozen, x, x_new)
        return (x_out, div, frozen), x_out

    div0 = Divergence(jnp.array(False), jnp.array(0), jnp.array(-1))
    xs = (jnp.arange(U.shape[0] - 1), U[:-1], U[1:], Y[:-1], Y[1:])
    (_, div, _), X = jax.lax.scan(body, (x0, div0, jnp.array(False)), xs)
    return jnp.concatenate([x0[None], X]), div
