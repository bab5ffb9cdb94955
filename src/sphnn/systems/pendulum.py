"""The (damped, forced, stochastic) pendulum: the first nonlinear system a newcomer models."""

from __future__ import annotations

import jax.numpy as jnp

from ..structure import PHS, canonical_J
from .forcing import forcing_control, forcing_text


def pendulum(m: float = 1.0, length: float = 1.0, g: float = 1.0, c: float = 0.0,
             sigma: float = 0.0, forcing=None, convention: str = "ito") -> PHS:
    """Pendulum ``x = (q, p)`` (angle, angular momentum) as a PHS::

        H = p²/(2 m l²) + m g l (1 − cos q),   J = [[0, 1], [−1, 0]],
        R = diag(0, c),   G = [0; 1] (a torque on p),   Σ = [0; σ]

    i.e. ``dq = p/(m l²) dt``, ``dp = (−m g l sin q − c p/(m l²) + u) dt + σ dW``.
    ``g = 1`` by default (small oscillations of period ``2π √(l/g)``); pass
    ``g=9.81`` for SI units. ``forcing`` (text such as ``"0.1*sin(t)"`` or a
    function of t) is the default input u. Its generator is
    ``LH = −c p²/(m l²)² + p u/(m l²) + σ²/(2 m l²)``.
    """
    if m <= 0 or length <= 0 or g < 0 or c < 0:
        raise ValueError(f"pendulum needs m > 0, length > 0, g ≥ 0, c ≥ 0; got m={m}, "
                         f"length={length}, g={g}, c={c}")
    inertia = m * length**2
    H = lambda x: x[1] ** 2 / (2 * inertia) + m * g * length * (1 - jnp.cos(x[0]))
    noise = jnp.array([[0.0], [float(sigma)]]) if sigma else None
    return PHS(
        H, canonical_J(1), R=jnp.diag(jnp.array([0.0, float(c)])), G=jnp.array([[0.0], [1.0]]),
        noise=noise, convention=convention, control=forcing_control(forcing), name="pendulum",
        params=dict(m=m, length=length, g=g, c=c, sigma=sigma, forcing=forcing_text(forcing),
                    convention=convention),
    )
