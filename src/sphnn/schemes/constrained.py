"""Gauss–Legendre collocation on the constrained (DAE) form of an implicit SPHS.

For [`sphnn.constrained.ConstrainedPHS`][sphnn.constrained.ConstrainedPHS], ``[ẋ; 0] = (J − R) z + G
u + Σ ξ`` with ``z = (∇H(x), λ)`` (arXiv 2509.06674, Definition 3.2), the s-stage Gauss
method collocates both the dynamics and the algebraic equations at the stages
(the frozen-noise field over one step, as for explicit systems, Definition 3.5,
eq. (3.15)). With the impulses ``L_i = h λ_i`` and ``w_i = (h∇H(X_i), L_i)``::

    r_i = (J − R)(X_i) w_i + h G(X_i) u_i + Σ(X_i) ΔW          ((n + k) rows)
    X_i = x + Σ_j a_ij r_j[:n],    0 = r_i[n:]                  (stage equations)
    x'  = x + Σ_i b_i r_i[:n]

For the multiplier form (``0 = Bᵀ∇H``) the constraint holds at every stage;
holonomic constraints ``c(q) = 0`` with quadratic ``c`` (a rigid link) are
then kept exactly at the step points (Gauss quadrature integrates
``∇c(q(τ))ᵀq̇(τ)`` exactly), and for linear constraints (circuits) ``x'`` satisfies
them too. The discrete energy balance is, with ``z_i = (∇H(X_i), L_i/h)``,
``y_i = G(X_i)ᵀz_i``::

    H(x') − H(x) = h Σ_i b_i [y_iᵀu_i − z_iᵀR(X_i)z_i] + Σ_i b_i z_iᵀΣ(X_i)ΔW + defect

(the multipliers do no work: ``z_iᵀ r_i = e_iᵀ r_i[:n] + λ_iᵀ·0``). For
quadratic ``H`` the defect is the tolerance of the stage solve; otherwise
``O(h^{2s+1})`` per step. ``aux`` carries ``dissipated``, ``supplied``,
``injected`` (0: the field is already Stratonovich), ``noise``,
``constraint_work`` (``−Σ b_i λ_iᵀ r_i[n:]``, solver tolerance) and
``constraint`` (``max_i |r_i[n:]|``); the driver sums them over each saved
interval. For an index-1 system the x-path equals the same Gauss method on
the reduced explicit SPHS (`ConstrainedPHS.reduce`) to solver tolerance.

The stage equations (``s(n + k)`` unknowns) are solved by Newton's method from
the Euler predictor with ``L = 0`` (see [`sphnn.schemes.collocation`][sphnn.schemes.collocation] for
the tolerances).
"""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp

from ..operators import as_dense, inner, matvec
from .base import AbstractScheme
from .collocation import TABLEAUX, AbstractImplicitScheme
from .stage_solve import newton_solve


class AbstractConstrainedGauss(AbstractImplicitScheme):
    """The s-stage Gauss method on the constrained form (module docstring)."""

    stages: ClassVar[int] = 1
    strong_order: ClassVar[float] = 0.5
    weak_order: ClassVar[float] = 1.0
    preserves: ClassVar[str] = (
        "the constraints at every stage (quadratic holonomic constraints at the step points); "
        "the discrete energy balance (exact for quadratic H)"
    )
    constrained: ClassVar[bool] = True

    def step(self, system, t, h, x, dW, control):
        if not hasattr(system, "multiplier_dim"):
            raise TypeError(f"scheme {self.name!r} integrates a ConstrainedPHS, got "
                            f"{type(system).__name__}; use the scheme without 'constrained_'")
        c_np, A_np, b_np = TABLEAUX[self.stages]
        dtype = x.dtype
        c, A, b = (jnp.asarray(v, dtype) for v in (c_np, A_np, b_np))
        s, n, k = self.stages, system.state_dim, system.multiplier_dim
        ts = t + c * h
        dWn = dW if system.noise_dim else None

        def stage(ti, Xi, Li):
            ui = control(ti, Xi)
            w = jnp.concatenate([h * system.grad_H(Xi), Li])
            return system.rows(ti, Xi, w, h * ui, dWn), ui

        def stages(X, L):
            return jax.vmap(stage)(ts, X, L)

        def residual(y, _):
            Z = y[: s * n].reshape(s, n)
            L = y[s * n :].reshape(s, k)
            r, _ = stages(x[None] + Z, L)  # every stage from x
            return jnp.concatenate([(Z - A @ r[:, :n]).reshape(-1), r[:, n:].reshape(-1)])

        r0, _ = stage(t, x, jnp.zeros((k,), dtype))
        y0 = jnp.concatenate([(c[:, None] * r0[None, :n]).reshape(-1), jnp.zeros((s * k,), dtype)])
        y, converged = newton_solve(self, residual, y0, None)
        X = x[None] + y[: s * n].reshape(s, n)
        L = y[s * n :].reshape(s, k)
        r, U = stages(X, L)
        x_next = x + b @ r[:, :n]
        terms = jax.vmap(lambda Xi, Li, ui, ri: _stage_balance(system, Xi, Li / h, ui, ri, dWn))(
            X, L, U, r)
        aux = {name: (h if name in ("dissipated", "supplied") else 1.0)
               * (b @ v) for name, v in terms.items()}
        aux["injected"] = jnp.zeros((), dtype)
        aux["constraint"] = jnp.max(jnp.abs(r[:, n:])) if k else jnp.zeros((), dtype)
        aux["converged"] = converged
        return x_next, aux


def _stage_balance(system, X, lam, u, r, dW):
    n = system.state_dim
    z = jnp.concatenate([system.grad_H(X), lam])
    Rx = system.R_at(X)
    out = {"dissipated": -inner(z, matvec(Rx, z)) if Rx is not None
           else jnp.zeros((), X.dtype)}
    if system.input_dim:
        out["supplied"] = inner(as_dense(system.G_at(X)).T @ z, u)
    else:
        out["supplied"] = jnp.zeros((), X.dtype)
    out["noise"] = (inner(z, as_dense(system.noise_at(X)) @ dW) if dW is not None
                    else jnp.zeros((), X.dtype))
    # −λᵀ·(algebraic rows): the work of the multipliers, zero at convergence
    out["constraint_work"] = (-inner(lam, r[n:]) if system.multiplier_dim
                              else jnp.zeros((), X.dtype))
    return out


class ConstrainedMidpoint(AbstractConstrainedGauss):
    """The implicit midpoint rule on the constrained form (1-stage Gauss):
    ``x' = x + r[:n]``, ``0 = r[n:]`` at ``m = (x + x')/2``. Stratonovich."""

    stages: ClassVar[int] = 1
    name: ClassVar[str] = "constrained_midpoint"


class ConstrainedGauss2(AbstractConstrainedGauss):
    """2-stage Gauss collocation on the constrained form (deterministic order 4
    for index 1; Stratonovich)."""

    stages: ClassVar[int] = 2
    name: ClassVar[str] = "constrained_gauss2"


class ConstrainedGauss3(AbstractConstrainedGauss):
    """3-stage Gauss collocation on the constrained form (deterministic order 6
    for index 1; Stratonovich)."""

    stages: ClassVar[int] = 3
    name: ClassVar[str] = "constrained_gauss3"


_FOR = {"midpoint": ConstrainedMidpoint, "gauss1": ConstrainedMidpoint,
        "gauss2": ConstrainedGauss2, "gauss3": ConstrainedGauss3}


def constrained_scheme(scheme: str | AbstractScheme) -> AbstractConstrainedGauss:
    """The constrained counterpart of a collocation scheme (``"midpoint"`` →
    [`ConstrainedMidpoint`][sphnn.schemes.constrained.ConstrainedMidpoint], ``"gauss2"``,
    ``"gauss3"``), keeping its Newton settings; a constrained scheme is returned as is. Explicit
    schemes have no counterpart (a DAE has no explicit drift) and raise ``ValueError``."""
    if isinstance(scheme, AbstractConstrainedGauss):
        return scheme
    name = scheme if isinstance(scheme, str) else scheme.name
    if isinstance(name, str) and name.startswith("constrained_"):
        return {c.name: c for c in _FOR.values()}[name]()
    if name not in _FOR:
        raise ValueError(
            f"scheme {name!r} cannot integrate a constrained (DAE) system; use one of "
            "'midpoint', 'gauss2', 'gauss3' (or their 'constrained_' names), or reduce the "
            "system to an explicit SPHS with .reduce() (index 1)")
    cls = _FOR[name]
    if isinstance(scheme, AbstractImplicitScheme):
        return cls(rtol=scheme.rtol, atol=scheme.atol, max_steps=scheme.max_steps,
                   linear_solver=scheme.linear_solver)
    return cls()
