"""Stochastic calculus of SPHS: Itô corrections, the generator, coisotropy.

Everything here works on any object with the :class:`sphnn.PHS` interface and
uses automatic differentiation for ``D B`` and ``∇²φ``; nothing is hand-coded
per system.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float


def correlation_factor(sys) -> Float[Array, "M M"] | None:
    """A square root ``L`` with ``L Lᵀ = C`` (``None`` for ``C = I``).

    Computed by a symmetric eigendecomposition so that singular (perfectly
    correlated) ``C`` is allowed."""
    C = sys.correlation
    if C is None:
        return None
    lam, V = jnp.linalg.eigh(C)
    return V * jnp.sqrt(jnp.clip(lam, 0.0))[None, :]


def _dense_columns(sys, t, x, u):
    from .structure import as_dense

    return as_dense(sys.diffusion(t, x, u))


def drift_correction(sys, t, x: Float[Array, " n"], u, mask) -> Float[Array, " n"]:
    """``½ Σ_{k ∈ mask} Σ_l C_kl (D B_k)(x) B_l(x)`` (the Itô–Stratonovich
    conversion theorem of arXiv:2509.06674, with its missing ½ restored).

    ``B`` stacks every Brownian column ``[ε_S V_S, ε_C G diag(u), Σ]``. ``u`` is
    either an input *value* (held fixed over the step: zero-order hold, ``D``
    acts on ``G`` only) or a state *feedback* ``u(t, x)``: then the control
    columns are ``ε_C G(x) diag(u(t, x))`` and ``D`` includes ``∂u/∂x`` — the
    Stratonovich SDE whose control column is ``G(x) u(x)``, the one every
    scheme converges to. ``None`` means the system's default input, read as
    a feedback. With ``mask`` the Stratonovich columns this is the Itô
    correction; with the Itô columns it is the (negated) Stratonovich
    correction.
    """
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return jnp.zeros_like(x)
    if u is None and sys.input_dim:
        u = sys.default_input
    if callable(u):
        Bfun = lambda z: _dense_columns(sys, t, z, u(t, z))
    else:
        Bfun = lambda z: _dense_columns(sys, t, z, u)
    B, lin = jax.linearize(Bfun, x)
    W = B if sys.correlation is None else B @ sys.correlation
    ks = np.flatnonzero(mask)
    terms = jax.vmap(lambda k, w: lin(w)[:, k])(jnp.asarray(ks), W[:, ks].T)
    return 0.5 * jnp.sum(terms, axis=0)


def ito_correction(sys) -> Callable:
    """The Itô drift correction ``c(x) = ½ Σ_{k,l} C_kl (D B_k) B_l`` of a system's
    Stratonovich columns, as a function ``c(x, u=None, t=0.0)``.

    For ``stochastic_rotation(c)`` (``Σ(x) = c J x``) this is ``−½ c² x``.
    """

    def c(x, u=None, t=0.0):
        if not sys.has_state_dependent_noise:
            return jnp.zeros_like(x)
        return drift_correction(sys, t, x, u, sys.stratonovich_mask)

    return c


def _trace_term(sys, phi, t, x, u) -> Float[Array, ""]:
    """``½ tr(B C Bᵀ ∇²φ)`` through Hessian-vector products on the columns of ``B L``."""
    M = sys.noise_dim
    if M == 0:
        return jnp.zeros((), dtype=jnp.result_type(x))
    L = correlation_factor(sys)
    basis = jnp.eye(M, dtype=jnp.result_type(x)) if L is None else L.T

    def quad(w):
        # Σ may be stored in another precision than x (a float32 file analysed in
        # float64): the tangent must have the dtype of the primal.
        v = jnp.asarray(sys.noise_increment(t, x, w, u), dtype=jnp.result_type(x))
        _, hv = jax.jvp(jax.grad(phi), (x,), (v,))
        return jnp.vdot(v, hv)

    return 0.5 * jnp.sum(jax.lax.map(quad, basis, batch_size=min(M, 256)))


def generator(sys, phi: Callable | None = None) -> Callable:
    """The Itô generator ``Lφ = ∇φᵀ b + ½ tr(Σ C Σᵀ ∇²φ)`` (paper eq.
    ``eq:ito_generator``), ``b`` the Itô drift, as a function ``(t, x, u=None) -> Lφ``.

    For ``φ = H`` this is ``−∇HᵀR∇H + yᵀu + ∇Hᵀc + ½ tr(ΣΣᵀ∇²H)``;
    ``phi`` defaults to the Hamiltonian.
    """
    phi = sys.hamiltonian if phi is None else phi

    def L(t, x, u=None):
        u = sys.default_input(t, x) if (u is None and sys.input_dim) else u
        b = sys.drift(t, x, u)
        return jnp.vdot(jax.grad(phi)(x), b) + _trace_term(sys, phi, t, x, u)

    return L


def energy_injection(sys, t, x, u=None) -> Float[Array, ""]:
    """Energy injected by the noise per unit time,
    ``∇Hᵀ(c + a) + ½ tr(B C Bᵀ ∇²H)`` with ``c`` the Itô correction and ``a``
    the extra drift (docs/conventions.md, energy ledger)."""
    u = sys.default_input(t, x) if (u is None and sys.input_dim) else u
    e = sys.grad_H(x)
    extra = sys.drift(t, x, u) - sys.declared_drift(t, x, u)
    if sys.extra_drift is not None:
        extra = extra + sys.extra_drift(x)
    return jnp.vdot(e, extra) + _trace_term(sys, sys.hamiltonian, t, x, u)


def coisotropy_residual(sys, x: Float[Array, " n"]) -> Float[Array, " m"]:
    """``∇H(x)ᵀ Σ(x)`` (paper eq. ``eq:coisotropy``): zero for noise tangent to
    the energy level sets."""
    return sys.noise_output(0.0, x)
