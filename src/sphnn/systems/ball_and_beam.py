"""The ball-and-beam with stochastic disturbances: the control example of the paper's
outlook (arXiv:2509.06674, §6), in the parameters of Hauser, Sastry and Kokotović
(IEEE TAC 37(3), 1992)."""

from __future__ import annotations

import jax.numpy as jnp

from ..structure import PHS, canonical_J


def ball_and_beam(M: float = 0.05, R: float = 0.01, J: float = 0.02, J_b: float = 2e-6,
                  g: float = 9.81, beam_length: float = 1.0, damping: float = 0.0,
                  sigma: float = 0.0, sigma_r: float = 0.0, structure_noise: float = 0.0,
                  convention: str = "ito") -> PHS:
    """Ball (mass ``M``, radius ``R``, inertia ``J_b``) rolling without slipping on a
    beam (inertia ``J``) turned by a torque ``u``; ``x = (r, θ, p_r, p_θ)``::

        M(q) = diag(M + J_b/R²,  J + J_b + M r²),    p = M(q) q̇
        H = ½ pᵀ M(q)⁻¹ p + M g r sin θ
        J canonical,   R = diag(0, 0, 0, damping),   G = e_4 (torque on p_θ)
        Σ = [0; 0; σ_r e_1 + σ e_2]  (additive noise on the momenta, Itô)

    i.e. ``(M + J_b/R²) r̈ = M r θ̇² − M g sin θ`` and
    ``(J + J_b + M r²) θ̈ = −2 M r ṙ θ̇ − M g r cos θ + u`` (Hauser–Sastry–Kokotović,
    eqs. (1)–(2)), plus the noise. ``structure_noise`` ``ε_S`` adds the structure
    driver ``Z = t + ε_S W`` of paper eq. (9). The target is the upright
    rest state ``x = 0``; the ball stays on the beam while ``|r| ≤ beam_length/2``.
    """
    for name, value in (("M", M), ("R", R), ("J", J), ("g", g), ("beam_length", beam_length)):
        if not value > 0:
            raise ValueError(f"ball_and_beam: {name} must be > 0, got {value}")
    for name, value in (("J_b", J_b), ("damping", damping), ("sigma", sigma),
                        ("sigma_r", sigma_r), ("structure_noise", structure_noise)):
        if value < 0:
            raise ValueError(f"ball_and_beam: {name} must be ≥ 0, got {value}")
    m_r = M + J_b / R**2

    def H(x):
        r, th, p_r, p_th = x
        return 0.5 * p_r**2 / m_r + 0.5 * p_th**2 / (J + J_b + M * r**2) + M * g * r * jnp.sin(th)

    cols = [col for col, s in ((jnp.array([0.0, 0.0, 1.0, 0.0]), sigma_r),
                               (jnp.array([0.0, 0.0, 0.0, 1.0]), sigma)) if s]
    scales = [s for s in (sigma_r, sigma) if s]
    noise = jnp.stack([c * s for c, s in zip(cols, scales, strict=True)], axis=1) if cols else None
    return PHS(
        H, canonical_J(2), R=jnp.diag(jnp.array([0.0, 0.0, 0.0, float(damping)])),
        G=jnp.array([[0.0], [0.0], [0.0], [1.0]]), noise=noise, convention=convention,
        structure_noise=structure_noise, name="ball_and_beam",
        params=dict(M=M, R=R, J=J, J_b=J_b, g=g, beam_length=beam_length, damping=damping,
                    sigma=sigma, sigma_r=sigma_r, structure_noise=structure_noise,
                    convention=convention),
    )


def ball_and_beam_initial(beam_length: float = 1.0, **_):
    """The ball at rest a quarter of the beam from its centre, the beam level."""
    return jnp.array([0.25 * beam_length, 0.0, 0.0, 0.0])
