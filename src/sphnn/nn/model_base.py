"""The base of the learned models and the known structure they are built with:
[`LearnedModel`][sphnn.nn.models.LearnedModel] (config, sizes, parameter count),
[`Separable`][sphnn.nn.models.Separable] and
[`SeparableHamiltonian`][sphnn.nn.models.SeparableHamiltonian] (``H = T(p) + V(q)``),
and the checks of masks and known parts that every model applies.
"""

from __future__ import annotations

import abc
import json
from dataclasses import dataclass
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from . import parts
from .parts import as_tuple


def model_key(key) -> PRNGKeyArray:
    return jax.random.key(0) if key is None else key




def as_list(a) -> list | None:
    return None if a is None else [list(r) for r in a]


def count_params(model) -> int:
    leaves = jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_inexact_array))
    return int(sum(np.prod(leaf.shape) for leaf in leaves))


# ------------------------------------------------------- known structure (parts)
@dataclass(frozen=True)
class Separable:
    """What a user knows about the energy: ``H(q, p) = T(p) + V(q)`` (a
    mechanical system with ``x = (q, p)``), passed as ``hamiltonian=Separable(...)``.

    ``kinetic="quadratic"``: ``T(p) = ½ pᵀ M⁻¹ p`` with ``M`` the known
    ``mass`` (a number, a diagonal ``(d,)`` or a ``(d, d)`` SPD matrix) or, when
    ``mass`` is ``None``, a learned SPD ``M⁻¹ = LLᵀ + εI``; ``kinetic="learned"``:
    ``T`` an MLP of ``p``. ``V`` is always an MLP of ``q``."""

    kinetic: Literal["quadratic", "learned"] = "quadratic"
    mass: float | list | None = None

    def spec(self) -> dict:
        m = self.mass
        m = m if m is None or isinstance(m, int | float) else np.asarray(m, float).tolist()
        return {"kind": "separable", "kinetic": self.kinetic, "mass": m}


def inverse_mass(mass, d: int) -> np.ndarray | None:
    if mass is None:
        return None
    M = np.asarray(mass, dtype=float)
    if M.ndim == 0:
        M = float(M) * np.eye(d)
    elif M.ndim == 1:
        M = np.diag(M)
    if M.shape != (d, d) or not np.allclose(M, M.T) or np.linalg.eigvalsh(M).min() <= 0:
        raise ValueError(f"Separable: mass must be a positive number, a positive (d,) = ({d},) "
                         f"diagonal or an SPD ({d}, {d}) matrix, got {np.asarray(mass).tolist()}")
    return np.linalg.inv(M)


class SeparableHamiltonian(eqx.Module):
    """``H(q, p) = T(p) + V(q)`` (see [`Separable`][sphnn.nn.models.Separable]): ``V`` an MLP of
    ``q``; ``T`` quadratic with a known or learned SPD inverse mass, or an MLP."""

    V_net: eqx.nn.MLP
    T_net: eqx.nn.MLP | None
    L_mass: Float[Array, "d d"] | None
    M_inv: tuple | None = eqx.field(static=True)
    d: int = eqx.field(static=True)

    def __init__(self, d: int, spec: Separable, *, width: int, depth: int, activation: str,
                 key: PRNGKeyArray):
        if spec.kinetic not in ("quadratic", "learned"):
            raise ValueError(f"Separable: kinetic must be 'quadratic' or 'learned', got "
                             f"{spec.kinetic!r}")
        if spec.kinetic == "learned" and spec.mass is not None:
            raise ValueError("Separable: a known mass needs kinetic='quadratic'")
        kV, kT = jax.random.split(key)
        self.d = d
        self.V_net = parts.mlp(d, "scalar", width, depth, activation, kV)
        self.T_net = parts.mlp(d, "scalar", width, depth, activation, kT) \
            if spec.kinetic == "learned" else None
        M_inv = inverse_mass(spec.mass, d)
        self.M_inv = as_tuple(M_inv)
        self.L_mass = jnp.eye(d) if (spec.kinetic == "quadratic" and M_inv is None) else None

    def inverse_mass(self) -> Float[Array, "d d"] | None:
        """``M⁻¹`` (known, or learned ``LLᵀ + 10⁻⁶ I``); ``None`` for a learned ``T``."""
        if self.M_inv is not None:
            return jnp.asarray(self.M_inv)
        if self.L_mass is not None:
            return self.L_mass @ self.L_mass.T + 1e-6 * jnp.eye(self.d)
        return None

    def kinetic(self, p):
        Minv = self.inverse_mass()
        return self.T_net(p) if Minv is None else 0.5 * p @ Minv @ p

    def potential(self, q):
        return self.V_net(q)

    def __call__(self, x):
        return self.kinetic(x[self.d:]) + self.potential(x[: self.d])


def hamiltonian_part(hamiltonian, n: int, width: int, depth: int, act: str, key):
    """The energy part and its spec: an MLP of ``x`` (``None``), a
    [`Separable`][sphnn.nn.models.Separable] one, or a given module (``x → ()``; spec
    ``"custom"``)."""
    if hamiltonian is None:
        return parts.mlp(n, "scalar", width, depth, act, key), None
    if isinstance(hamiltonian, eqx.Module) and callable(hamiltonian):
        return hamiltonian, CUSTOM
    if isinstance(hamiltonian, dict):
        hamiltonian = Separable(**{k: v for k, v in hamiltonian.items() if k != "kind"})
    if not isinstance(hamiltonian, Separable):
        raise ValueError(f"hamiltonian must be None (an MLP of x), sphnn.nn.Separable(...) or "
                         f"a part module x → H(x), got {hamiltonian!r}")
    if n % 2:
        raise ValueError(f"a separable H(q, p) = T(p) + V(q) needs an even state_dim, got {n}")
    part = SeparableHamiltonian(n // 2, hamiltonian, width=width, depth=depth, activation=act,
                                key=key)
    return part, hamiltonian.spec()


def part_pattern(mask, shape, what: str, *, psd: bool = False) -> tuple | None:
    """A 0/1 sparsity pattern as a static tuple (``None``: no pattern).

    For ``R`` the pattern must itself be PSD (a union of full blocks, e.g.
    ``diag(0, 1)`` for damping on the momenta only), so that ``(LLᵀ) ∘ K`` stays
    PSD by the Schur product theorem."""
    if mask is None:
        return None
    K = np.asarray(mask, dtype=float)
    if K.shape != shape or not np.all((K == 0) | (K == 1)):
        raise ValueError(f"{what} must be a 0/1 pattern of shape {shape}, got "
                         f"{np.asarray(mask).tolist()}")
    if psd and (not np.array_equal(K, K.T) or np.linalg.eigvalsh(K).min() < -1e-9):
        raise ValueError(f"{what} must be symmetric and positive semi-definite (a union of full "
                         f"blocks such as [[0, 0], [0, 1]]) so that R stays PSD; got {K.tolist()}")
    return as_tuple(K)


def known_part(value, shape, what: str, *, psd: bool = False) -> tuple | None:
    if value is None:
        return None
    A = np.asarray(value, dtype=float)
    if A.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {A.shape}")
    if psd and (not np.allclose(A, A.T) or np.linalg.eigvalsh(A).min() < -1e-12):
        raise ValueError(f"{what} must be symmetric positive semi-definite, got {A.tolist()}")
    return as_tuple(A)


CUSTOM = "custom"  # the spec of a part the registry does not know (a user's module)


def part_spec(part, default, name: str):
    """The option string a built-in ``part`` stands for (``CUSTOM`` for a user's)."""
    if part is None:
        return default
    if type(part).__module__ == parts.__name__:
        return getattr(part, "spec", default)
    return CUSTOM


class LearnedModel(eqx.Module):
    """Common interface of the learned models (see the module docstring); abstract:
    every model is a final subclass that implements ``drift``."""

    config_json: str = eqx.field(static=True)

    def config(self) -> dict:
        """Constructor keyword arguments that rebuild this model's skeleton.

        A model assembled from parts of your own has none (a ``ValueError``
        names them): the registry's parts are rebuilt from their names, yours
        are not known to it."""
        cfg = json.loads(self.config_json)
        custom = sorted(k for k, v in cfg.items() if v == CUSTOM)
        if custom:
            raise ValueError(f"{type(self).__name__} holds part(s) of your own ({', '.join(custom)}"
                             f"): no configuration rebuilds them, so it cannot be saved as a "
                             f"checkpoint; serialise it with eqx.tree_serialise_leaves and "
                             f"rebuild the skeleton yourself")
        return cfg

    @property
    def is_stochastic(self) -> bool:
        return False

    @property
    def state_dim(self) -> int:
        return int(json.loads(self.config_json)["state_dim"])

    def n_params(self) -> int:
        """Number of trainable scalars."""
        return count_params(self)

    @abc.abstractmethod
    def drift(self, t, x):
        """The (Itô) vector field ``f_θ(t, x)`` the model predicts, ``(n,)``."""

    def diffusion(self, t, x):
        return None

    def __call__(self, t, x):
        return self.drift(t, x)


__all__ = ["CUSTOM", "LearnedModel", "Separable", "SeparableHamiltonian", "as_list",
           "count_params", "hamiltonian_part", "inverse_mass", "known_part", "model_key",
           "part_pattern", "part_spec"]
