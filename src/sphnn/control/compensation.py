r"""The stochastic compensation ``μ(x)`` of ``u = −K(x) + μ(x)`` (arXiv:2509.06674, §6).

**Derivation.** Let a deterministic design ``β = −K`` give the closed loop
``dX = (J_d − R_d)∇H_d dt + G μ dt + Σ dW`` (IDA-PBC; for damping injection
``H_d = H``). By Itô's formula (paper eq. (50)) its generator on
``H_d`` is

.. math::

    L H_d = −∇H_dᵀ R_d ∇H_d + y_dᵀ μ + s(x),\qquad
    y_d = Gᵀ∇H_d,\quad s(x) = ½\,\mathrm{tr}\big(Σ C Σᵀ ∇²H_d\big)(x),

(plus ``∇H_dᵀ c`` for Stratonovich noise, ``c`` the Itô correction — computed, like
``s``, from [`sphnn.generator`][sphnn.generator]). ``s ≥ 0`` for convex ``H_d``: it is the energy
the noise injects per unit time. The compensation adds damping along the output
direction, in proportion to that injection:

.. math::

    μ(x) = −ρ\, s(x)\, y_d(x)
    \quad⇒\quad
    L H_d = −∇H_dᵀ R_d ∇H_d + s(x)\,\big(1 − ρ |y_d(x)|²\big).

Wherever ``|y_d|² ≥ 1/ρ`` the injection is dominated; what remains is confined to the
slab ``|y_d|² < 1/ρ`` around the set ``y_d = 0``, which contains the target. ``μ``
vanishes without noise (the deterministic design is unchanged at ``σ = 0``).

**What it can reach.** If ``L V ≤ −c V + d`` on a region that the paths do not leave,
Dynkin's formula and Grönwall give

.. math:: E V(X_t) ≤ e^{−ct} E V(X_0) + (d/c)(1 − e^{−ct}) ≤ e^{−ct} E V(X_0) + d/c .

With noise that does not vanish at the target, ``s(x*) > 0`` and no feedback through
``G`` can cancel it there (``y_d(x*) = 0``): ``d ≥ s(x*) > 0`` and ``E H_d(X_t)``
cannot go to zero — the best is a smaller stationary level ``d/c`` (a larger ``c``
from the added damping). With noise vanishing at the target (``Σ(x*) = 0``, e.g.
multiplicative noise) ``s = O(|x − x*|²) ≤ c' H_d`` near ``x*`` and ``d = 0``:
asymptotic stability in mean. [`sphnn.control.lyapunov_check`][sphnn.control.lyapunov_check]
measures ``(c, d)``.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp

from ..calculus import generator
from .feedback import Controller


def noise_injection(system, V: Callable, t, x) -> jax.Array:
    """``s(x) = LV − ∇Vᵀ b`` at ``u = 0``: the Itô term ``½ tr(ΣCΣᵀ∇²V)`` (and the
    work of the Itô correction for Stratonovich noise) of ``system`` on ``V``."""
    u0 = jnp.zeros((system.input_dim,), jnp.result_type(x))
    LV = generator(system, V)(t, x, u0)
    return LV - jnp.vdot(jax.grad(V)(x), system.declared_drift(t, x, u0))


class StochasticCompensation(Controller):
    """``μ(x) = −ρ s(x) G(x)ᵀ∇H_d(x)`` (module docstring)."""

    system: eqx.Module
    H_d: Callable
    rho: float | jax.Array

    def __call__(self, t, x):
        if not self.system.noise_dim:
            return jnp.zeros((self.system.input_dim,), jnp.result_type(x))
        s = jnp.maximum(noise_injection(self.system, self.H_d, t, x), 0.0)
        y_d = self.system.G_at(x).T @ jax.grad(self.H_d)(x)
        return -self.rho * s * y_d


def stochastic_compensation(system, H_d: Callable, rho: float = 1.0) -> StochasticCompensation:
    """``μ`` for storage ``H_d`` with strength ``ρ ≥ 0`` (module docstring)."""
    if not float(rho) >= 0:
        raise ValueError(f"stochastic_compensation: rho must be ≥ 0, got {rho}")
    if not system.input_dim:
        raise ValueError("stochastic_compensation: the system has no input port G")
    return StochasticCompensation(system, H_d, rho)
