"""The (damped, forced, stochastic) mass-spring: the paper's first experiment (§5)."""

from __future__ import annotations

import jax.numpy as jnp

from ..structure import PHS, canonical_J
from .forcing import forcing_control, forcing_text


def mass_spring(m: float = 1.0, k: float = 1.0, c: float = 0.0, sigma: float = 0.0,
                forcing=None, convention: str = "ito") -> PHS:
    """Mass-spring ``x = (q, p)``::

        H = p²/(2m) + k q²/2,   J = [[0, 1], [−1, 0]],   R = diag(0, c),
        G = [0; 1] (force on p),   Σ = [0; σ] (additive noise on p)

    i.e. ``dq = p/m dt``, ``dp = (−k q − c p/m + u) dt + σ dW``. ``forcing``
    (text such as ``"sin(3*t)"`` or a function of t) is the default input u.
    Its generator is ``LH = −c p²/m² + p u/m + σ²/(2m)``.
    """
    if m <= 0 or k < 0 or c < 0:
        raise ValueError(f"mass_spring needs m > 0, k ≥ 0, c ≥ 0; got m={m}, k={k}, c={c}")
    H = lambda x: x[1] ** 2 / (2 * m) + k * x[0] ** 2 / 2
    noise = jnp.array([[0.0], [float(sigma)]]) if sigma else None
    return PHS(
        H, canonical_J(1), R=jnp.diag(jnp.array([0.0, float(c)])), G=jnp.array([[0.0], [1.0]]),
        noise=noise, convention=convention, control=forcing_control(forcing),
        name="mass_spring",
        params=dict(m=m, k=k, c=c, sigma=sigma, forcing=forcing_text(forcing),
                    convention=convention),
    )
