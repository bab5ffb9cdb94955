"""The (stochastic) Van der Pol oscillator: a limit cycle that is not passive."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from ..structure import PHS, canonical_J


class _NegativeDamping(eqx.Module):
    # μ(1 − q²)p on p: energy-injecting for |q| < 1, dissipating beyond.
    mu: float = eqx.field(static=True)

    def __call__(self, x):
        return jnp.stack([jnp.zeros_like(x[0]), self.mu * (1 - x[0] ** 2) * x[1]])


def van_der_pol(mu: float = 1.0, sigma: float = 0.0, convention: str = "ito") -> PHS:
    """Van der Pol oscillator ``q̈ − μ(1 − q²)q̇ + q = σ Ẇ`` in PHS-like form::

        H = (q² + p²)/2,   J = [[0, 1], [−1, 0]],   extra drift (0, μ(1 − q²)p),
        G = [0; 1],   Σ = [0; σ]

    i.e. ``dq = p dt``, ``dp = (−q + μ(1 − q²)p) dt + σ dW``. The
    state-dependent damping ``−μ(1 − q²)`` is negative inside ``|q| < 1``, so it
    is not a PSD ``R``: it is carried as an extra drift, and the system is not
    passive (it has a stable limit cycle of amplitude ≈ 2). The noise is
    additive, so the Itô and Stratonovich readings agree.
    """
    if mu < 0:
        raise ValueError(f"van_der_pol needs mu ≥ 0, got {mu}")
    noise = jnp.array([[0.0], [float(sigma)]]) if sigma else None
    return PHS(
        lambda x: 0.5 * (x[0] ** 2 + x[1] ** 2), canonical_J(1), G=jnp.array([[0.0], [1.0]]),
        noise=noise, convention=convention, extra_drift=_NegativeDamping(float(mu)),
        name="van_der_pol", params=dict(mu=mu, sigma=sigma, convention=convention),
    )
