"""[`StochasticPHNN`][sphnn.nn.models.StochasticPHNN]: the stochastic port-Hamiltonian
network (learned ``H_θ``, ``J``, ``R_θ``, ``G`` and ``Σ_θ``), re-exported by
[`sphnn.nn.models`][sphnn.nn.models].
"""

from __future__ import annotations

import json
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ..structure import PHS
from . import parts
from .model_base import (
    CUSTOM,
    LearnedModel,
    Separable,
    as_list,
    hamiltonian_part,
    known_part,
    model_key,
    part_pattern,
    part_spec,
)
from .parts import activation as activation_fn
from .parts import as_tuple
from .registry import part as _registered_part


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
      (47) holds up to ``ε``: ``|∇Hᵀ Σ_θ| ≤ √ε |Σ̃_θ|/2``), read in
      the Stratonovich sense by default, so that ``dH = (−∇HᵀR∇H + yᵀu) dt`` on
      every path and the model is passive by construction. The Itô
      drift correction ``½ Σ_k (DΣ_k) Σ_k`` is computed by autodiff through
      [`sphnn.PHS.drift`][sphnn.PHS.drift]. ``convention="ito"`` reads the same Σ in the Itô
      sense: it is then energy-injecting at the rate ``½ tr(ΣΣᵀ∇²H)``.

    Assembled from parts (`sphnn.nn.parts`), each given as a module or
    named by the option strings above (turned into parts here, once, through
    `sphnn.nn.registry.PARTS`): ``hamiltonian=`` (``H_θ``),
    ``structure=`` (``J``: `KnownStructure`,
    `LearnedStructure`), ``dissipation=`` (``R_θ``:
    `ConstantDissipation`,
    `StateDissipation`,
    `KnownDissipation`), ``forcing=`` (``F_θ``) and
    ``noise=`` (``Σ̃_θ``: `DiagonalNoise`,
    `FullNoise`). A part given as a module wins over the
    options of its family.

    `drift` is the Itô drift (what the drift-diffusion loss matches to
    ``E[ΔX]/Δt``); `diffusion` is ``Σ_θ(x)``.
    """

    H_net: eqx.Module
    dissipation: eqx.Module | None
    structure: eqx.Module
    forcing: eqx.Module | None
    sigma: eqx.Module
    n: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    G_known: tuple | None = eqx.field(static=True)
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
                 hamiltonian: Separable | dict | eqx.Module | None = None, R_mask=None,
                 R_known=None, noise_mask=None, noise_known=None, stochastic_layers: bool = False,
                 structure: eqx.Module | None = None, dissipation: eqx.Module | None = None,
                 forcing: eqx.Module | bool | None = None, noise: eqx.Module | None = None,
                 key: PRNGKeyArray | None = None):
        n = int(state_dim)
        kH, kL, kA, kF, kS = jax.random.split(model_key(key), 5)
        self.n = n
        self.t_scale = float(t_scale)
        self.H_net, H_spec = hamiltonian_part(hamiltonian, n, width, depth, activation, kH)
        # J: known or learned skew
        given_structure = structure is not None
        if structure is None:
            if isinstance(J, str):
                structure = _registered_part("structure", J, n, key=kA)
            elif J is None:
                structure = parts.KnownStructure(as_tuple(np.zeros((n, n))))
            else:
                Jm = np.asarray(J, dtype=float)
                if Jm.shape != (n, n) or np.max(np.abs(Jm + Jm.T)) > 1e-12:
                    raise ValueError(f"J must be a skew-symmetric ({n}, {n}) matrix")
                structure = parts.KnownStructure(as_tuple(Jm))
        self.structure = structure
        # G: known input port
        if isinstance(G, str) and G == "default":
            G = np.concatenate([np.zeros((n // 2, n // 2)), np.eye(n // 2)]) if n % 2 == 0 \
                else None
        if G is not None:
            Gm = np.asarray(G, dtype=float)
            if Gm.ndim != 2 or Gm.shape[0] != n:
                raise ValueError(f"G must have shape ({n}, m_u), got {Gm.shape}")
            self.G_known = as_tuple(Gm)
        else:
            self.G_known = None
        if isinstance(forcing, bool):
            force, forcing = forcing, None
        force = bool(force) or forcing is not None
        if force and self.G_known is None:
            raise ValueError("force=True needs an input port G")
        m_u = 0 if self.G_known is None else len(self.G_known[0])
        if forcing is None and force:
            forcing = parts.forcing(m_u, act=activation, t_scale=t_scale, key=kF)
        self.forcing = forcing
        # R = L Lᵀ (∘ K, + R_known)
        if damping not in ("constant", "state", None):
            raise ValueError(f"damping must be 'constant', 'state' or None, got {damping!r}")
        R_pattern = part_pattern(R_mask, (n, n), "R_mask", psd=True)
        R_fixed = known_part(R_known, (n, n), "R_known", psd=True)
        if dissipation is None:
            if damping is not None:
                dissipation = _registered_part("dissipation", damping, n, init=init_damping,
                                               width=width, act=activation, key=kL,
                                               pattern=R_pattern, known=R_fixed)
            elif R_fixed is not None:
                dissipation = parts.KnownDissipation(R_fixed)
        self.dissipation = dissipation
        # Σ̃
        if noise is None:
            if diffusion not in ("diagonal", "full"):
                raise ValueError(f"diffusion must be 'diagonal' or 'full', got {diffusion!r}")
            m = n if diffusion == "diagonal" else int(noise_dim or n)
            if diffusion == "diagonal" and noise_dim not in (None, n):
                raise ValueError(f"a diagonal Σ has noise_dim = state_dim = {n}, got {noise_dim}")
            noise = _registered_part(
                "noise", diffusion, n, m=m, init=init_noise,
                state_dependent=bool(state_dependent_noise), width=width, act=activation, key=kS,
                pattern=part_pattern(noise_mask, (n, m), "noise_mask"),
                known=known_part(noise_known, (n, m), "noise_known"))
        self.m = int(jax.eval_shape(noise, jnp.zeros((n,))).shape[-1])
        if stochastic_layers:  # SE-SNN layers for the H_θ and Σ_θ networks (Appendix A)
            from .stochastic_layers import se_snn_networks

            H_net, S = se_snn_networks(
                self.H_net, noise.S, n=n, width=width, depth=depth,
                activation=activation_fn(activation), key=kH)
            self.H_net = H_net
            noise = eqx.tree_at(lambda p: p.S, noise, S)
        self.sigma = noise
        self.coisotropic = bool(coisotropic)
        if convention is None:
            convention = "stratonovich" if coisotropic else "ito"
        if convention not in ("ito", "stratonovich"):
            raise ValueError(f"convention must be 'ito' or 'stratonovich', got {convention!r}")
        self.convention = convention
        self.eps = float(eps)
        diss, sig = self.dissipation, self.sigma
        if given_structure:
            J_spec = {"known": as_list(getattr(structure, "J", None)), "learned": "learned"}.get(
                part_spec(structure, None, "structure"), CUSTOM)
        else:
            J_spec = J if isinstance(J, str) or J is None else as_list(structure.J)
        self.config_json = json.dumps(dict(
            state_dim=n, width=width, depth=depth, activation=activation,
            J=J_spec, G=as_list(self.G_known),
            damping=part_spec(diss, None, "dissipation"), force=self.forcing is not None,
            diffusion=part_spec(sig, None, "noise"), noise_dim=self.m,
            state_dependent_noise=bool(getattr(sig, "state_dependent", False)),
            coisotropic=self.coisotropic, convention=convention, eps=self.eps,
            init_noise=init_noise, init_damping=init_damping, t_scale=self.t_scale,
            hamiltonian=H_spec,
            R_mask=as_list(getattr(diss, "pattern", None)),
            R_known=as_list(getattr(diss, "known", None)),
            noise_mask=as_list(getattr(sig, "pattern", None)),
            noise_known=as_list(getattr(sig, "known", None)),
            stochastic_layers=bool(stochastic_layers),
            **({"forcing": CUSTOM} if part_spec(self.forcing, None, "") == CUSTOM else {})))

    @property
    def is_stochastic(self) -> bool:
        return True

    # Names of the leaves before the parts (checkpoints and user code keep them).
    @property
    def L_param(self):
        d = self.dissipation
        return getattr(d, "L", None) if not isinstance(d, parts.StateDissipation) else d.net

    @property
    def A_param(self):
        return getattr(self.structure, "A", None)

    @property
    def F_net(self):
        return None if self.forcing is None else getattr(self.forcing, "net", self.forcing)

    @property
    def S_param(self):
        return getattr(self.sigma, "S", None)

    @property
    def J_known(self) -> tuple | None:
        return getattr(self.structure, "J", None)

    @property
    def damping_mode(self) -> str | None:
        return part_spec(self.dissipation, None, "dissipation")

    @property
    def noise_mode(self) -> str:
        return part_spec(self.sigma, None, "noise")

    @property
    def state_noise(self) -> bool:
        return bool(getattr(self.sigma, "state_dependent", True))

    # ------------------------------------------------------------ pieces
    def hamiltonian(self, x):
        """``H_θ(x)``."""
        return self.H_net(x)

    def J_matrix(self) -> Float[Array, "n n"]:
        """Known ``J`` or learned ``A − Aᵀ``."""
        return self.structure()

    def G_matrix(self):
        return None if self.G_known is None else jnp.asarray(self.G_known)

    def R_matrix(self, x=None) -> Float[Array, "n n"]:
        """``R_θ(x) = (L_θ(x) L_θ(x)ᵀ) ∘ K + R_known`` (symmetric PSD; ``K`` the
        ``R_mask`` pattern, all ones by default)."""
        if self.dissipation is None:
            return jnp.zeros((self.n, self.n))
        return self.dissipation(x)

    def force(self, t):
        if self.forcing is None:
            return jnp.zeros((0 if self.G_known is None else len(self.G_known[0]),))
        return self.forcing(t)

    def raw_noise(self, x) -> Float[Array, "n m"]:
        """``Σ̃_θ(x)`` before the coisotropic projection."""
        return self.sigma(x)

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
        """The model as a [`sphnn.PHS`][sphnn.PHS]: ``R`` and ``Σ`` are the model's
        bound methods (so the parameters stay leaves of the system's pytree),
        ``convention`` as configured (Stratonovich for the coisotropic model)."""
        R = None
        if self.dissipation is not None:
            R = self.R_matrix if getattr(self.dissipation, "state_dependent", True) \
                else self.R_matrix()
        constant_noise = not (self.state_noise or self.coisotropic)
        noise = self.raw_noise(None) if constant_noise else self.noise
        return PHS(
            self.hamiltonian, self.J_matrix(), R=R, G=self.G_matrix(), noise=noise,
            convention=self.convention,
            control=self._control if self.forcing is not None else None,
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


__all__ = ["StochasticPHNN"]
