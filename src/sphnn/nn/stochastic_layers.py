"""SE-SNN stochastic layers (Yu et al. 2021; arXiv:2509.06674, Appendix A) for the
networks of ``H_θ`` and ``Σ_θ``.

Each hidden layer predicts a Gaussian over its pre-activations, mean and
log-variance from two affine maps of its input, and samples in the forward pass::

    μ = W_μ a + b_μ,   log s² = W_s a + b_s,   h = μ + s ⊙ ε,   a' = φ(h)

with ``ε ~ N(0, I)`` drawn from the network's ``key``; the last layer is
affine. The activation regulariser of SE-SNN is the KL divergence of each
layer's Gaussian to ``N(0, I)``, ``½ Σ (μ² + s² − log s² − 1)``, averaged over
units and layers
([`StochasticMLP.regulariser`][sphnn.nn.stochastic_layers.StochasticMLP.regulariser]).

Randomness is explicit: a network without a key (``key=None``) is its mean
network (``ε = 0``, what evaluation and simulation use); ``net.resample(key)``
returns the same weights with a key, and the same key gives the same outputs.
One draw per forward pass is shared by every sample of a vmapped batch, so
``H_θ`` stays a smooth function of ``x`` within a pass (``∇²H`` and the Itô
correction are defined). [`with_layer_noise`][sphnn.nn.stochastic_layers.with_layer_noise] wraps a
loss so that [`sphnn.nn.fit`][sphnn.nn.fit] trains on a fresh draw each step from an explicit key.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, PRNGKeyArray

from .loss_base import Loss


class StochasticMLP(eqx.Module):
    """An MLP whose hidden layers are SE-SNN stochastic layers (module docstring).

    ``out_size`` an integer or ``"scalar"`` (as ``eqx.nn.MLP``);
    ``init_log_var`` the initial log-variance of every unit (``b_s``)."""

    means: tuple
    log_vars: tuple
    last: eqx.nn.Linear
    key: Array | None
    activation: object = eqx.field(static=True)
    scalar: bool = eqx.field(static=True)

    def __init__(self, in_size: int, out_size, width: int, depth: int, activation, *,
                 key: PRNGKeyArray, init_log_var: float = -6.0, sample_key=None):
        keys = jax.random.split(key, 2 * depth + 1)
        sizes = [in_size] + [width] * depth
        self.means = tuple(eqx.nn.Linear(sizes[i], sizes[i + 1], key=keys[2 * i])
                           for i in range(depth))
        lv = []
        for i in range(depth):
            lin = eqx.nn.Linear(sizes[i], sizes[i + 1], key=keys[2 * i + 1])
            lv.append(eqx.tree_at(lambda m: (m.weight, m.bias), lin,
                                  (0.01 * lin.weight, jnp.full_like(lin.bias, init_log_var))))
        self.log_vars = tuple(lv)
        self.scalar = out_size == "scalar"
        self.last = eqx.nn.Linear(width if depth else in_size,
                                  1 if self.scalar else int(out_size), key=keys[-1])
        self.activation = activation
        self.key = sample_key

    def resample(self, key: PRNGKeyArray | None) -> StochasticMLP:
        """The same network with sampling key ``key`` (``None``: the mean network)."""
        return eqx.tree_at(lambda m: m.key, self, key, is_leaf=lambda v: v is None)

    def _layers(self, x):
        a, out = x, []
        for i, (lm, ls) in enumerate(zip(self.means, self.log_vars, strict=True)):
            mu, log_var = lm(a), ls(a)
            h = mu
            if self.key is not None:
                eps = jax.random.normal(jax.random.fold_in(self.key, i), mu.shape, mu.dtype)
                h = mu + jnp.exp(0.5 * log_var) * eps
            out.append((mu, log_var))
            a = self.activation(h)
        return a, out

    def __call__(self, x):
        a, _ = self._layers(x)
        y = self.last(a)
        return y[0] if self.scalar else y

    def regulariser(self, x) -> Array:
        """SE-SNN activation regulariser at one input: mean over units and layers
        of ``KL(N(μ, s²) ‖ N(0, 1)) = ½(μ² + s² − log s² − 1)``."""
        _, stats = self._layers(x)
        kl = [0.5 * jnp.mean(mu**2 + jnp.exp(lv) - lv - 1.0) for mu, lv in stats]
        return jnp.mean(jnp.stack(kl)) if kl else jnp.zeros((), x.dtype)


def se_snn_networks(H_net, S_param, *, n: int, width: int, depth: int, activation, key):
    """SE-SNN replacements of a StochasticPHNN's energy MLP and, when it is a
    network (state-dependent noise), of its Σ MLP (same sizes; the Σ network
    keeps the deterministic one's output bias, i.e. its initial noise level)."""
    if not isinstance(H_net, eqx.nn.MLP):
        raise ValueError("stochastic_layers=True needs H_θ an MLP of x (hamiltonian=None)")
    kH, kS = jax.random.split(key)
    H = StochasticMLP(n, "scalar", width, depth, activation, key=kH)
    if isinstance(S_param, eqx.nn.MLP):
        size = S_param.out_size
        S = StochasticMLP(n, size, width, 1, activation, key=kS)
        S = eqx.tree_at(lambda m: (m.last.weight, m.last.bias), S,
                        (0.01 * S.last.weight, S_param.layers[-1].bias))
        S_param = S
    return H, S_param


def _is_stochastic_mlp(v) -> bool:
    return isinstance(v, StochasticMLP)


def stochastic_networks(model) -> list:
    """The [`StochasticMLP`][sphnn.nn.stochastic_layers.StochasticMLP] parts of a model."""
    leaves = jax.tree_util.tree_leaves(model, is_leaf=_is_stochastic_mlp)
    return [v for v in leaves if isinstance(v, StochasticMLP)]


def resample(model, key: PRNGKeyArray | None):
    """``model`` with every stochastic network given its own key folded from
    ``key`` (``None``: all mean networks). Same key, same model."""
    counter = iter(range(1 << 30))

    def f(v):
        if isinstance(v, StochasticMLP):
            return v.resample(None if key is None else jax.random.fold_in(key, next(counter)))
        return v

    return jax.tree_util.tree_map(f, model, is_leaf=_is_stochastic_mlp)


def with_layer_noise(loss: Loss, key: PRNGKeyArray, beta: float = 1e-3) -> Loss:
    """Train through the stochastic layers: each evaluation draws the layers'
    noise from ``fold_in(key, step)`` (the step read from ``batch.progress``,
    which [`sphnn.nn.fit`][sphnn.nn.fit] sets to ``step/steps``) and adds ``beta`` times
    the mean SE-SNN activation regulariser at the batch states."""

    def fn(model, batch):
        step = jnp.round(jnp.asarray(batch.progress) * (1 << 24)).astype(jnp.uint32)
        noisy = resample(model, jax.random.fold_in(key, step))
        total = loss.fn(noisy, batch)
        nets = stochastic_networks(noisy)
        if beta and nets:
            reg = jnp.mean(jnp.stack([jnp.mean(jax.vmap(net.regulariser)(batch.x))
                                      for net in nets if net.means and
                                      net.means[0].in_features == batch.x.shape[-1]]
                                     or [jnp.zeros(())]))
            total = total + beta * reg
        return total

    return Loss(fn, name=f"{loss.name} + SE-SNN(β={beta:g})", needs=loss.needs,
                period=loss.period, n_windows=loss.n_windows)


__all__ = ["StochasticMLP", "resample", "se_snn_networks", "stochastic_networks",
           "with_layer_noise"]
