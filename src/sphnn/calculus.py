"""Stochastic calculus of SPHS: Itô corrections, the generator, coisotropy.

Everything here works on any object with the [`sphnn.PHS`][sphnn.PHS] interface and
uses automatic differentiation for ``D B`` and ``∇²φ``; nothing is hand-coded
per system.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .operators import as_dense


def correlation_factor(system) -> Float[Array, "M M"] | None:
    """A square root ``L`` with ``L Lᵀ = C`` (``None`` for ``C = I``).

    Computed by a symmetric eigendecomposition so that singular (perfectly
    correlated) ``C`` is allowed."""
    C = system.correlation
    if C is None:
        return None
    lam, V = jnp.linalg.eigh(C)
    return V * jnp.sqrt(jnp.clip(lam, 0.0))[None, :]


def _dense_columns(system, t, x, u):
    return as_dense(system.diffusion(t, x, u))


def drift_correction(system, t, x: Float[Array, " n"], u, mask) -> Float[Array, " n"]:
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
    if u is None and system.input_dim:
        u = system.default_input
    if callable(u):
        Bfun = lambda z: _dense_columns(system, t, z, u(t, z))
    else:
        Bfun = lambda z: _dense_columns(system, t, z, u)
    B, lin = jax.linearize(Bfun, x)
    W = B if system.correlation is None else B @ system.correlation
    ks = np.flatnonzero(mask)
    terms = jax.vmap(lambda k, w: lin(w)[:, k])(jnp.asarray(ks), W[:, ks].T)
    return 0.5 * jnp.sum(terms, axis=0)


def ito_correction(system) -> Callable:
    """The Itô drift correction ``c(x) = ½ Σ_{k,l} C_kl (D B_k) B_l`` of a system's
    Stratonovich columns, as a function ``c(x, u=None, t=0.0)``.

    For ``stochastic_rotation(c)`` (``Σ(x) = c J x``) this is ``−½ c² x``.
    """

    def c(x, u=None, t=0.0):
        if not system.has_state_dependent_noise:
            return jnp.zeros_like(x)
        return drift_correction(system, t, x, u, system.stratonovich_mask)

    return c


def _trace_term(system, phi, t, x, u) -> Float[Array, ""]:
    """``½ tr(B C Bᵀ ∇²φ)`` through Hessian-vector products on the columns of ``B L``."""
    M = system.noise_dim
    if M == 0:
        return jnp.zeros((), dtype=jnp.result_type(x))
    L = correlation_factor(system)
    basis = jnp.eye(M, dtype=jnp.result_type(x)) if L is None else L.T

    def quad(w):
        # Σ may be stored in another precision than x (a float32 file analysed in
        # float64): the tangent must have the dtype of the primal.
        v = jnp.asarray(system.noise_increment(t, x, w, u), dtype=jnp.result_type(x))
        _, hv = jax.jvp(jax.grad(phi), (x,), (v,))
        return jnp.vdot(v, hv)

    return 0.5 * jnp.sum(jax.lax.map(quad, basis, batch_size=min(M, 256)))


def generator(system, phi: Callable | None = None) -> Callable:
    """The Itô generator ``Lφ = ∇φᵀ b + ½ tr(Σ C Σᵀ ∇²φ)`` (paper eq.
    (50)), ``b`` the Itô drift, as a function ``(t, x, u=None) -> Lφ``.

    For ``φ = H`` this is ``−∇HᵀR∇H + yᵀu + ∇Hᵀc + ½ tr(ΣΣᵀ∇²H)``;
    ``phi`` defaults to the Hamiltonian.
    """
    phi = system.hamiltonian if phi is None else phi

    def L(t, x, u=None):
        u = system.default_input(t, x) if (u is None and system.input_dim) else u
        b = system.drift(t, x, u)
        return jnp.vdot(jax.grad(phi)(x), b) + _trace_term(system, phi, t, x, u)

    return L


def energy_injection(system, t, x, u=None) -> Float[Array, ""]:
    """Energy injected by the noise per unit time,
    ``∇Hᵀ(c + a) + ½ tr(B C Bᵀ ∇²H)`` with ``c`` the Itô correction and ``a``
    the extra drift (docs/conventions.md, energy ledger)."""
    u = system.default_input(t, x) if (u is None and system.input_dim) else u
    e = system.grad_H(x)
    extra = system.drift(t, x, u) - system.declared_drift(t, x, u)
    if system.extra_drift is not None:
        extra = extra + system.extra_drift(x)
    return jnp.vdot(e, extra) + _trace_term(system, system.hamiltonian, t, x, u)


def coisotropy_residual(system, x: Float[Array, " n"]) -> Float[Array, " m"]:
    """``∇H(x)ᵀ Σ(x)`` (paper eq. (47)): zero for noise tangent to
    the energy level sets."""
    return system.noise_output(0.0, x)
