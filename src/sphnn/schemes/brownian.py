"""Brownian increments for the driver loop.

Increments are drawn from ``fold_in(key, step)`` for each step (the driver draws
those of a few steps at once for a small system, never a ``(paths, steps, M)``
array), and correlated through a square root ``L`` of the correlation matrix
(``ΔW = √h L ξ``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray


def truncation_bound(h, k: float = 2.0):
    """``A_h = √(2k|ln h|) √h`` (Milstein, Repin & Tretyakov), docs/conventions.md."""
    return jnp.sqrt(2.0 * k * jnp.abs(jnp.log(h))) * jnp.sqrt(h)


def increments(
    key: PRNGKeyArray,
    step,
    shape: tuple[int, int],
    h,
    factor: Float[Array, "M M"] | None = None,
    truncate: float | None = None,
) -> Float[Array, "paths M"]:
    """Increments ``ΔW`` of shape ``(paths, M)`` over a step of length ``h``.

    ``factor`` is ``L`` with ``L Lᵀ = C``; ``truncate = k`` clips each standard
    increment to ``|ΔW| ≤ A_h`` (the truncated Gaussian of Definition
    8, needed by implicit schemes whose stage equations are only
    solvable for bounded increments)."""
    xi = jax.random.normal(jax.random.fold_in(key, step), shape, dtype=jnp.result_type(h))
    dW = jnp.sqrt(h) * xi
    if truncate is not None:
        bound = truncation_bound(h, truncate)
        dW = jnp.clip(dW, -bound, bound)
    if factor is not None:
        dW = dW @ factor.T
    return dW
