"""Components without internal structure for interconnections: a point mass and
a linear spring (bond-graph I and C elements), each a one-state PHS."""

from __future__ import annotations

import jax.numpy as jnp

from ..structure import PHS


def mass(m: float = 1.0, c: float = 0.0, sigma: float = 0.0, convention: str = "ito") -> PHS:
    """A point mass, state ``p`` (momentum): ``H = p²/(2m)``, ``J = 0``,
    ``R = c`` (damping to ground), ``G = 1`` (a force in, the velocity
    ``y = p/m`` out), ``Σ = σ`` (additive noise on ``p``)::

        dp = (−c p/m + u) dt + σ dW
    """
    if m <= 0 or c < 0:
        raise ValueError(f"mass needs m > 0 and c ≥ 0, got m={m}, c={c}")
    return PHS(lambda x: x[0] ** 2 / (2 * m), jnp.zeros((1, 1)),
               R=jnp.full((1, 1), float(c)) if c else None, G=jnp.ones((1, 1)),
               noise=jnp.full((1, 1), float(sigma)) if sigma else None, convention=convention,
               name="mass", params=dict(m=m, c=c, sigma=sigma))


def spring(k: float = 1.0) -> PHS:
    """A linear spring, state ``q`` (elongation): ``H = k q²/2``, ``J = 0``,
    ``G = 1`` (the velocity difference of its ends in, the force ``y = k q``
    out)::

        dq = u dt
    """
    if k < 0:
        raise ValueError(f"spring needs k ≥ 0, got k={k}")
    return PHS(lambda x: 0.5 * k * x[0] ** 2, jnp.zeros((1, 1)), G=jnp.ones((1, 1)),
               name="spring", params=dict(k=k))
