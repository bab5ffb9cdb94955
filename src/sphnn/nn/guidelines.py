"""The data-driven guidelines of arXiv:2509.06674's closing remarks as training tools:
the generator-discrepancy penalty and the coisotropy constraint with an adaptive
weight (an augmented Lagrangian).

**Generator discrepancy** ([`generator_penalty`][sphnn.nn.guidelines.generator_penalty])::

    λ mean_i (L_θ H_θ(x_i) − u_iᵀ y_θ(x_i))²,
    L_θ H_θ = ∇H_θᵀ b_θ + ½ tr(Σ_θ Σ_θᵀ ∇²H_θ)          (the full Itô generator)

``L_θH_θ − uᵀy = −∇HᵀR∇H + ∇Hᵀc + ½tr(ΣΣᵀ∇²H)`` (``c`` the Itô correction): the
two-sided penalty asks the model's energy to be conserved in mean apart from the
port supply, i.e. the noise to inject exactly what ``R`` dissipates. What it can
enforce: that balance at the training states (a lossless-in-mean model, which
is right for a conservative system with coisotropic Stratonovich noise). What it
cannot: an inequality (passivity), anything between the sampled states, or the
pathwise balance; on a dissipative system it contradicts the data and biases the
learned damping down or the noise up. ``one_sided=True`` penalises only
``max(0, LH − uᵀy)²``: the mean-square-passivity inequality ``LH ≤ uᵀy`` at the
training states, which a dissipative model satisfies without bias.

**Adaptive coisotropy** ([`fit_coisotropic`][sphnn.nn.guidelines.fit_coisotropic]): the paper's "fit
λ ≫ 0 adaptively" as the augmented Lagrangian of the constraint ``r(θ) = 0`` with
``r`` the relative coisotropy residual::

    r(θ) = √(mean ‖∇H_θᵀΣ_θ‖²) / √(mean ‖∇H_θ‖² ‖Σ_θ‖_F²)
    L_k(θ) = loss(θ) + λ_k r(θ) + (μ_k/2) r(θ)²,
    λ_{k+1} = λ_k + μ_k r(θ_k),     μ_{k+1} = ρ μ_k if r did not fall by a factor 4

(means over the batch; over the training states for the update), until
``r < tol``. The relative form cannot be met by shrinking ``Σ`` (which a
penalty on ``‖∇HᵀΣ‖²`` alone rewards, against the data's noise level); it
vanishes linearly in the violation, so the multiplier term pushes with a
finite force near feasibility, unlike ``λ‖∇HᵀΣ‖²``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from ..calculus import generator
from .losses import Loss


def _lh_minus_supply(model, t, x):
    system = model.as_system()
    u = system.default_input(t, x) if system.input_dim else None
    LH = generator(system)(t, x, u)
    if system.input_dim:
        LH = LH - jnp.vdot(u, system.output(t, x))
    return LH


def generator_penalty(lam: float = 1.0, *, one_sided: bool = False) -> Loss:
    """``λ mean (L_θH_θ − uᵀy_θ)²`` over the batch's states, or with
    ``one_sided=True`` ``λ mean max(0, L_θH_θ − uᵀy_θ)²`` (module docstring:
    what each can and cannot enforce)."""

    def fn(model, batch):
        d = jax.vmap(lambda t, x: _lh_minus_supply(model, t, x))(batch.t, batch.x)
        if one_sided:
            d = jnp.maximum(d, 0.0)
        return lam * jnp.mean(d**2)

    return Loss(fn, name=f"generator(λ={lam:g}{', one-sided' if one_sided else ''})")


def generator_discrepancy(model, t, x) -> jax.Array:
    """``L_θH_θ − uᵀy_θ`` at the states ``x (k, n)`` and times ``t (k,)``."""
    return jax.vmap(lambda tt, xx: _lh_minus_supply(model, tt, xx))(t, x)


# ------------------------------------------------------------ coisotropy
def _coiso_terms(model, t, x):
    S = model.diffusion(t, x)
    g = jax.grad(model.hamiltonian)(x)
    z = g @ S
    return jnp.sum(z**2), jnp.sum(g**2) * jnp.sum(S**2)


def coisotropy_residual(model, x, t=None) -> float:
    """Relative coisotropy residual ``√(mean ‖∇HᵀΣ‖²) / √(mean ‖∇H‖²‖Σ‖_F²)`` of a
    learned model at the states ``x (k, n)`` (0: exactly coisotropic, 1: Σ along
    ∇H)."""
    x = jnp.reshape(jnp.asarray(x), (-1, jnp.shape(x)[-1]))
    t = jnp.zeros(x.shape[:1], x.dtype) if t is None else jnp.reshape(jnp.asarray(t), (-1,))
    num, den = jax.vmap(lambda tt, xx: _coiso_terms(model, tt, xx))(t, x)
    return float(jnp.sqrt(jnp.mean(num) / jnp.maximum(jnp.mean(den), 1e-300)))


def _constraint(model, batch):
    num, den = jax.vmap(lambda t, x: _coiso_terms(model, t, x))(batch.t, batch.x)
    return jnp.sqrt((jnp.mean(num) + 1e-30) / jnp.maximum(jnp.mean(den), 1e-30))


def augmented_coisotropy(lam: float, mu: float) -> Loss:
    """The augmented-Lagrangian term ``λ r + (μ/2) r²`` with ``r`` the relative
    coisotropy residual over the batch (module docstring)."""

    def fn(model, batch):
        r = _constraint(model, batch)
        return lam * r + 0.5 * mu * r**2

    return Loss(fn, name=f"coisotropy-AL(λ={lam:.3g}, μ={mu:.3g})")


@dataclass
class ConstrainedFit:
    """What [`fit_coisotropic`][sphnn.nn.guidelines.fit_coisotropic] returns: the final
    [`FitResult`][sphnn.nn.FitResult], whether the residual met ``tol``, and per outer iteration the
    multiplier ``lam``, the penalty ``mu`` and the relative ``residual``."""

    result: object
    converged: bool
    lam: list
    mu: list
    residual: list

    @property
    def model(self):
        return self.result.model


def fit_coisotropic(model, data, loss: Loss, *, tol: float = 1e-2, outer: int = 8,
                    inner_steps: int = 200, mu0: float = 1.0, rho: float = 10.0,
                    lam0: float = 0.0, **fit_kwargs) -> ConstrainedFit:
    """Train ``model`` with ``loss`` under the coisotropy constraint by the
    augmented Lagrangian (module docstring): ``outer`` rounds of
    [`sphnn.nn.fit`][sphnn.nn.fit] (``inner_steps`` each, warm-started), stopping as
    soon as [`coisotropy_residual`][sphnn.nn.guidelines.coisotropy_residual] on the training states
    is below ``tol``. ``fit_kwargs`` go to [`sphnn.nn.fit`][sphnn.nn.fit]."""
    from .train import fit

    if not getattr(model, "is_stochastic", False):
        raise ValueError("fit_coisotropic needs a model with a diffusion Σ_θ")
    if tol <= 0 or outer < 1 or mu0 <= 0 or rho <= 1:
        raise ValueError(f"fit_coisotropic needs tol > 0, outer ≥ 1, mu0 > 0, rho > 1; got "
                         f"tol={tol}, outer={outer}, mu0={mu0}, rho={rho}")
    states = jnp.reshape(data.x, (-1, data.state_dim))
    times = jnp.reshape(data.t, (-1,))
    lam, mu = float(lam0), float(mu0)
    lams, mus, res = [], [], []
    r_prev = None
    result = None
    for _ in range(outer):
        result = fit(model, data, loss + augmented_coisotropy(lam, mu), steps=inner_steps,
                     **fit_kwargs)
        model = result.model
        r = coisotropy_residual(model, states, times)
        lams.append(lam), mus.append(mu), res.append(r)
        if r < tol:
            return ConstrainedFit(result, True, lams, mus, res)
        lam = lam + mu * r
        if r_prev is not None and r > 0.25 * r_prev:
            mu = mu * rho
        r_prev = r
    return ConstrainedFit(result, False, lams, mus, res)


__all__ = ["ConstrainedFit", "augmented_coisotropy", "coisotropy_residual",
           "fit_coisotropic", "generator_discrepancy", "generator_penalty"]
