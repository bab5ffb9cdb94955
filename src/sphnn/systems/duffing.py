"""The (forced, damped, stochastic) Duffing oscillator (paper §5, Desai et al.)."""

from __future__ import annotations

import jax.numpy as jnp

from ..structure import PHS, canonical_J
from .forcing import forcing_control, forcing_text


def duffing(alpha: float = -1.0, beta: float = 1.0, delta: float = 0.3, gamma: float = 0.2,
            omega: float = 1.2, sigma: float = 0.0, forcing=None, chaotic: bool = False,
            convention: str = "ito") -> PHS:
    """Duffing oscillator ``q̈ = −δ q̇ − α q − β q³ + γ sin(ω t)`` as a PHS::

        H = p²/2 + α q²/2 + β q⁴/4,   R = diag(0, δ),   G = [0; 1],   Σ = [0; σ]

    with the default input ``u = γ sin(ω t)`` (``forcing`` replaces it).
    ``chaotic=True`` is the chaotic variant α = −1, β = 1, δ = 0.1, γ = 0.39,
    ω = 1.4 with forcing ``γ cos(ω t)``.
    """
    if chaotic:  # ω = 1.4 recorded in the parameters, so that meta describes the forcing used
        alpha, beta, delta, gamma, omega = -1.0, 1.0, 0.1, 0.39, 1.4
        forcing = forcing or f"{gamma}*cos({omega}*t)"
    if delta < 0:
        raise ValueError(f"duffing needs delta ≥ 0 (damping), got {delta}")
    H = lambda x: x[1] ** 2 / 2 + alpha * x[0] ** 2 / 2 + beta * x[0] ** 4 / 4
    if forcing is None and gamma:
        forcing = f"{gamma}*sin({omega}*t)"
    noise = jnp.array([[0.0], [float(sigma)]]) if sigma else None
    return PHS(
        H, canonical_J(1), R=jnp.diag(jnp.array([0.0, float(delta)])),
        G=jnp.array([[0.0], [1.0]]), noise=noise, convention=convention,
        control=forcing_control(forcing), name="duffing",
        params=dict(alpha=alpha, beta=beta, delta=delta, gamma=gamma, omega=omega, sigma=sigma,
                    forcing=forcing_text(forcing), chaotic=chaotic, convention=convention),
    )
