"""The planar pendulum in Cartesian coordinates: a rigid link as a constraint
with a Lagrange multiplier (arXiv 2509.06674, §1.1: an implicit
port-Hamiltonian system; the multiplier is the rod tension).

State ``x = (q₁, q₂, p₁, p₂)`` (bob position and momentum), ``q₂`` upwards::

    H = |p|²/2m + m g q₂,       c(q) = (|q|² − ℓ²)/2 = 0  (the rod)
    q̇ = p/m
    ṗ = −m g e₂ − (c_d/m) p + q λ + u + σ ∘ξ
    0 = ∇c(q)ᵀ q̇ = qᵀp/m

i.e. the multiplier form ``ẋ = (J − R)∇H + G u + Σ ξ + B λ``, ``0 = Bᵀ∇H`` with
``J`` canonical, ``B(x) = (0, 0, q₁, q₂)ᵀ``, ``R = diag(0, 0, c_d, c_d)``,
``G = Σ/σ = [0; I]`` (a force on the bob). ``H`` is quadratic and ``c`` is a
quadratic invariant of the index-2 form, so the constrained midpoint and Gauss
schemes keep ``|q| = ℓ`` to round-off and the energy balance exact.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from ..constrained import ConstrainedPHS
from ..structure import canonical_J

__all__ = ["cartesian_pendulum", "cartesian_pendulum_initial"]


class _PendulumEnergy(eqx.Module):
    m: float = eqx.field(static=True)
    g: float = eqx.field(static=True)

    def __call__(self, x):
        return 0.5 * jnp.sum(x[2:] ** 2) / self.m + self.m * self.g * x[1]


def _rod(x):
    return jnp.concatenate([jnp.zeros(2, x.dtype), x[:2]])[:, None]


def cartesian_pendulum(m: float = 1.0, length: float = 1.0, gravity: float = 9.81,
                       damping: float = 0.0, sigma: float = 0.0) -> ConstrainedPHS:
    """Planar pendulum in Cartesian coordinates with the length constraint
    ``|q| = length`` enforced by a multiplier (module docstring). ``damping``
    ``c_d`` is a friction force ``−(c_d/m) p``; ``sigma`` an additive random
    force on the bob. Initial states:
    [`cartesian_pendulum_initial`][sphnn.systems.cartesian_pendulum.cartesian_pendulum_initial]."""
    if m <= 0 or length <= 0 or damping < 0 or sigma < 0:
        raise ValueError(f"cartesian_pendulum needs m > 0, length > 0, damping ≥ 0, sigma ≥ 0; "
                         f"got m={m}, length={length}, damping={damping}, sigma={sigma}")
    force = jnp.concatenate([jnp.zeros((2, 2)), jnp.eye(2)])
    R = jnp.diag(jnp.array([0.0, 0.0, damping, damping])) if damping else None
    return ConstrainedPHS.with_multipliers(
        _PendulumEnergy(float(m), float(gravity)), canonical_J(2), _rod, R=R, G=force,
        noise=sigma * force if sigma else None, state_dim=4, convention="stratonovich",
        name="cartesian_pendulum",
        params=dict(m=m, length=length, gravity=gravity, damping=damping, sigma=sigma),
        labels=("q1", "q2", "p1", "p2", "tension"))


def cartesian_pendulum_initial(m: float = 1.0, length: float = 1.0, angle: float = 1.0,
                               angular_velocity: float = 0.0, **_):
    """A consistent state: the bob at ``angle`` from the downward vertical,
    moving with ``angular_velocity`` (``|q| = ℓ``, ``qᵀp = 0``)."""
    s, c = jnp.sin(angle), jnp.cos(angle)
    q = length * jnp.array([s, -c])
    p = m * length * angular_velocity * jnp.array([c, s])
    return jnp.concatenate([q, p])
