"""Strang-splitting pseudo-likelihood (Pilipovic, Samson and Ditlevsen, *Parameter
estimation in nonlinear multivariate stochastic differential equations based on
splitting schemes*, Annals of Statistics 52, 2024).

The model's Itô drift is split into a linear part and the rest,
``f(t, x) = A x + b + N(t, x)``, with ``A = ∂f/∂x`` and ``b = f − A x`` taken at
a reference state ``x_ref`` (and time ``t_ref``) (the origin by default, the equilibrium of the
oscillators studied here). The linear SDE ``dY = (AY + b) dt + Σ dW`` has the
exact Gaussian transition ``N(μ_h(y), Ω_h)``::

    μ_h(y) = e^{Ah} y + ∫₀ʰ e^{As} b ds,     Ω_h = ∫₀ʰ e^{As} ΣΣᵀ e^{Aᵀs} ds

(both by one matrix exponential each, Van Loan's method), and the nonlinear
ODE ``ẏ = N(t, y)`` has the flow ``φ_s``. The Strang step is
``X_{k+1} = φ_{h/2}(μ_h(φ_{h/2}(X_k)) + ξ)``, ``ξ ~ N(0, Ω_h)``, whose
density gives the pseudo-likelihood::

    −log p(x_{k+1} | x_k) = −log N(φ_{−h/2}(x_{k+1}); μ_h(φ_{h/2}(x_k)), Ω_h)
                            − log |det Dφ_{−h/2}(x_{k+1})|

The flows are integrated by [`sphnn.solve`][sphnn.solve.solve] (RK4) on a noise-free PHS
whose extra drift carries ``±N`` and the Liouville term ``±tr ∂N/∂x`` (so the
log-determinant comes with the flow). For a linear model (``N ≡ 0``) it is the
exact likelihood at any ``Δt``; otherwise the estimator is consistent with an
error ``O(h²)`` from the splitting, smaller than the Euler–Maruyama likelihood's
``O(h)``. ``Σ`` is taken at ``φ_{h/2}(x_k)`` (the splitting assumes an additive
noise; a state-dependent one is frozen over the step).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..solve import solve
from ..structure import PHS
from .likelihood import gaussian_nll
from .losses import Loss


class NonlinearField(eqx.Module):
    """``ż = sign·(1, N(τ, y), tr ∂N/∂y)`` on ``z = (τ, y, ℓ)`` with
    ``N = f − A y − b`` (a module: the model's parameters stay leaves)."""

    model: eqx.Module
    A: Array
    b: Array
    sign: float = eqx.field(static=True)

    def __call__(self, z):
        n = self.A.shape[0]
        t, y = z[0], z[1: 1 + n]
        N = lambda v: self.model.drift(t, v) - self.A @ v - self.b
        dy, D = N(y), jax.jacfwd(N)(y)
        return self.sign * jnp.concatenate([jnp.ones((1,), z.dtype), dy,
                                            jnp.reshape(jnp.trace(D), (1,))])


def _zero(z):
    return jnp.zeros((), z.dtype)


def nonlinear_flow(model, A, b, t, y, s, sign: float, substeps: int):
    """``(φ_{sign·s}(y), log|det Dφ_{sign·s}(y)|)`` from time ``t`` (RK4 through
    [`sphnn.solve`][sphnn.solve.solve])."""
    n = y.shape[0]
    N = n + 2
    system = PHS(_zero, jnp.zeros((N, N)), extra_drift=NonlinearField(model, A, b, sign),
              name="nonlinear part", validate=False)
    z0 = jnp.concatenate([jnp.reshape(jnp.asarray(t, y.dtype), (1,)), y, jnp.zeros((1,), y.dtype)])
    z = solve(system, z0, None, s / substeps, steps=substeps, scheme="rk4",
              keep_increments=False, adjoint="direct").x[0, -1]
    return z[1: 1 + n], z[-1]


def expm(M: Float[Array, "k k"], *, squarings: int = 8, order: int = 12) -> Float[Array, "k k"]:
    """``e^M`` by scaling and squaring of a Taylor polynomial, with fixed
    ``squarings`` and ``order`` (no data-dependent control flow: cheap under
    ``vmap`` and reverse mode, unlike a Padé selection). Relative error below
    ``10⁻¹⁰`` for ``‖M‖ ≤ 2^squarings``: the sampling intervals and linear
    parts met here have ``‖A h‖ ≲ 10``."""
    X = M / 2.0**squarings
    eye = jnp.eye(M.shape[0], dtype=M.dtype)

    def taylor(k, carry):
        E, term = carry
        term = term @ X / k
        return E + term, term

    # loops, not unrolled Python: a quarter less compile time in a vmapped loss
    E, _ = jax.lax.fori_loop(1, order + 1, taylor, (eye, eye))
    return jax.lax.fori_loop(0, squarings, lambda _, E: E @ E, E)


def linear_transition(A: Float[Array, "n n"], b: Float[Array, " n"], Q: Float[Array, "n n"], h):
    """``(e^{Ah}, ∫₀ʰe^{As}b ds, Ω_h)`` of ``dY = (AY + b)dt + Σ dW``, ``Q = ΣΣᵀ``
    (Van Loan: ``Ω_h = F₂₂ᵀ F₁₂`` with ``F = exp([[−A, Q], [0, Aᵀ]] h)``)."""
    n = A.shape[0]
    Mb = jnp.zeros((n + 1, n + 1), A.dtype).at[:n, :n].set(A).at[:n, n].set(b)
    E = expm(Mb * h)
    V = jnp.block([[-A, Q], [jnp.zeros_like(A), A.T]])
    F = expm(V * h)
    Om = F[n:, n:].T @ F[:n, n:]
    return E[:n, :n], E[:n, n], 0.5 * (Om + Om.T)


def splitting_likelihood(x_ref: Float[Array, " n"] | None = None, *, t_ref: float = 0.0,
                         substeps: int = 1, jitter: float = 1e-8) -> Loss:
    """The Strang-splitting pseudo-likelihood (module docstring), averaged over
    the batch. ``x_ref``, ``t_ref``: where the linear part ``A = ∂f/∂x``,
    ``b = f − A x_ref`` is taken (the origin and ``t = 0`` by default; the
    time-dependent rest of a forced model goes into ``N``);
    ``substeps``: RK4 steps for each half-step flow of the nonlinear part;
    ``jitter·Δt·I`` is added to ``Ω_h``."""
    if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    K = int(substeps)

    def one(model, A, b, t, x, x_next, h):
        n = x.shape[0]
        y, _ = nonlinear_flow(model, A, b, t, x, h / 2, +1.0, K)
        S = model.diffusion(t + h / 2, y)
        eA, c, Om = linear_transition(A, b, S @ S.T, h)
        w, logdet = nonlinear_flow(model, A, b, t + h, x_next, h / 2, -1.0, K)
        r = w - (eA @ y + c)
        return gaussian_nll(r, Om + jitter * h * jnp.eye(n)) - logdet

    def fn(model, batch):
        if not getattr(model, "is_stochastic", False):
            raise ValueError(f"splitting_likelihood needs a model with a diffusion Σ_θ, got "
                             f"{type(model).__name__}")
        n = batch.x.shape[-1]
        xr = jnp.zeros((n,), batch.x.dtype) if x_ref is None else jnp.asarray(x_ref,
                                                                                batch.x.dtype)
        f = lambda v: model.drift(t_ref, v)
        A = jax.jacfwd(f)(xr)
        b = f(xr) - A @ xr
        return jnp.mean(jax.vmap(lambda t, x, xn, h: one(model, A, b, t, x, xn, h))(
            batch.t, batch.x, batch.x_next, batch.dt))

    return Loss(fn, name=f"splitting(substeps={K})")


__all__ = ["NonlinearField", "expm", "linear_transition", "nonlinear_flow", "splitting_likelihood"]
