"""The neural gradient-field controller: Colonius and Grüne's method adapted to SPHS
(arXiv:2509.06674, §6).

Colonius and Grüne let a network estimate the gradient field of a Lyapunov function so
that no matching PDE has to be solved. Here (in the SPHS setting)

- ``V_θ(x) = zᵀP₀z + |φ_θ(z) − φ_θ(0)|²``, ``z = x − x*``, ``P₀ ≻ 0`` (e.g. the LQR's
  Riccati solution): positive definite around the target *by construction*;
- the feedback is ``u_θ = −K(x) + μ_θ(x)`` with ``K`` the deterministic design and the
  learned compensation ``μ_θ(x) = −κ_θ(x) G(x)ᵀ∇V_θ(x)``, ``0 ≤ κ_θ ≤ κ_max`` — damping
  along the output direction of ``V_θ`` (the structure of the derived ``μ`` of
  [`sphnn.control.compensation`][sphnn.control.compensation], with a learned gain);
- the loss is the decrease condition in expectation with the full Itô term,

      ℓ(θ) = E_{σ, x} [ max(0, L^σ_{u_θ} V_θ(x) + c V_θ(x) − d_σ) ] + λ E|μ_θ(x)|²,
      L^σ V = ∇Vᵀ b_σ(x, u_θ) + ½ tr(Σ_σ C Σ_σᵀ ∇²V_θ),

  over states sampled in a region and the noise levels ``σ`` of the training set;
  ``d_σ = (1 + margin) s_σ(x*)`` is the noise injection at the target, which no
  feedback can remove ([`sphnn.control.compensation`][sphnn.control.compensation]).

The result is then verified on paths it was not trained on by
[`sphnn.control.lyapunov_check`][sphnn.control.lyapunov_check].
"""

from __future__ import annotations

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..calculus import generator
from .compensation import noise_injection
from .feedback import Controller


class NeuralLyapunov(eqx.Module):
    """``V_θ(x) = zᵀP₀z + |φ_θ(z) − φ_θ(0)|²`` with ``z = x − x*`` (module docstring)."""

    P0: Float[Array, "n n"]
    net: eqx.nn.MLP
    x_star: Float[Array, " n"]

    def __init__(self, P0, x_star=None, *, width: int = 32, depth: int = 2, features: int = 8,
                 key, init_scale: float = 0.1):
        P0 = jnp.asarray(P0, float)
        n = P0.shape[0]
        if np.linalg.eigvalsh(np.asarray(0.5 * (P0 + P0.T))).min() <= 0:
            raise ValueError("NeuralLyapunov: P0 must be positive definite")
        self.P0 = 0.5 * (P0 + P0.T)
        self.x_star = jnp.zeros((n,)) if x_star is None else jnp.asarray(x_star, float)
        net = eqx.nn.MLP(n, features, width, depth, activation=jnp.tanh, key=key)
        # A small start: V_θ begins as the quadratic zᵀP₀z.
        last = net.layers[-1]
        net = eqx.tree_at(lambda m: m.layers[-1].weight, net, last.weight * init_scale)
        self.net = net

    def __call__(self, x: Float[Array, " n"]) -> Float[Array, ""]:
        z = x - self.x_star
        phi = self.net(z) - self.net(jnp.zeros_like(z))
        return z @ self.P0 @ z + phi @ phi


class GradientFieldController(Controller):
    """``u_θ = −K(x) + μ_θ(x)``, ``μ_θ = −κ_θ(x) G(x)ᵀ∇V_θ(x)`` (module docstring)."""

    system: eqx.Module
    base: Controller
    V: NeuralLyapunov
    gain_net: eqx.nn.MLP
    kappa_max: float = eqx.field(static=True)

    def kappa(self, x):
        return self.kappa_max * jax.nn.sigmoid(self.gain_net(x - self.V.x_star)[0])

    def mu(self, t, x):
        y_V = self.system.G_at(x).T @ jax.grad(self.V)(x)
        return -self.kappa(x) * y_V

    def __call__(self, t, x):
        return self.base(t, x) + self.mu(t, x)


def gradient_field_controller(system, base: Controller, P0, *, key, kappa_max: float = 1.0,
                              width: int = 32, x_star=None) -> GradientFieldController:
    """An untrained [`GradientFieldController`][sphnn.control.neural.GradientFieldController] (``V_θ
    ≈ zᵀP₀z``, ``κ_θ ≈ 0.05 κ_max``)."""
    k1, k2 = jax.random.split(key)
    V = NeuralLyapunov(P0, x_star, width=width, key=k1)
    gain = eqx.nn.MLP(system.state_dim, 1, width, 2, activation=jnp.tanh, key=k2)
    gain = eqx.tree_at(lambda m: m.layers[-1].bias, gain, jnp.full((1,), -3.0))
    return GradientFieldController(system, base, V, gain, float(kappa_max))


def decrease_loss(ctrl: GradientFieldController, systems, xs, c: float, margin: float = 0.1,
                  effort: float = 1e-3):
    """``ℓ(θ)`` of the module docstring on the states ``xs`` ``(k, n)`` and the systems
    (one per noise level) ``systems``. Returns ``(loss, violation fraction)``."""
    x_star = ctrl.V.x_star
    total, frac = 0.0, 0.0
    for system in systems:
        L = generator(system, ctrl.V)
        d = (1.0 + margin) * jnp.maximum(noise_injection(system, ctrl.V, 0.0, x_star), 0.0)

        def one(x, L=L, d=d, system=system):
            u = ctrl(0.0, x)
            return L(0.0, x, u) + c * ctrl.V(x) - d, jnp.sum(ctrl.mu(0.0, x) ** 2)

        viol, mu2 = jax.vmap(one)(xs)
        total = total + jnp.mean(jax.nn.relu(viol)) + effort * jnp.mean(mu2)
        frac = frac + jnp.mean(viol > 0)
    return total / len(systems), frac / len(systems)


def train_gradient_field(ctrl: GradientFieldController, systems, region, *, key, c: float,
                         steps: int = 500, batch: int = 512, learning_rate: float = 3e-3,
                         margin: float = 0.1, effort: float = 1e-3, train_V: bool = True,
                         log=None):
    """Train ``V_θ`` (unless ``train_V=False``: then ``V = zᵀP₀z`` certifies and only the
    gain ``κ_θ`` learns) and ``κ_θ`` (the base design ``K`` is kept) on states drawn
    uniformly from ``region = (low, high)``. Returns ``(controller, history)``."""
    import optax

    low, high = (jnp.asarray(v, float) for v in region)
    opt = optax.adam(learning_rate)
    params, static = eqx.partition(ctrl, _mask(ctrl, train_V))
    opt_state = opt.init(params)

    @eqx.filter_jit
    def step(params, opt_state, k):
        xs = low[None] + (high - low)[None] * jax.random.uniform(k, (batch, low.shape[0]))

        def f(p):
            return decrease_loss(eqx.combine(p, static), systems, xs, c, margin, effort)

        (loss, frac), g = jax.value_and_grad(f, has_aux=True)(params)
        upd, opt_state = opt.update(g, opt_state, params)
        return eqx.apply_updates(params, upd), opt_state, loss, frac

    hist = {"step": [], "loss": [], "violation_fraction": [], "wall_s": []}
    start = time.perf_counter()
    for i in range(int(steps)):
        params, opt_state, loss, frac = step(params, opt_state, jax.random.fold_in(key, i))
        if i % 10 == 0 or i == steps - 1:
            hist["step"].append(i)
            hist["loss"].append(float(loss))
            hist["violation_fraction"].append(float(frac))
            hist["wall_s"].append(time.perf_counter() - start)
            if log is not None and i % 100 == 0:
                log(f"gradient-field training {i}/{steps}: loss {float(loss):.4g}, "
                    f"violated at {float(frac):.1%} of states")
    return eqx.combine(params, static), hist


def _mask(ctrl, train_V: bool = True):
    """Trainable leaves: the network weights of ``V_θ`` and ``κ_θ`` (not ``P₀``, ``x*``,
    the base design or the plant)."""
    mask = jax.tree_util.tree_map(lambda _: False, ctrl)
    if train_V:
        mask = eqx.tree_at(lambda m: m.V.net, mask,
                           jax.tree_util.tree_map(eqx.is_inexact_array, ctrl.V.net))
    mask = eqx.tree_at(lambda m: m.gain_net, mask,
                       jax.tree_util.tree_map(eqx.is_inexact_array, ctrl.gain_net))
    return mask
