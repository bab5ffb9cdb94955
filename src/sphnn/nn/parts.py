"""The parts learned models are assembled from: each a small ``eqx.Module``
with one job (Equinox's composition pattern).

A model of [`sphnn.nn.models`][sphnn.nn.models] is its parts put together, e.g. the
stochastic port-Hamiltonian network of arXiv 2509.06674 (eq. (49))::

    dX = [(J − R_θ(X)) ∇H_θ(X) + G F_θ(t)] dt + Σ_θ(X) dW

is ``StochasticPHNN(hamiltonian=…, structure=…, dissipation=…, forcing=…,
noise=…)``. The families:

- energy ``H_θ(x) → ()``: any module called on ``x`` (an ``eqx.nn.MLP``, a
  [`SeparableHamiltonian`][sphnn.nn.models.SeparableHamiltonian], your own);
- structure ``J``: `KnownStructure`, `LearnedStructure`;
- dissipation ``R_θ(x) → (n, n)`` (PSD): `ConstantDissipation`,
  `StateDissipation`, `KnownDissipation`; the PHNN's damping
  ``N_θ → (d, d)``: `NegativeDamping` (``−LLᵀ``), `FreeDamping`;
- forcing ``F_θ(t) → (m,)``: `Forcing`;
- noise ``Σ̃_θ(x) → (n, m)``: `DiagonalNoise`, `FullNoise`
  (constant, or a network of ``x``).

The option strings of the constructors (``damping="constant"``,
``diffusion="full"``, ``J="learned"``, …) name parts in
`sphnn.nn.registry.PARTS` and are turned into parts once, when the model
is built; the model's methods never read a mode string.
"""

from __future__ import annotations

import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

_ACTIVATIONS = {
    "tanh": jnp.tanh,
    "softplus": jax.nn.softplus,
    "sin": jnp.sin,
    "silu": jax.nn.silu,
}


def activation(name: str):
    """A smooth activation by name; ReLU-like (non-smooth) ones are refused."""
    if name not in _ACTIVATIONS:
        hint = " (non-smooth: ∇²H and the Itô correction need C² networks)" \
            if "relu" in name.lower() else ""
        raise ValueError(
            f"activation must be one of {sorted(_ACTIVATIONS)}, got {name!r}{hint}"
        )
    return _ACTIVATIONS[name]


def mlp(in_size, out_size, width: int, depth: int, act: str, key: PRNGKeyArray,
        final_scale: float = 1.0) -> eqx.nn.MLP:
    """An ``eqx.nn.MLP`` with a smooth activation; the last layer scaled by
    ``final_scale`` (small initial outputs for the correction networks)."""
    net = eqx.nn.MLP(in_size, out_size, width, depth, activation=activation(act), key=key)
    if final_scale != 1.0:
        last = net.layers[-1]
        net = eqx.tree_at(lambda m: (m.layers[-1].weight, m.layers[-1].bias), net,
                          (last.weight * final_scale, last.bias * final_scale))
    return net


def as_tuple(a) -> tuple | None:
    """A matrix as a nested tuple (hashable: known structure is static, not trained)."""
    if a is None:
        return None
    a = np.asarray(a, dtype=float)
    return tuple(tuple(float(v) for v in row) for row in a)


def _masked(M, pattern, known):
    if pattern is not None:
        M = M * jnp.asarray(pattern)
    if known is not None:
        M = M + jnp.asarray(known)
    return M


# ------------------------------------------------------------------ structure
class KnownStructure(eqx.Module):
    """A known skew-symmetric ``J`` (static: not trained)."""

    J: tuple = eqx.field(static=True)
    spec: ClassVar[str] = "known"

    def __call__(self) -> Float[Array, "n n"]:
        return jnp.asarray(self.J)


class LearnedStructure(eqx.Module):
    """A learned skew ``J = A − Aᵀ``."""

    A: Float[Array, "n n"]
    spec: ClassVar[str] = "learned"

    def __call__(self) -> Float[Array, "n n"]:
        return self.A - self.A.T


def canonical_structure(n: int, **_) -> KnownStructure:
    """``J = [[0, I], [−I, 0]]`` for ``x = (q, p)``."""
    from ..structure import canonical_J

    if n % 2:
        raise ValueError(f"canonical J needs even state_dim, got {n}; pass J explicitly")
    return KnownStructure(as_tuple(canonical_J(n // 2)))


def learned_structure(n: int, *, key: PRNGKeyArray, **_) -> LearnedStructure:
    """``A ~ 0.1·N(0, 1)``, ``J = A − Aᵀ``."""
    return LearnedStructure(0.1 * jax.random.normal(key, (n, n)))


# ---------------------------------------------------------------- dissipation
class ConstantDissipation(eqx.Module):
    """``R = (L Lᵀ) ∘ K + R_known``: symmetric PSD by construction (``K`` a PSD
    0/1 pattern, Schur product theorem), constant in ``x``."""

    L: Float[Array, "n n"]
    pattern: tuple | None = eqx.field(static=True, default=None)
    known: tuple | None = eqx.field(static=True, default=None)
    state_dependent: ClassVar[bool] = False
    spec: ClassVar[str] = "constant"

    def __call__(self, x=None) -> Float[Array, "n n"]:
        return _masked(self.L @ self.L.T, self.pattern, self.known)


class StateDissipation(eqx.Module):
    """``R(x) = (L(x) L(x)ᵀ) ∘ K + R_known`` with ``L(x)`` an MLP of ``x``."""

    net: eqx.nn.MLP
    n: int = eqx.field(static=True)
    pattern: tuple | None = eqx.field(static=True, default=None)
    known: tuple | None = eqx.field(static=True, default=None)
    state_dependent: ClassVar[bool] = True
    spec: ClassVar[str] = "state"

    def __call__(self, x) -> Float[Array, "n n"]:
        L = jnp.reshape(self.net(x), (self.n, self.n))
        return _masked(L @ L.T, self.pattern, self.known)


class KnownDissipation(eqx.Module):
    """A fully known PSD ``R`` (nothing learned)."""

    known: tuple = eqx.field(static=True)
    state_dependent: ClassVar[bool] = False
    spec: ClassVar[None] = None

    def __call__(self, x=None) -> Float[Array, "n n"]:
        return jnp.zeros((len(self.known),) * 2) + jnp.asarray(self.known)


def constant_dissipation(n: int, *, init: float, pattern=None, known=None, **_):
    return ConstantDissipation(math.sqrt(init) * jnp.eye(n), pattern, known)


def state_dissipation(n: int, *, init: float, width: int, act: str, key, pattern=None,
                      known=None, **_):
    return StateDissipation(mlp(n, n * n, width, 1, act, key, final_scale=0.1), n, pattern,
                            known)


# -------------------------------------------- the PHNN's damping N (d × d)
class NegativeDamping(eqx.Module):
    """``N = −L Lᵀ`` (negative semi-definite: the PHNN dissipates by construction)."""

    L: Float[Array, "d d"]
    spec: ClassVar[str] = "dissipative"

    def __call__(self) -> Float[Array, "d d"]:
        return -self.L @ self.L.T


class FreeDamping(eqx.Module):
    """``N`` learned without constraint (Desai et al.'s original)."""

    N: Float[Array, "d d"]
    spec: ClassVar[str] = "free"

    def __call__(self) -> Float[Array, "d d"]:
        return self.N


def negative_damping(d: int, *, init: float, **_) -> NegativeDamping:
    return NegativeDamping(math.sqrt(init) * jnp.eye(d))


def free_damping(d: int, *, init: float, **_) -> FreeDamping:
    return FreeDamping(-init * jnp.eye(d))


# -------------------------------------------------------------------- forcing
class Forcing(eqx.Module):
    """An external force ``F_θ(t)``: an MLP of ``t / t_scale`` (so that it sees
    ``[0, 1]`` on the training window)."""

    net: eqx.nn.MLP
    t_scale: float = eqx.field(static=True, default=1.0)

    def __call__(self, t) -> Float[Array, " m"]:
        return self.net(jnp.reshape(jnp.asarray(t, float) / self.t_scale, (1,)))


def forcing(m: int, *, width: int = 32, depth: int = 2, act: str = "tanh", t_scale: float = 1.0,
            key: PRNGKeyArray) -> Forcing:
    """A force network with small initial outputs (last layer × 0.1)."""
    return Forcing(mlp(1, m, width, depth, act, key, final_scale=0.1), float(t_scale))


# ---------------------------------------------------------------------- noise
class DiagonalNoise(eqx.Module):
    """``Σ̃ = diag(S) ∘ K + Σ_known`` (``n`` noise columns), ``S`` a constant
    ``(n,)`` vector or a network of ``x`` (``state_dependent``)."""

    S: Array | eqx.Module
    n: int = eqx.field(static=True)
    state_dependent: bool = eqx.field(static=True, default=False)
    pattern: tuple | None = eqx.field(static=True, default=None)
    known: tuple | None = eqx.field(static=True, default=None)
    spec: ClassVar[str] = "diagonal"

    @property
    def noise_dim(self) -> int:
        return self.n

    def __call__(self, x) -> Float[Array, "n n"]:
        s = self.S(x) if self.state_dependent else self.S
        return _masked(jnp.diag(jnp.reshape(s, (self.n,))), self.pattern, self.known)


class FullNoise(eqx.Module):
    """``Σ̃ = S ∘ K + Σ_known``, ``S`` a constant ``(n, m)`` matrix or a
    network of ``x`` (``state_dependent``)."""

    S: Array | eqx.Module
    n: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    state_dependent: bool = eqx.field(static=True, default=False)
    pattern: tuple | None = eqx.field(static=True, default=None)
    known: tuple | None = eqx.field(static=True, default=None)
    spec: ClassVar[str] = "full"

    @property
    def noise_dim(self) -> int:
        return self.m

    def __call__(self, x) -> Float[Array, "n m"]:
        S = self.S(x) if self.state_dependent else self.S
        return _masked(jnp.reshape(S, (self.n, self.m)), self.pattern, self.known)


def _noise_param(n, size, bias, *, init, state_dependent, width, act, key):
    if not state_dependent:
        return bias
    net = mlp(n, size, width, 1, act, key, final_scale=0.01)
    return eqx.tree_at(lambda mm: mm.layers[-1].bias, net, jnp.ravel(bias))


def diagonal_noise(n: int, *, m: int | None = None, init: float, state_dependent: bool = False,
                   width: int = 64, act: str = "tanh", key: PRNGKeyArray, pattern=None,
                   known=None, **_) -> DiagonalNoise:
    if m not in (None, n):
        raise ValueError(f"a diagonal Σ has noise_dim = state_dim = {n}, got {m}")
    s = _noise_param(n, n, jnp.full((n,), init), init=init, state_dependent=state_dependent,
                     width=width, act=act, key=key)
    return DiagonalNoise(s, n, bool(state_dependent), pattern, known)


def full_noise(n: int, *, m: int | None = None, init: float, state_dependent: bool = False,
               width: int = 64, act: str = "tanh", key: PRNGKeyArray, pattern=None, known=None,
               **_) -> FullNoise:
    m = int(m or n)
    S = _noise_param(n, n * m, init * jnp.eye(n, m), init=init,
                     state_dependent=state_dependent, width=width, act=act, key=key)
    return FullNoise(S, n, m, bool(state_dependent), pattern, known)


__all__ = ["ConstantDissipation", "DiagonalNoise", "Forcing", "FreeDamping", "FullNoise",
           "KnownDissipation", "KnownStructure", "LearnedStructure", "NegativeDamping",
           "StateDissipation", "activation", "as_tuple", "forcing", "mlp"]
