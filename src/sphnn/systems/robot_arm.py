"""A planar serial robot arm of uniform rods (paper §5, the 3-DOF arm)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..structure import PHS, canonical_J


def _per_link(value, dof: int, name: str) -> jnp.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (dof,)) if np.ndim(value) == 0 \
        else np.asarray(value, dtype=float)
    if arr.shape != (dof,):
        raise ValueError(f"robot_arm: {name} must be a number or {dof} numbers, got {value!r}")
    return jnp.asarray(arr)


def arm_geometry(dof: int = 3, masses=1.0, lengths=1.0):
    """Centre-of-mass positions ``c_i(q)`` and the mass matrix ``M(q)`` of a planar
    serial arm with relative joint angles ``q`` and uniform rods
    (``l_c = l/2``, ``I = m l²/12``)::

        θ_i = Σ_{j≤i} q_j,   c_i = Σ_{j<i} l_j (cos θ_j, sin θ_j) + l_i/2 (cos θ_i, sin θ_i)
        M(q) = Σ_i m_i (∂c_i/∂q)ᵀ (∂c_i/∂q) + I_i a_i a_iᵀ,   a_i = (1,…,1, 0,…,0)

    With unit rods ``M(0) = [[9, 14/3, 4/3], [14/3, 8/3, 5/6], [4/3, 5/6, 1/3]]``.
    """
    m = _per_link(masses, dof, "masses")
    l = _per_link(lengths, dof, "lengths")
    inertia = m * l**2 / 12
    lower = jnp.tril(jnp.ones((dof, dof)))  # a_i as rows

    def centres(q):
        theta = lower @ q
        tips = jnp.stack([l * jnp.cos(theta), l * jnp.sin(theta)], axis=1)
        base = jnp.cumsum(tips, axis=0) - tips  # joint positions
        return base + 0.5 * tips

    def mass_matrix(q):
        Jc = jax.jacfwd(centres)(q)  # (dof, 2, dof)
        trans = jnp.einsum("i,iak,ial->kl", m, Jc, Jc)
        rot = jnp.einsum("i,ik,il->kl", inertia, lower, lower)
        return trans + rot

    return centres, mass_matrix, m


def robot_arm(dof: int = 3, masses=1.0, lengths=1.0, damping=0.0, gravity: float = 0.0,
              joint_stiffness=None, sigma: float = 0.0, convention: str = "ito") -> PHS:
    """Planar ``dof``-link arm, ``x = (q, p)`` with joint angles q and momenta
    ``p = M(q) q̇``::

        H = ½ pᵀ M(q)⁻¹ p + V(q),   V = g Σ m_i c_{i,y}(q) + ½ Σ k_i q_i²
        J canonical,   R = [[0, 0], [0, D]],   G = [0; I] (joint torques),   Σ = [0; σ I]

    ``M(q)`` is given by [`arm_geometry`][sphnn.systems.robot_arm.arm_geometry].
    """
    if dof < 1:
        raise ValueError(f"robot_arm: dof must be ≥ 1, got {dof}")
    if joint_stiffness is None:  # (4, 2, 1) for the 3-DOF arm, padded with 1
        joint_stiffness = ([4.0, 2.0, 1.0] + [1.0] * dof)[:dof]
    stiff = _per_link(joint_stiffness, dof, "joint_stiffness")
    D = _per_link(damping, dof, "damping")
    if bool(jnp.any(D < 0)):
        raise ValueError(f"robot_arm: damping must be ≥ 0, got {damping!r}")
    centres, mass_matrix, m = arm_geometry(dof, masses, lengths)

    def H(x):
        q, p = x[:dof], x[dof:]
        kinetic = 0.5 * p @ jnp.linalg.solve(mass_matrix(q), p)
        potential = gravity * jnp.sum(m * centres(q)[:, 1]) + 0.5 * jnp.sum(stiff * q**2)
        return kinetic + potential

    zero = jnp.zeros((dof, dof))
    R = jnp.block([[zero, zero], [zero, jnp.diag(D)]])
    G = jnp.concatenate([zero, jnp.eye(dof)], axis=0)
    noise = sigma * G if sigma else None
    return PHS(
        H, canonical_J(dof), R=R, G=G, noise=noise, convention=convention, name="robot_arm",
        params=dict(dof=dof, masses=_json(masses), lengths=_json(lengths),
                    damping=_json(damping), gravity=gravity,
                    joint_stiffness=_json(joint_stiffness), sigma=sigma, convention=convention),
    )


def _json(value):
    return value if np.ndim(value) == 0 else [float(v) for v in np.asarray(value)]
