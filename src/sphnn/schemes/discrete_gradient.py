"""The Gonzalez (midpoint) discrete gradient scheme: an exact discrete energy
balance for any Hamiltonian.

Gonzalez's discrete gradient of ``H`` between ``x`` and ``x'``, with
``m = (x + x')/2`` and ``Δ = x' − x``::

    ∇̄H(x, x') = ∇H(m) + (H(x') − H(x) − ∇H(m)ᵀΔ) / |Δ|² · Δ

satisfies ``∇̄Hᵀ Δ = H(x') − H(x)`` identically. The step replaces ``∇H`` by
``∇̄H`` wherever it enters the port-Hamiltonian structure, including the
structure driver ``Z = t + ε_S W^S``, and evaluates every other field at the
midpoint (Stratonovich-consistent)::

    Δ = (J(m) − R(m)) ∇̄H (h + ε_S ΔW^S) + G(m)(u h + ε_C u ⊙ ΔW^C)
        + h a(m) + Σ(m) ΔW^N,                       u = u(t + h/2, m)

``a`` is the drift outside the port-Hamiltonian form (extra drift, or the
Itô-to-Stratonovich shift of an Itô-read Σ). Hence the exact discrete balance,
reported per step (``ȳ = G(m)ᵀ∇̄H``)::

    H(x') − H(x) = −h ∇̄HᵀR∇̄H  + h ȳᵀu      + h ∇̄Hᵀa    + [−ε_S ∇̄HᵀR∇̄H ΔW^S + ∇̄HᵀΣΔW^N]
                    dissipated    supplied    injected     noise
                 + ε_C ȳᵀ(u ⊙ ΔW^C)   (supplied_noise, only when ε_C > 0)

up to the Newton tolerance. Deterministic order 2; Stratonovich, strong
order ½ (1 for commutative noise), weak order 1.

For ``|Δ|`` below ``√ε_mach (1 + |x|)`` the correction term is dropped (it is
``O(|Δ|²)`` there, and its quotient would be dominated by round-off). The
implicit equation for ``Δ`` is solved from the Euler predictor by the scheme's
``iteration`` (default: the simplified Newton with the midpoint matrix
``I − ½ ∂k/∂x(x)``, see
[`sphnn.schemes.stage_solve.newton_solve`][sphnn.schemes.stage_solve.newton_solve]), with the
tolerances of
[`sphnn.schemes.collocation.AbstractImplicitScheme`][sphnn.schemes.collocation.AbstractImplicitScheme].
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from ..operators import inner, matvec, rmatvec
from .collocation import AbstractImplicitScheme, split_increment
from .stage_solve import newton_solve


def discrete_gradient(H, x, x_next):
    """Gonzalez's midpoint discrete gradient ``∇̄H(x, x')`` (see module docstring)."""
    delta = x_next - x
    m = 0.5 * (x + x_next)
    e = jax.grad(H)(m)
    nrm2 = inner(delta, delta)
    scale = 1.0 + jnp.linalg.norm(x)
    small = nrm2 <= jnp.finfo(x.dtype).eps * scale**2
    safe = jnp.where(small, 1.0, nrm2)
    corr = (H(x_next) - H(x) - inner(e, delta)) / safe
    return e + jnp.where(small, 0.0, corr) * delta


class DiscreteGradient(AbstractImplicitScheme):
    """Gonzalez discrete gradient scheme (module docstring): the discrete energy
    balance holds exactly (to the Newton tolerance) for every ``H``."""

    iteration: str = eqx.field(default="auto", static=True)

    name: ClassVar[str] = "discrete_gradient"
    strong_order: ClassVar[float] = 0.5
    weak_order: ClassVar[float] = 1.0
    preserves: ClassVar[str] = "the discrete energy balance for any H (exactly, every path)"

    def _increment(self, system, t, h, x, dW, control, delta):
        """The right-hand side ``Δ(x, x + delta)`` and the pieces of its balance."""
        dWs, dWc, dWn = split_increment(system, dW)
        m = x + 0.5 * delta
        tm = t + 0.5 * h
        u = control(tm, m)
        eb = discrete_gradient(system.hamiltonian, x, x + delta)
        Rm = system.R_at(m)
        Reb = matvec(Rm, eb) if Rm is not None else jnp.zeros_like(x)
        V = matvec(system.J_at(m), eb) - Reb
        clock = h + (system.structure_noise * dWs if dWs is not None else 0.0)
        rhs = V * clock
        Gu = jnp.zeros_like(x)
        if system.input_dim:
            Gm = system.G_at(m)
            Gu = matvec(Gm, u)
            rhs = rhs + Gu * h
            if dWc is not None:
                rhs = rhs + system.control_noise * matvec(Gm, u * dWc)
        a = system.stratonovich_drift(tm, m, u) - system.structure_field(m) - Gu
        rhs = rhs + h * a
        if dWn is not None:
            rhs = rhs + matvec(system.noise_at(m), dWn)
        return rhs, (m, u, eb, Reb, a, dWs, dWc, dWn)

    def step(self, system, t, h, x, dW, control):
        def residual(delta, _):
            rhs, _ = self._increment(system, t, h, x, dW, control, delta)
            return delta - rhs

        u0 = control(t, x)
        d0 = h * system.stratonovich_drift(t, x, u0) + system.noise_increment(t, x, dW, u0)
        def jacobian():
            # simplified Newton matrix I − ½ ∂k/∂x(x), k = h f + B ΔW (the midpoint's)
            Jk = jax.jacfwd(lambda z: h * system.stratonovich_drift(t + 0.5 * h, z, u0)
                            + system.noise_increment(t, z, dW, u0))(x)
            return jnp.eye(x.shape[0], dtype=x.dtype) - 0.5 * Jk

        delta, converged = newton_solve(self, residual, d0, None, jacobian)
        rhs, (m, u, eb, Reb, a, dWs, dWc, dWn) = self._increment(
            system, t, h, x, dW, control, delta)
        x_next = x + delta
        ebReb = inner(eb, Reb)
        zero = jnp.zeros((), x.dtype)
        aux = {
            "dissipated": -h * ebReb,
            "injected": h * inner(eb, a),
            "supplied": zero,
            "noise": zero,
            "converged": converged,
        }
        if system.input_dim:
            ybar = rmatvec(system.G_at(m), eb)
            aux["supplied"] = h * inner(ybar, u)
            if dWc is not None:
                aux["supplied_noise"] = system.control_noise * inner(ybar, u * dWc)
        noise = zero
        if dWs is not None:
            noise = noise - system.structure_noise * ebReb * dWs
        if dWn is not None:
            noise = noise + inner(eb, matvec(system.noise_at(m), dWn))
        aux["noise"] = noise
        return x_next, aux
