"""Exact law of linear SPHS with additive noise (Ornstein–Uhlenbeck processes).

For ``dX = A X dt + S dW`` (A = (J − R)Q for ``H = ½ xᵀQx``, constant J, R, Σ)
the law is Gaussian with

    m(t) = e^{At} m₀,     P' = A P + P Aᵀ + S C Sᵀ

stepped exactly by ``m ← Φ m``, ``P ← Φ P Φᵀ + Q_d`` with ``Φ = e^{Ah}`` and
``Q_d = ∫₀ʰ e^{As} S C Sᵀ e^{Aᵀs} ds`` (Van Loan's block exponential). Used by
the demo, the agents experiment and as a reference for Monte Carlo.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.linalg import expm
from jaxtyping import Array, Float

from .structure import as_dense


def linear_drift_matrix(system, t: float = 0.0) -> Float[Array, "n n"]:
    """``A = ∂b/∂x`` of a system whose Itô drift is linear in x (dense; small n)."""
    x = jnp.zeros(system.state_dim)
    return jax.jacfwd(lambda z: system.drift(t, z, jnp.zeros(system.input_dim)))(x)


def _noise_covariance(system) -> Float[Array, "n n"]:
    S = as_dense(system.diffusion(0.0, jnp.zeros(system.state_dim)))
    C = system.correlation
    return S @ S.T if C is None else S @ C @ S.T


def discretise(A, SS, h):
    """``(Φ, Q_d)`` of the exact one-step law (Van Loan)."""
    n = A.shape[0]
    block = jnp.block([[-A, SS], [jnp.zeros((n, n)), A.T]]) * h
    E = expm(block)
    Phi = E[n:, n:].T
    return Phi, Phi @ E[:n, n:]


def gaussian_moments(
    system, x0: Float[Array, " n"], ts: Float[Array, " T"], P0: Float[Array, "n n"] | None = None
) -> tuple[Float[Array, "T n"], Float[Array, "T n n"]]:
    """Exact mean ``(T, n)`` and covariance ``(T, n, n)`` at the (uniformly
    spaced) times ``ts`` of a linear, additively driven, unforced system."""
    A = linear_drift_matrix(system)
    SS = _noise_covariance(system)
    ts = jnp.asarray(ts)
    Phi, Qd = discretise(A, SS, ts[1] - ts[0])
    P0 = jnp.zeros_like(A) if P0 is None else P0

    def step(carry, _):
        m, P = carry
        return (Phi @ m, Phi @ P @ Phi.T + Qd), carry

    (m, P), (ms, Ps) = jax.lax.scan(step, (jnp.asarray(x0, A.dtype), P0), None, len(ts))
    return ms, Ps


def quadratic_expectation(Q, ms, Ps) -> Float[Array, " T"]:
    """``E[½ Xᵀ Q X] = ½ tr(Q (P + m mᵀ))``."""
    return 0.5 * (jnp.einsum("ij,tji->t", Q, Ps) + jnp.einsum("ti,ij,tj->t", ms, Q, ms))
