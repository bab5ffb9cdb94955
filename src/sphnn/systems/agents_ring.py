"""Agents on a ring (paper §4.3, Ehrhardt–Kruse–Tordeux), with matrix-free operators."""

from __future__ import annotations

import jax.numpy as jnp

from ..operators import cyclic_shift
from ..structured import SeparablePHS


def ring_difference(v):
    """``(D v)_n = v_{n+1} − v_n`` (indices mod N)."""
    return cyclic_shift(v, 1) - v


def ring_difference_T(v):
    """``(Dᵀ v)_n = v_{n−1} − v_n``."""
    return cyclic_shift(v, -1) - v


def agents_ring(N: int = 10, alpha: float = 1.0, beta: float = 0.5, sigma: float = 0.1,
                length: float | None = None) -> SeparablePHS:
    """``N`` agents on a ring, state ``Z = (Q, p) ∈ R^{2N}`` (headways, velocities)::

        dQ_n = (p_{n+1} − p_n) dt
        dp_n = α²(Q_n − Q_{n−1}) dt + β(p_{n+1} − 2p_n + p_{n−1}) dt + σ dW_n

    i.e. ``H = Σ (αQ_n)²/2 + Σ p_n²/2``, ``J = [[0, D], [−Dᵀ, 0]]``,
    ``R = [[0, 0], [0, β DᵀD]]``, ``Σ = [0; σ I]``, ``G = [0; I]`` (a force on
    each agent). J, R, G and Σ are matrix-free ``lineax`` operators (shifted
    slices): no 2N×2N matrix exists, so N = 10⁴ runs. ``Σ Q_n`` is conserved on every
    path and the mean velocity is a Brownian motion with variance ``σ² t / N``.
    ``length`` (the ring length, ``Σ Q_n``) only sets the default initial state.
    (The paper's ``U'(Q_{n−q})`` is read as ``U'(Q_{n−1})``.)
    """
    if N < 2:
        raise ValueError(f"agents_ring needs N ≥ 2 agents, got {N}")
    if beta < 0:
        raise ValueError(f"agents_ring needs beta ≥ 0, got {beta}")
    a2 = alpha**2

    def damping(p):
        # β DᵀD p = β(2p_n − p_{n+1} − p_{n−1}) from p's shifts directly: the nested
        # Dᵀ(D p) pads a padded expression, which XLA:CPU fuses at ~2× the cost.
        return beta * (2 * p - cyclic_shift(p, 1) - cyclic_shift(p, -1))

    return SeparablePHS(
        lambda Q: 0.5 * a2 * jnp.sum(Q**2), lambda p: 0.5 * jnp.sum(p**2),
        ring_difference, ring_difference_T,
        N, N, R_p=damping if beta else None, G_p=lambda w: w, input_dim=N,
        noise_p=(lambda w: sigma * w) if sigma else None, noise_dim=N if sigma else 0,
        grad_V=lambda Q: a2 * Q, grad_T=lambda p: p, name="agents_ring",
        params=dict(N=N, alpha=alpha, beta=beta, sigma=sigma, length=length))


def agents_ring_initial(N: int = 10, length: float | None = None, **_) -> jnp.ndarray:
    """Equal headways ``Q_n = length/N`` (``length = N`` by default) and a velocity
    perturbation ``p_n = 0.1 sin(2πn/N)``."""
    length = float(N if length is None else length)
    n = jnp.arange(N)
    return jnp.concatenate([jnp.full((N,), length / N), 0.1 * jnp.sin(2 * jnp.pi * n / N)])
