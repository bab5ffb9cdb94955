"""Learned models: port-Hamiltonian networks and their baselines.

Every model is an immutable ``eqx.Module`` with

- ``drift(t, x)``: the (Itô) vector field the model predicts, ``(n,)``;
- ``diffusion(t, x)``: its noise matrix ``Σ(x)`` ``(n, m)`` (``None`` for
  deterministic models);
- ``hamiltonian(x)``: the learned energy (``H ≡ 0`` for [`MLPField`][sphnn.nn.models.MLPField]);
- ``as_system()``: the model as a [`sphnn.PHS`][sphnn.PHS], so that simulation, the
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
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, PRNGKeyArray

from ..structure import PHS, canonical_J
from . import parts
from .model_base import (
    CUSTOM,
    LearnedModel,
    Separable,
    SeparableHamiltonian,
    hamiltonian_part,
    model_key,
    part_spec,
)
from .parts import activation
from .registry import MODELS  # one table of model names (checkpoints, CLI, API)
from .registry import part as _registered_part
from .stochastic_phnn import StochasticPHNN


# --------------------------------------------------------------------- PHNN
class PHNN(LearnedModel):
    """Port-Hamiltonian neural network of Desai et al. (arXiv 2509.06674, eq. (40))::

        q̇ = ∂H_θ₁/∂p,     ṗ = −∂H_θ₁/∂q + N_θ₃ ∂H_θ₁/∂p + F_θ₂(t)

    with ``x = (q, p) ∈ R^{2d}``, assembled from three parts
    (`sphnn.nn.parts`):

    - ``hamiltonian``: ``H_θ₁``, an MLP (``None``), ``Separable(...)``
      (``T(p) + V(q)`` with a known or learned mass) or a module of your own;
    - ``dissipation``: the damping ``N_θ₃``, a `NegativeDamping`
      (``N = −L Lᵀ``, negative semi-definite: the model dissipates by
      construction; ``damping="dissipative"``, the default), a
      `FreeDamping` (``damping="free"``, Desai's
      original) or none (``damping=None``);
    - ``forcing``: ``F_θ₂``, a `Forcing` (an MLP of
      ``t / t_scale``; ``force=True`` builds one) or none.

    The option strings name parts of `sphnn.nn.registry.PARTS` and are
    turned into parts here, once. As a PHS (`as_system`):
    ``J = canonical_J(d)``, ``R = [[0, 0], [0, −N]]``, ``G = [0; I]`` and the
    default input ``u = F_θ₂(t)``.
    """

    H_net: eqx.Module
    dissipation: parts.NegativeDamping | parts.FreeDamping | None
    forcing: parts.Forcing | None
    d: int = eqx.field(static=True)
    t_scale: float = eqx.field(static=True)

    def __init__(self, state_dim: int = 2, *, width: int = 64, depth: int = 2,
                 activation: str = "tanh", damping: Literal["dissipative", "free"] | None =
                 "dissipative", force: bool = False, force_width: int = 32,
                 force_depth: int = 2, t_scale: float = 1.0, init_damping: float = 0.1,
                 hamiltonian: Separable | dict | eqx.Module | None = None,
                 dissipation: eqx.Module | None = None, forcing: eqx.Module | bool | None = None,
                 key: PRNGKeyArray | None = None):
        if state_dim % 2:
            raise ValueError(f"PHNN needs x = (q, p) of even dimension, got state_dim={state_dim}")
        if damping not in ("dissipative", "free", None):
            raise ValueError(f"damping must be 'dissipative', 'free' or None, got {damping!r}")
        k1, k2 = jax.random.split(model_key(key))
        d = state_dim // 2
        self.d = d
        self.t_scale = float(t_scale)
        self.H_net, H_spec = hamiltonian_part(hamiltonian, state_dim, width, depth, activation,
                                               k1)
        if dissipation is None and damping is not None:
            dissipation = _registered_part("damping", damping, d, init=init_damping)
        self.dissipation = dissipation
        if isinstance(forcing, bool):
            force, forcing = forcing, None
        if forcing is None and force:
            forcing = parts.forcing(d, width=force_width, depth=force_depth, act=activation,
                                    t_scale=t_scale, key=k2)
        self.forcing = forcing
        self.config_json = json.dumps(dict(
            state_dim=state_dim, width=width, depth=depth, activation=activation,
            damping=part_spec(dissipation, None, "dissipation"), force=forcing is not None,
            force_width=force_width, force_depth=force_depth, t_scale=float(t_scale),
            init_damping=init_damping, hamiltonian=H_spec,
            **({"forcing": CUSTOM} if part_spec(forcing, None, "forcing") == CUSTOM else {})))

    # Names of the leaves before the parts (checkpoints and user code keep them).
    @property
    def N_param(self):
        return None if self.dissipation is None else jax.tree_util.tree_leaves(
            self.dissipation)[0]

    @property
    def F_net(self):
        return None if self.forcing is None else getattr(self.forcing, "net", self.forcing)

    @property
    def damping_mode(self) -> str | None:
        return part_spec(self.dissipation, None, "dissipation")

    def hamiltonian(self, x: Float[Array, " n"]) -> Float[Array, ""]:
        """``H_θ₁(x)``."""
        return self.H_net(x)

    def damping(self) -> Float[Array, "d d"]:
        """``N_θ₃`` (``−LLᵀ`` for the dissipative part)."""
        if self.dissipation is None:
            return jnp.zeros((self.d, self.d))
        return self.dissipation()

    def force(self, t) -> Float[Array, " d"]:
        """``F_θ₂(t)`` (zero without a forcing part)."""
        if self.forcing is None:
            return jnp.zeros((self.d,))
        return self.forcing(t)

    def drift(self, t, x: Float[Array, " n"]) -> Float[Array, " n"]:
        """Paper eq. (40)."""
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
                   control=self._control if self.forcing is not None else None,
                   name="PHNN", params=dict(model="PHNN"), validate=validate)


class NoisyPHNN(LearnedModel):
    """The paper's stochastic pHNN for ``L_DDpHNN`` (arXiv 2509.06674, eq. (40)
    with additive noise): a [`PHNN`][sphnn.nn.models.PHNN] (its energy, damping and force parts)
    and a learned constant diagonal noise ``Σ = diag(s)``::

        dX = f_PHNN(t, X) dt + diag(s) dW

    With a free damping ``N`` the model's ``R`` need not be PSD (as the
    paper's); its drift is the PHNN's (additive noise: no Itô correction)."""

    phnn: PHNN
    s: Float[Array, " n"]

    def __init__(self, phnn: PHNN | dict | None = None, init_noise: float = 0.1, *,
                 key: PRNGKeyArray | None = None):
        if phnn is None or isinstance(phnn, dict):
            phnn = PHNN(**(phnn or {}), key=key)
        self.phnn = phnn
        self.s = jnp.full((2 * phnn.d,), init_noise)
        self.config_json = json.dumps(dict(phnn=phnn.config(), init_noise=init_noise))

    @property
    def is_stochastic(self) -> bool:
        return True

    @property
    def state_dim(self) -> int:
        return 2 * self.phnn.d

    def hamiltonian(self, x):
        return self.phnn.hamiltonian(x)

    def drift(self, t, x):
        return self.phnn.drift(t, x)

    def diffusion(self, t, x):
        return jnp.diag(self.s)

    def as_system(self, *, validate: bool = False) -> PHS:
        """The PHNN's system with the noise ``diag(s)`` (no default input)."""
        d = self.phnn.d
        Z = jnp.zeros((d, d))
        R = jnp.block([[Z, Z], [Z, -self.phnn.damping()]])  # need not be PSD (free N)
        return PHS(self.hamiltonian, canonical_J(d), R=R,
                   G=jnp.concatenate([Z, jnp.eye(d)], axis=0), noise=jnp.diag(self.s),
                   name="NoisyPHNN", params=dict(model="NoisyPHNN"), validate=validate)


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
        self.H_net = parts.mlp(state_dim, "scalar", width, depth, activation, model_key(key))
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

    `as_system` wraps it honestly as a PHS *without* structure:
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
        self.net = parts.mlp(state_dim + int(time_dependent), state_dim, width, depth, activation,
                        model_key(key))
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


__all__ = ["HNN", "MLPField", "MODELS", "PHNN", "LearnedModel", "NoisyPHNN", "Separable",
           "SeparableHamiltonian", "StochasticPHNN", "activation"]
