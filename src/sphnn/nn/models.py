"""Learned models: port-Hamiltonian networks and their baselines.

Every model is an immutable ``eqx.Module`` with

- ``drift(t, x)``: the (Itô) vector field the model predicts, ``(n,)``;
- ``diffusion(t, x)``: its noise matrix ``Σ(x)`` ``(n, m)`` (``None`` for
  deterministic models);
- ``hamiltonian(x)``: the learned energy (``H ≡ 0`` for :class:`MLPField`);
- ``as_system()``: the model as a :class:`sphnn.PHS`, so that simulation, the
  energy ledger and the passivity checks apply to learned models unchanged;
- ``config()``: the constructor keyword arguments that rebuild its skeleton
  (what a checkpoint stores next to the leaves; no pickle).

Networks use smooth activations only (tanh, softplus, sin, silu): the Itô
correction and the generator need ``∇²H``, and a ReLU makes the learned vector
field discontinuous. Time inputs are divided by ``t_scale`` (the training
horizon), so ``F_θ`` sees ``t/T ∈ [0, 1]`` on the training window.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ..structure import PHS, canonical_J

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


def _mlp(in_size, out_size, width, depth, act, key, final_scale: float = 1.0):
    mlp = eqx.nn.MLP(in_size, out_size, width, depth, activation=activation(act), key=key)
    if final_scale != 1.0:
        last = mlp.layers[-1]
        mlp = eqx.tree_at(lambda m: (m.layers[-1].weight, m.layers[-1].bias), mlp,
                          (last.weight * final_scale, last.bias * final_scale))
    return mlp


def _key(key) -> PRNGKeyArray:
    return jax.random.key(0) if key is None else key


def _as_tuple(a) -> tuple | None:
    """A matrix as a nested tuple (hashable: known structure is static, not trained)."""
    if a is None:
        return None
    a = np.asarray(a, dtype=float)
    return tuple(tuple(float(v) for v in row) for row in a)


def _as_list(a) -> list | None:
    return None if a is None else [list(r) for r in a]


def _count(model) -> int:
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


def _inverse_mass(mass, d: int) -> np.ndarray | None:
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
    """``H(q, p) = T(p) + V(q)`` (see :class:`Separable`): ``V`` an MLP of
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
        self.V_net = _mlp(d, "scalar", width, depth, activation, kV)
        self.T_net = _mlp(d, "scalar", width, depth, activation, kT) \
            if spec.kinetic == "learned" else None
        M_inv = _inverse_mass(spec.mass, d)
        self.M_inv = _as_tuple(M_inv)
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


def _hamiltonian_part(hamiltonian, n: int, width: int, depth: int, act: str, key):
    """The energy network: an MLP of ``x`` (``None``) or a :class:`Separable` one."""
    if hamiltonian is None:
        return _mlp(n, "scalar", width, depth, act, key), None
    if isinstance(hamiltonian, dict):
        hamiltonian = Separable(**{k: v for k, v in hamiltonian.items() if k != "kind"})
    if not isinstance(hamiltonian, Separable):
        raise ValueError(f"hamiltonian must be None (an MLP of x) or sphnn.nn.Separable(...), "
                         f"got {hamiltonian!r}")
    if n % 2:
        raise ValueError(f"a separable H(q, p) = T(p) + V(q) needs an even state_dim, got {n}")
    part = SeparableHamiltonian(n // 2, hamiltonian, width=width, depth=depth, activation=act,
                                key=key)
    return part, hamiltonian.spec()


def _pattern(mask, shape, what: str, *, psd: bool = False) -> tuple | None:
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
    return _as_tuple(K)


def _known(value, shape, what: str, *, psd: bool = False) -> tuple | None:
    if value is None:
        return None
    A = np.asarray(value, dtype=float)
    if A.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {A.shape}")
    if psd and (not np.allclose(A, A.T) or np.linalg.eigvalsh(A).min() < -1e-12):
        raise ValueError(f"{what} must be symmetric positive semi-definite, got {A.tolist()}")
    return _as_tuple(A)


class LearnedModel(eqx.Module):
    """Common interface of the learned models (see the module docstring)."""

    config_json: str = eqx.field(static=True)

    def config(self) -> dict:
        """Constructor keyword arguments that rebuild this model's skeleton."""
        return json.loads(self.config_json)

    @property
    def is_stochastic(self) -> bool:
        return False

    @property
    def state_dim(self) -> int:
        return int(self.config()["state_dim"])

    def n_params(self) -> int:
        """Number of trainable scalars."""
        return _count(self)

    def diffusion(self, t, x):
        return None

    def __call__(self, t, x):
        return self.drift(t, x)


# --------------------------------------------------------------------- PHNN
class PHNN(LearnedModel):
    """Port-Hamiltonian neural network of Desai et al. (paper eq. ``mat``)::

        q̇ = ∂H_θ₁/∂p,     ṗ = −∂H_θ₁/∂q + N_θ₃ ∂H_θ₁/∂p + F_θ₂(t)

    with ``x = (q, p) ∈ R^{2d}``, ``H_θ₁`` an MLP (or, with
    ``hamiltonian=Separable(...)``, ``T(p) + V(q)`` with a known or learned
    mass), the damping ``N_θ₃`` a learned ``d × d`` matrix and the force
    ``F_θ₂`` an MLP of ``t / t_scale``.

    ``damping="dissipative"`` (default) constrains ``N = −L Lᵀ`` (negative
    semi-definite, so the model dissipates by construction); ``"free"`` learns
    ``N`` without constraint (Desai's original), ``None`` drops it.
    As a PHS (:meth:`as_system`): ``J = canonical_J(d)``,
    ``R = [[0, 0], [0, −N]]``, ``G = [0; I]`` and the default input
    ``u = F_θ₂(t)``.
    """

    H_net: eqx.nn.MLP | SeparableHamiltonian
    N_param: Float[Array, "d d"] | None
    F_net: eqx.nn.MLP | None
    d: int = eqx.field(static=True)
    damping_mode: str | None = eqx.field(static=True)
    t_scale: float = eqx.field(static=True)

    def __init__(self, state_dim: int = 2, *, width: int = 64, depth: int = 2,
                 activation: str = "tanh", damping: Literal["dissipative", "free"] | None =
                 "dissipative", force: bool = False, force_width: int = 32,
                 force_depth: int = 2, t_scale: float = 1.0, init_damping: float = 0.1,
                 hamiltonian: Separable | dict | None = None, key: PRNGKeyArray | None = None):
        if state_dim % 2:
            raise ValueError(f"PHNN needs x = (q, p) of even dimension, got state_dim={state_dim}")
        if damping not in ("dissipative", "free", None):
            raise ValueError(f"damping must be 'dissipative', 'free' or None, got {damping!r}")
        k1, k2 = jax.random.split(_key(key))
        d = state_dim // 2
        self.d = d
        self.H_net, H_spec = _hamiltonian_part(hamiltonian, state_dim, width, depth, activation,
                                               k1)
        self.damping_mode = damping
        if damping == "dissipative":
            self.N_param = math.sqrt(init_damping) * jnp.eye(d)
        elif damping == "free":
            self.N_param = -init_damping * jnp.eye(d)
        else:
            self.N_param = None
        self.F_net = (_mlp(1, d, force_width, force_depth, activation, k2, final_scale=0.1)
                      if force else None)
        self.t_scale = float(t_scale)
        self.config_json = json.dumps(dict(
            state_dim=state_dim, width=width, depth=depth, activation=activation,
            damping=damping, force=force, force_width=force_width, force_depth=force_depth,
            t_scale=float(t_scale), init_damping=init_damping, hamiltonian=H_spec))

    def hamiltonian(self, x: Float[Array, " n"]) -> Float[Array, ""]:
        """``H_θ₁(x)``."""
        return self.H_net(x)

    def damping(self) -> Float[Array, "d d"]:
        """``N_θ₃`` (``−LLᵀ`` for the dissipative option)."""
        if self.N_param is None:
            return jnp.zeros((self.d, self.d))
        if self.damping_mode == "dissipative":
            return -self.N_param @ self.N_param.T
        return self.N_param

    def force(self, t) -> Float[Array, " d"]:
        """``F_θ₂(t)`` (zero without a force network)."""
        if self.F_net is None:
            return jnp.zeros((self.d,))
        return self.F_net(jnp.reshape(jnp.asarray(t, float) / self.t_scale, (1,)))

    def drift(self, t, x: Float[Array, " n"]) -> Float[Array, " n"]:
        """Paper eq. ``mat``."""
        g = jax.grad(self.hamiltonian)(x)
        dHq, dHp = g[: self.d], g[self.d:]
        dp = -dHq + self.damping() @ dHp + self.force(t)
        return jnp.concatenate([dHp, dp])

    def _control(self, t, x):
        return self.force(t)

    def as_system(self, *, validate: bool = False) -> PHS:
        """The model as a PHS: ``J`` canonical, ``R = [[0, 0], [0, −N]]``,
        ``G = [0; I]``, default input ``u(t) = F_θ₂(t)``.

        With ``damping="free"`` the learned ``R`` need not be PSD (the model may
        inject energy); ``validate=True`` then raises on such a model."""
        d = self.d
        Z = jnp.zeros((d, d))
        R = jnp.block([[Z, Z], [Z, -self.damping()]])
        G = jnp.concatenate([Z, jnp.eye(d)], axis=0)
        return PHS(self.hamiltonian, canonical_J(d), R=R, G=G,
                   control=self._control if self.F_net is not None else None,
                   name="PHNN", params=dict(model="PHNN"), validate=validate)


# ---------------------------------------------------------------------- HNN
class HNN(LearnedModel):
    """Hamiltonian neural network (Greydanus et al.): ``ẋ = J ∇H_θ(x)`` with
    canonical ``J``; as a PHS it has no dissipation and no ports."""

    H_net: eqx.nn.MLP
    d: int = eqx.field(static=True)

    def __init__(self, state_dim: int = 2, *, width: int = 64, depth: int = 2,
                 activation: str = "tanh", key: PRNGKeyArray | None = None):
        if state_dim % 2:
            raise ValueError(f"HNN needs x = (q, p) of even dimension, got state_dim={state_dim}")
        self.d = state_dim // 2
        self.H_net = _mlp(state_dim, "scalar", width, depth, activation, _key(key))
        self.config_json = json.dumps(dict(state_dim=state_dim, width=width, depth=depth,
                                           activation=activation))

    def hamiltonian(self, x):
        return self.H_net(x)

    def drift(self, t, x):
        g = jax.grad(self.hamiltonian)(x)
        return jnp.concatenate([g[self.d:], -g[: self.d]])

    def as_system(self, *, validate: bool = False) -> PHS:
        """``PHS(H_θ, canonical_J(d))``."""
        return PHS(self.hamiltonian, canonical_J(self.d), name="HNN",
                   params=dict(model="HNN"), validate=validate)


# ----------------------------------------------------------------- MLPField
class MLPField(LearnedModel):
    """Black-box baseline ``ẋ = f_θ(t/t_scale, x)`` (``f_θ(x)`` when
    ``time_dependent=False``): no structure at all.

    :meth:`as_system` wraps it honestly as a PHS *without* structure:
    ``H ≡ 0``, ``J = 0`` and the field as the extra drift (autonomous) or as
    the default input through ``G = I`` (time-dependent). Energy-based
    diagnostics of that system are therefore vacuous (``H`` is zero)."""

    net: eqx.nn.MLP
    n: int = eqx.field(static=True)
    time_dependent: bool = eqx.field(static=True)
    t_scale: float = eqx.field(static=True)

    def __init__(self, state_dim: int = 2, *, width: int = 64, depth: int = 2,
                 activation: str = "tanh", time_dependent: bool = False, t_scale: float = 1.0,
                 key: PRNGKeyArray | None = None):
        self.n = state_dim
        self.time_dependent = bool(time_dependent)
        self.t_scale = float(t_scale)
        self.net = _mlp(state_dim + int(time_dependent), state_dim, width, depth, activation,
                        _key(key))
        self.config_json = json.dumps(dict(state_dim=state_dim, width=width, depth=depth,
                                           activation=activation,
                                           time_dependent=self.time_dependent,
                                           t_scale=self.t_scale))

    def hamiltonian(self, x):
        return jnp.zeros((), dtype=jnp.result_type(x))

    def drift(self, t, x):
        if self.time_dependent:
            tt = jnp.reshape(jnp.asarray(t, x.dtype) / self.t_scale, (1,))
            return self.net(jnp.concatenate([tt, x]))
        return self.net(x)

    def _field(self, x):
        return self.net(x)

    def _control(self, t, x):
        return self.drift(t, x)

    def as_system(self, *, validate: bool = False) -> PHS:
        """A structure-free PHS carrying the black-box field (see the class
        docstring)."""
        n = self.n
        zero_H = self.hamiltonian
        if self.time_dependent:
            return PHS(zero_H, jnp.zeros((n, n)), G=jnp.eye(n), control=self._control,
                       name="MLPField", params=dict(model="MLPField"), validate=validate)
        return PHS(zero_H, jnp.zeros((n, n)), extra_drift=self._field, name="MLPField",
                   params=dict(model="MLPField"), validate=validate)


# ------------------------------------------------------------ StochasticPHNN
class StochasticPHNN(LearnedModel):
    """Stochastic port-Hamiltonian network::

        dX = [(J − R_θ(X)) ∇H_θ(X) + G F_θ(t)] dt + Σ_θ(X) dW

    - ``H_θ``: an MLP of ``x``, or ``hamiltonian=Separable(...)``:
      ``T(p) + V(q)`` with a quadratic (known or learned mass) or learned
      kinetic part;
    - ``R_θ = L_θ L_θᵀ`` (symmetric PSD by construction), constant
      (``damping="constant"``) or state-dependent (``"state"``); what is known
      about it: ``R_mask`` a 0/1 PSD pattern ``K`` (``R_θ = (LLᵀ) ∘ K``, e.g.
      ``[[0, 0], [0, 1]]`` for friction on the momenta only) and ``R_known`` a
      known PSD part added to it (``damping=None, R_known=R``: ``R`` fully known);
    - ``J``: known (an array; canonical by default for even ``n``) or learned
      skew ``A − Aᵀ`` (``J="learned"``);
    - ``G``: known input port (default ``[0; I]``), with optional ``F_θ(t)``;
    - ``Σ̃_θ``: ``"diagonal"`` (``n`` columns) or ``"full"`` (``n × noise_dim``),
      constant or state-dependent (``state_dependent_noise=True``); known
      structure: ``noise_mask`` a 0/1 ``(n, noise_dim)`` sparsity pattern
      (``Σ̃_θ ∘ K``) and ``noise_known`` a known part added to it;
    - ``coisotropic=True``: ``Σ_θ = (I − ∇H∇Hᵀ/(‖∇H‖² + ε)) Σ̃_θ`` (paper eq.
      ``eq:coisotropy`` holds up to ``ε``: ``|∇Hᵀ Σ_θ| ≤ √ε |Σ̃_θ|/2``), read in
      the Stratonovich sense by default, so that ``dH = (−∇HᵀR∇H + yᵀu) dt`` on
      every path and the model is passive by construction. The Itô
      drift correction ``½ Σ_k (DΣ_k) Σ_k`` is computed by autodiff through
      :meth:`sphnn.PHS.drift`. ``convention="ito"`` reads the same Σ in the Itô
      sense: it is then energy-injecting at the rate ``½ tr(ΣΣᵀ∇²H)``.

    :meth:`drift` is the Itô drift (what the drift-diffusion loss matches to
    ``E[ΔX]/Δt``); :meth:`diffusion` is ``Σ_θ(x)``.
    """

    H_net: eqx.nn.MLP | SeparableHamiltonian
    L_param: Array | eqx.nn.MLP | None
    A_param: Array | None
    F_net: eqx.nn.MLP | None
    S_param: Array | eqx.nn.MLP
    R_pattern: tuple | None = eqx.field(static=True)
    R_fixed: tuple | None = eqx.field(static=True)
    S_pattern: tuple | None = eqx.field(static=True)
    S_fixed: tuple | None = eqx.field(static=True)
    n: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    J_known: tuple | None = eqx.field(static=True)
    G_known: tuple | None = eqx.field(static=True)
    damping_mode: str | None = eqx.field(static=True)
    noise_mode: str = eqx.field(static=True)
    state_noise: bool = eqx.field(static=True)
    coisotropic: bool = eqx.field(static=True)
    convention: str = eqx.field(static=True)
    eps: float = eqx.field(static=True)
    t_scale: float = eqx.field(static=True)

    def __init__(self, state_dim: int = 2, *, width: int = 64, depth: int = 2,
                 activation: str = "tanh",
                 J: Literal["canonical", "learned"] | list | None = "canonical",
                 G: list | Literal["default"] | None = "default",
                 damping: Literal["constant", "state"] | None = "constant",
                 force: bool = False, diffusion: Literal["diagonal", "full"] = "diagonal",
                 noise_dim: int | None = None, state_dependent_noise: bool = False,
                 coisotropic: bool = False, convention: str | None = None, eps: float = 1e-12,
                 init_noise: float = 0.1, init_damping: float = 0.1, t_scale: float = 1.0,
                 hamiltonian: Separable | dict | None = None, R_mask=None, R_known=None,
                 noise_mask=None, noise_known=None, stochastic_layers: bool = False,
                 key: PRNGKeyArray | None = None):
        n = int(state_dim)
        kH, kL, kA, kF, kS = jax.random.split(_key(key), 5)
        self.n = n
        self.H_net, H_spec = _hamiltonian_part(hamiltonian, n, width, depth, activation, kH)
        # J: known or learned skew
        if isinstance(J, str) and J == "canonical":
            if n % 2:
                raise ValueError(f"canonical J needs even state_dim, got {n}; pass J explicitly")
            self.J_known, self.A_param = _as_tuple(canonical_J(n // 2)), None
        elif isinstance(J, str) and J == "learned":
            self.J_known, self.A_param = None, 0.1 * jax.random.normal(kA, (n, n))
        elif J is None:
            self.J_known, self.A_param = _as_tuple(np.zeros((n, n))), None
        else:
            Jm = np.asarray(J, dtype=float)
            if Jm.shape != (n, n) or np.max(np.abs(Jm + Jm.T)) > 1e-12:
                raise ValueError(f"J must be a skew-symmetric ({n}, {n}) matrix")
            self.J_known, self.A_param = _as_tuple(Jm), None
        # G: known input port
        if isinstance(G, str) and G == "default":
            G = np.concatenate([np.zeros((n // 2, n // 2)), np.eye(n // 2)]) if n % 2 == 0 \
                else None
        if G is not None:
            Gm = np.asarray(G, dtype=float)
            if Gm.ndim != 2 or Gm.shape[0] != n:
                raise ValueError(f"G must have shape ({n}, m_u), got {Gm.shape}")
            self.G_known = _as_tuple(Gm)
        else:
            self.G_known = None
        if force and self.G_known is None:
            raise ValueError("force=True needs an input port G")
        m_u = 0 if self.G_known is None else len(self.G_known[0])
        self.F_net = _mlp(1, m_u, 32, 2, activation, kF, final_scale=0.1) if force else None
        # R = L Lᵀ
        if damping not in ("constant", "state", None):
            raise ValueError(f"damping must be 'constant', 'state' or None, got {damping!r}")
        self.damping_mode = damping
        if damping == "constant":
            self.L_param = math.sqrt(init_damping) * jnp.eye(n)
        elif damping == "state":
            self.L_param = _mlp(n, n * n, width, 1, activation, kL, final_scale=0.1)
        else:
            self.L_param = None
        # Σ̃
        if diffusion not in ("diagonal", "full"):
            raise ValueError(f"diffusion must be 'diagonal' or 'full', got {diffusion!r}")
        self.noise_mode = diffusion
        m = n if diffusion == "diagonal" else int(noise_dim or n)
        if diffusion == "diagonal" and noise_dim not in (None, n):
            raise ValueError(f"a diagonal Σ has noise_dim = state_dim = {n}, got {noise_dim}")
        self.m = m
        self.R_pattern = _pattern(R_mask, (n, n), "R_mask", psd=True)
        self.R_fixed = _known(R_known, (n, n), "R_known", psd=True)
        self.S_pattern = _pattern(noise_mask, (n, m), "noise_mask")
        self.S_fixed = _known(noise_known, (n, m), "noise_known")
        self.state_noise = bool(state_dependent_noise)
        size = n if diffusion == "diagonal" else n * m
        if state_dependent_noise:
            net = _mlp(n, size, width, 1, activation, kS, final_scale=0.01)
            bias = (jnp.full((size,), init_noise) if diffusion == "diagonal"
                    else (init_noise * jnp.eye(n, m)).ravel())
            self.S_param = eqx.tree_at(lambda mm: mm.layers[-1].bias, net, bias)
        else:
            self.S_param = (jnp.full((n,), init_noise) if diffusion == "diagonal"
                            else init_noise * jnp.eye(n, m))
        if stochastic_layers:  # SE-SNN layers for the H_θ and Σ_θ networks (Appendix A)
            from .stochastic_layers import se_snn_networks

            self.H_net, self.S_param = se_snn_networks(
                self.H_net, self.S_param, n=n, width=width, depth=depth,
                activation=_ACTIVATIONS[activation], key=kH)
        self.coisotropic = bool(coisotropic)
        if convention is None:
            convention = "stratonovich" if coisotropic else "ito"
        if convention not in ("ito", "stratonovich"):
            raise ValueError(f"convention must be 'ito' or 'stratonovich', got {convention!r}")
        self.convention = convention
        self.eps = float(eps)
        self.t_scale = float(t_scale)
        self.config_json = json.dumps(dict(
            state_dim=n, width=width, depth=depth, activation=activation,
            J=J if isinstance(J, str) or J is None else _as_list(self.J_known),
            G=_as_list(self.G_known), damping=damping, force=force, diffusion=diffusion,
            noise_dim=m, state_dependent_noise=self.state_noise, coisotropic=self.coisotropic,
            convention=convention, eps=self.eps, init_noise=init_noise,
            init_damping=init_damping, t_scale=self.t_scale, hamiltonian=H_spec,
            R_mask=_as_list(self.R_pattern), R_known=_as_list(self.R_fixed),
            noise_mask=_as_list(self.S_pattern), noise_known=_as_list(self.S_fixed),
            stochastic_layers=bool(stochastic_layers)))

    @property
    def is_stochastic(self) -> bool:
        return True

    # ------------------------------------------------------------ pieces
    def hamiltonian(self, x):
        """``H_θ(x)``."""
        return self.H_net(x)

    def J_matrix(self) -> Float[Array, "n n"]:
        """Known ``J`` or learned ``A − Aᵀ``."""
        if self.A_param is not None:
            return self.A_param - self.A_param.T
        return jnp.asarray(self.J_known)

    def G_matrix(self):
        return None if self.G_known is None else jnp.asarray(self.G_known)

    def R_matrix(self, x=None) -> Float[Array, "n n"]:
        """``R_θ(x) = (L_θ(x) L_θ(x)ᵀ) ∘ K + R_known`` (symmetric PSD; ``K`` the
        ``R_mask`` pattern, all ones by default)."""
        R = jnp.zeros((self.n, self.n))
        if self.L_param is not None:
            if self.damping_mode == "state":
                L = jnp.reshape(self.L_param(x), (self.n, self.n))
            else:
                L = self.L_param
            R = L @ L.T
            if self.R_pattern is not None:
                R = R * jnp.asarray(self.R_pattern)
        if self.R_fixed is not None:
            R = R + jnp.asarray(self.R_fixed)
        return R

    def force(self, t):
        if self.F_net is None:
            return jnp.zeros((0 if self.G_known is None else len(self.G_known[0]),))
        return self.F_net(jnp.reshape(jnp.asarray(t, float) / self.t_scale, (1,)))

    def raw_noise(self, x) -> Float[Array, "n m"]:
        """``Σ̃_θ(x)`` before the coisotropic projection."""
        s = self.S_param(x) if self.state_noise else self.S_param
        if self.noise_mode == "diagonal":
            S = jnp.diag(jnp.reshape(s, (self.n,)))
        else:
            S = jnp.reshape(s, (self.n, self.m))
        if self.S_pattern is not None:
            S = S * jnp.asarray(self.S_pattern)
        if self.S_fixed is not None:
            S = S + jnp.asarray(self.S_fixed)
        return S

    def noise(self, x) -> Float[Array, "n m"]:
        """``Σ_θ(x)``: ``Σ̃_θ`` or its projection ``(I − ĝĝᵀ)Σ̃_θ`` with
        ``ĝĝᵀ = ∇H∇Hᵀ/(‖∇H‖² + ε)``."""
        S = self.raw_noise(x)
        if not self.coisotropic:
            return S
        g = jax.grad(self.hamiltonian)(x)
        return S - jnp.outer(g, g @ S) / (g @ g + self.eps)

    def _control(self, t, x):
        return self.force(t)

    # ------------------------------------------------------------ system
    def as_system(self, *, validate: bool = False) -> PHS:
        """The model as a :class:`sphnn.PHS`: ``R`` and ``Σ`` are the model's
        bound methods (so the parameters stay leaves of the system's pytree),
        ``convention`` as configured (Stratonovich for the coisotropic model)."""
        R = None
        if self.L_param is not None or self.R_fixed is not None:
            R = self.R_matrix if self.damping_mode == "state" else self.R_matrix()
        constant_noise = not (self.state_noise or self.coisotropic)
        noise = self.raw_noise(None) if constant_noise else self.noise
        return PHS(
            self.hamiltonian, self.J_matrix(), R=R, G=self.G_matrix(), noise=noise,
            convention=self.convention, control=self._control if self.F_net is not None else None,
            state_dim=self.n, name="StochasticPHNN", params=dict(model="StochasticPHNN"),
            validate=validate,
        )

    def drift(self, t, x):
        """The Itô drift ``(J − R)∇H + G F(t) (+ ½ Σ_k (DΣ_k)Σ_k`` when Σ is read
        in the Stratonovich sense)."""
        return self.as_system().drift(t, x)

    def diffusion(self, t, x) -> Float[Array, "n m"]:
        """``Σ_θ(x)``."""
        return self.noise(x)


MODELS: dict[str, type[LearnedModel]] = {
    "PHNN": PHNN, "StochasticPHNN": StochasticPHNN, "HNN": HNN, "MLPField": MLPField,
}

__all__ = ["HNN", "MLPField", "MODELS", "PHNN", "LearnedModel", "Separable",
           "SeparableHamiltonian", "StochasticPHNN", "activation"]
