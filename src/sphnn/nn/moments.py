"""The law of one sampling interval of a learned model by local linearisation,
batched: what the EKF transition likelihood of network models evaluates.

For ``dX = f_θ(t, X) dt + Σ_θ(X) dW`` started at a known ``x_k``, the
local-linearisation (Ozaki/Shoji; the prediction step of the extended Kalman
filter) moment equations over ``[t_k, t_k + Δt]`` are::

    ṁ = f_θ(t, m),      Ṗ = A P + P Aᵀ + Σ_θ(m) Σ_θ(m)ᵀ,      A = ∂f_θ/∂x,

from ``m = x_k``, ``P = 0``. [`transition_moments`][sphnn.nn.moments.transition_moments] integrates
them by ``substeps`` classical RK4 steps written out directly (no [`sphnn.solve`][sphnn.solve.solve]
call per sample), vectorised over the batch, with ``A`` the Jacobian of the
learned drift by forward-mode autodiff (``jax.jacfwd``, ``n`` JVPs through
``∇H_θ``). Two variants:

- ``jacobian="stages"``: ``A`` and ``Σ_θ`` at every RK4 stage of the mean, the
  joint ODE of [`predict`][sphnn.nn.likelihood.predict] (same numbers);
- ``jacobian="start"`` (default): ``A`` and ``Σ_θ`` frozen at ``x_k`` for the
  covariance, the mean still the RK4 flow of the nonlinear drift. One
  Jacobian per transition instead of ``4·substeps``: the training step's cost
  is a few drift evaluations, and ``P`` differs from the stage variant by
  ``O(Δt²)`` relative (``P = ΣΣᵀΔt + (AΣΣᵀ + ΣΣᵀAᵀ)Δt²/2 + O(Δt³)``: only
  the ``Δt³`` terms see how ``A`` moves over the interval).

Either way the mean is the flow of the drift to ``O(Δt⁵)`` per interval, not
the Euler step ``x + fΔt`` that the one-step increment losses
(arXiv:2509.06674, eqs. (42), (44)) match, which is
why the likelihood stays unbiased at coarse sampling. With a degenerate noise
(``Σ`` on the momenta only) ``P`` is still regular: ``P_qq ≈ σ²Δt³/3`` from
``q̇ = ∂H/∂p``, so the positions are read too.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..schemes.explicit import rk4_step

JACOBIANS = ("start", "stages")


def _fields(model, u):
    """``f(t, x)`` and ``Σ(t, x)`` of ``model`` (with the recorded input ``u`` held
    over the interval for a model with a port)."""
    if u is not None and getattr(model, "has_inputs", False):
        return (lambda t, x: model.drift(t, x, u)), (lambda t, x: model.diffusion(t, x, u))
    return model.drift, model.diffusion


def _one(model, t, x, h, u, substeps: int, jacobian: str, frozen: bool = False):
    f, sig = _fields(model, u)
    k = h / substeps

    def lyap(A, P, Q):
        dP = A @ P + P @ A.T + Q
        return 0.5 * (dP + dP.T)

    def noise_cov(s, m):
        S = sig(s, m)
        return S @ S.T

    n = x.shape[-1]
    m, P = x, jnp.zeros((n, n), x.dtype)
    if jacobian == "start":
        A = jax.jacfwd(lambda z: f(t, z))(x)
        if frozen:
            A = jax.lax.stop_gradient(A)
        Q = noise_cov(t, x)
        for j in range(substeps):
            s = t + j * k
            m = rk4_step(f, s, k, m)
            P = rk4_step(lambda _, Pj: lyap(A, Pj, Q), s, k, P)
        return m, P

    def field(s, m, P):
        dm, A = f(s, m), jax.jacfwd(lambda z: f(s, z))(m)
        return dm, lyap(A, P, noise_cov(s, m))

    for j in range(substeps):
        m, P = rk4_step(lambda s, y: field(s, *y), t + j * k, k, (m, P))
    return m, 0.5 * (P + P.T)


def transition_moments(model, t: Float[Array, " B"], x: Float[Array, "B n"],
                       h: Float[Array, " B"], u: Float[Array, "B m"] | None = None, *,
                       substeps: int = 2, jacobian: str = "start", frozen: bool = False
                       ) -> tuple[Float[Array, "B n"], Float[Array, "B n n"]]:
    """Mean ``m`` and covariance ``P`` of ``X_{t+h}`` given ``X_t = x`` for each
    row of the batch (module docstring), by ``substeps`` RK4 steps. ``u``: the
    recorded inputs of a model with a port (held over the interval).
    ``frozen=True`` (with ``jacobian="start"``) keeps ``A`` out of the
    gradient: the expected score of the Gaussian likelihood still vanishes at
    the true parameters (``E[∂L/∂P] = 0`` there), so the estimate stays
    consistent, and a training step costs about half. Pure and differentiable
    in the model's parameters."""
    if isinstance(substeps, bool) or not float(substeps).is_integer() or int(substeps) < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    if jacobian not in JACOBIANS:
        raise ValueError(f"jacobian must be one of {list(JACOBIANS)}, got {jacobian!r}")
    if frozen and jacobian != "start":
        raise ValueError("frozen=True needs jacobian='start' (one Jacobian per transition)")
    if not getattr(model, "is_stochastic", False):
        raise ValueError(f"transition_moments needs a model with a diffusion Σ_θ (e.g. "
                         f"StochasticPHNN), got {type(model).__name__}")
    K = int(substeps)
    if u is None:
        return jax.vmap(lambda ti, xi, hi: _one(model, ti, xi, hi, None, K, jacobian,
                                                frozen))(t, x, h)
    return jax.vmap(lambda ti, xi, hi, ui: _one(model, ti, xi, hi, ui, K, jacobian,
                                                frozen))(t, x, h, u)


__all__ = ["JACOBIANS", "transition_moments"]
