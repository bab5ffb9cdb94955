"""A rotation with multiplicative, energy-tangent noise: the counterexample to the
paper's mean-square-passivity claim (docs/conventions.md)."""

from __future__ import annotations

import jax.numpy as jnp

from ..structure import PHS, canonical_J


def stochastic_rotation(c: float = 0.8, convention: str = "stratonovich") -> PHS:
    """``dX = J X dt + c J X ∘ dW``, ``H = |X|²/2``, ``X ∈ R²``, ``G = [0; 1]``.

    The noise ``Σ(x) = c J x`` is coisotropic (``∇Hᵀ Σ = c xᵀJx = 0``). Read in
    the Stratonovich sense (default) H is conserved on every path; its Itô
    correction is ``½ (DΣ) Σ = −½ c² x``, so ``E[X_t] = e^{−c²t/2} e^{Jt} X_0``.
    Read in the Itô sense (``convention="ito"``) the same Σ injects energy at the
    rate ``½ tr(ΣΣᵀ∇²H) = c²|x|²/2``.
    """
    J = canonical_J(1)
    return PHS(
        lambda x: 0.5 * jnp.sum(x**2), J, G=jnp.array([[0.0], [1.0]]),
        noise=lambda x: c * (J @ x)[:, None], convention=convention, state_dim=2,
        name="stochastic_rotation", params=dict(c=c, convention=convention),
    )
