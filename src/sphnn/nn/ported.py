"""Port-Hamiltonian networks with input ports, and networks of learned parts.

A learned *part* with a port (arXiv 2509.06674, eq. (2.1) with the control
term; the paper's eqs. (33)/(49))::

    dX = [(J − R_θ(X)) ∇H_θ(X) + G u] dt + Σ_θ(X) dW,       y = Gᵀ ∇H_θ(X)

is [`PortedPHNN`][sphnn.nn.ported.PortedPHNN]: the energy, damping and (for the stochastic variant)
noise networks of [`PHNN`][sphnn.nn.PHNN] / [`StochasticPHNN`][sphnn.nn.StochasticPHNN]
(composed, not re-implemented), plus an input port ``G`` that is known (an
``(n, m)`` array, or ``[0; I]`` for ``x = (q, p)``) or learned as a free
constant matrix ``G_θ ∈ R^{n×m}`` (``G="learned"``, initialised at ``[0; I]``
when ``m = n/2``). Its drift takes the recorded input, ``f_θ(t, x, u)``: the
losses [`qp_loss`][sphnn.nn.qp_loss], [`drift_diffusion_loss`][sphnn.nn.drift_diffusion_loss] and
[`gaussian_nll_loss`][sphnn.nn.gaussian_nll_loss] read ``u`` from the batch. Its
[`PortedPHNN.as_system`][sphnn.nn.ported.PortedPHNN.as_system] is a [`sphnn.PHS`][sphnn.PHS] with
that ``G`` and the output ``y = Gᵀ∇H_θ``, so [`sphnn.interconnect`][sphnn.interconnect.interconnect]
composes learned parts as it does hand-written ones; ``sphnn.replicate(model.as_system(), N)`` makes
``N`` weight-tied copies (one vectorised group, matrix-free beyond 64
states).

Passivity by construction: ``J − Jᵀ = 0``, ``R_θ = L Lᵀ ⪰ 0`` and a power-
preserving coupling give a composite whose deterministic part satisfies
``dH/dt = −∇HᵀR∇H + yᵀv ≤ yᵀv``; with ``coisotropic=True`` (noise tangent to
the level sets of ``H_θ``, read in the Stratonovich sense) every part, and so
the composite, is also mean-square passive (``check_passivity(kind="msp")``).

[`spring_network`][sphnn.nn.ported.spring_network] closes ``N`` copies of a part with ``N`` (ring)
or ``N − 1`` (chain) linear springs between neighbouring ports, and
[`NetworkModel`][sphnn.nn.ported.NetworkModel] is one weight-tied part learned from trajectories of
a whole network (when the parts cannot be measured alone).
"""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ..interconnect import damper, gyrator, interconnect, replicate, spring
from ..schemes.explicit import rk4_step
from ..structure import PHS, AbstractExplicitPHS
from .losses import Loss
from .models import PHNN, LearnedModel, StochasticPHNN
from .parts import mlp


class MechanicalEnergy(eqx.Module):
    """A mechanical part's energy, quadratic with a learned correction::

        H_θ(q, p) = ½ pᵀM_θ⁻¹p + ½ qᵀK_θq + V_θ(q),   M_θ⁻¹ = L_M L_Mᵀ + εI,  K_θ = L_K L_Kᵀ

    (learned inverse mass and stiffness, both SPD, starting at ``M = mass·I``
    and ``K = stiffness·I``; ``V_θ`` an MLP of ``q`` whose last layer starts at
    ``0.1×`` its default scale). Pass it as
    ``PortedPHNN(..., energy="mechanical", energy_options={...})``.

    ``correction``: ``"mlp"`` (``V_θ`` the MLP) or ``"none"`` (``V_θ = 0``: a
    linear part, four parameters ``M_θ, K_θ`` and the core's damping and noise).

    Why: a tanh MLP is bounded, so a plain MLP potential can only imitate the
    ``½kq²`` of a linear spring over the range of the data, with errors of a
    few per cent of the force that neither more data nor more steps remove
    (measured on the ``compositional`` experiment's oscillator: ``V′(q) − kq``
    wobbles by ±0.05 at 64 or 256 trajectories and 1500 or 4000 steps) and
    that a network of the parts integrates into a biased mean. The quadratic
    terms carry the linear part exactly (a parametric, statistically
    efficient estimate), the MLP only what is left. The MLP's own degrees of
    freedom are pinned by the data only to their sampling error: on that
    oscillator (128 excited trajectories over [0, 20], σ = 0.3) the fitted
    correction carries a force offset of −0.006 to −0.008 at ``q = 0``
    (about σ/√T of the data) and, started at ``M = K = 0.5``, shares the stiffness with
    ``K_θ`` (``K_θ`` 0.89, force error up to 0.011); with ``"none"``
    ``K_θ`` = 0.993. Use ``"none"`` where the part is known to be linear."""

    L_mass: Float[Array, "d d"]
    L_stiff: Float[Array, "d d"]
    V_net: eqx.nn.MLP
    d: int = eqx.field(static=True)
    correction: str = eqx.field(static=True)

    def __init__(self, d: int = 1, *, width: int = 16, depth: int = 2, activation: str = "tanh",
                 mass: float = 1.0, stiffness: float = 1.0, correction: str = "mlp",
                 key: PRNGKeyArray):
        if correction not in CORRECTIONS:
            raise ValueError(f"correction must be one of {CORRECTIONS}, got {correction!r}")
        for name, v in (("mass", mass), ("stiffness", stiffness)):
            if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
                raise ValueError(f"{name} (the starting value) must be a positive number, "
                                 f"got {v!r}")
        self.d = int(d)
        self.correction = correction
        self.L_mass = jnp.eye(self.d) / np.sqrt(float(mass))
        self.L_stiff = jnp.eye(self.d) * np.sqrt(float(stiffness))
        self.V_net = mlp(self.d, "scalar", width, depth, activation, key, final_scale=0.1)

    def inverse_mass(self) -> Float[Array, "d d"]:
        return self.L_mass @ self.L_mass.T + 1e-6 * jnp.eye(self.d)

    def stiffness(self) -> Float[Array, "d d"]:
        return self.L_stiff @ self.L_stiff.T

    def correction_potential(self, q):
        """``V_θ(q)`` (see ``correction``)."""
        if self.correction == "none":
            return jnp.zeros((), dtype=jnp.result_type(q))
        return self.V_net(q)

    def potential(self, q):
        return 0.5 * q @ self.stiffness() @ q + self.correction_potential(q)

    def __call__(self, x):
        q, p = x[: self.d], x[self.d:]
        return 0.5 * p @ self.inverse_mass() @ p + self.potential(q)


CORRECTIONS = ("mlp", "none")


def _port(G, n: int, input_dim: int | None):
    """``(known G as a tuple or None, m, learned?)`` from the ``G`` option."""
    if isinstance(G, str) and G == "default":
        if n % 2:
            raise ValueError(f"G='default' ([0; I]) needs an even state_dim, got {n}; pass G")
        G = np.concatenate([np.zeros((n // 2, n // 2)), np.eye(n // 2)])
    if isinstance(G, str) and G == "learned":
        m = (n // 2 if n % 2 == 0 else None) if input_dim is None else int(input_dim)
        if m is None or m < 1:
            raise ValueError(f"G='learned' needs input_dim ≥ 1 (the number of inputs), got "
                             f"{input_dim!r}")
        return None, m, True
    if isinstance(G, str):
        raise ValueError(f"G must be 'default', 'learned' or an (n, m) array, got {G!r}")
    Gm = np.asarray(G, dtype=float)
    if Gm.ndim != 2 or Gm.shape[0] != n or Gm.shape[1] < 1 or not np.all(np.isfinite(Gm)):
        raise ValueError(f"G must be a finite ({n}, m) matrix with m ≥ 1, got shape {Gm.shape}")
    if input_dim is not None and int(input_dim) != Gm.shape[1]:
        raise ValueError(f"input_dim={input_dim} but G has {Gm.shape[1]} columns")
    return tuple(tuple(float(v) for v in row) for row in Gm), Gm.shape[1], False


def _port_mask(G_mask, n: int, m: int) -> tuple | None:
    """The 0/1 ``(n, m)`` pattern of the learned entries of ``G`` (``None``: none)."""
    if G_mask is None:
        return None
    K = np.asarray(G_mask, dtype=float)
    if K.shape != (n, m) or not np.all((K == 0) | (K == 1)):
        raise ValueError(f"G_mask must be a 0/1 pattern of shape ({n}, {m}) (1: a learned entry "
                         f"of G), got {np.asarray(G_mask).tolist()}")
    return tuple(tuple(float(v) for v in row) for row in K)


class PortedPHNN(LearnedModel):
    """A port-Hamiltonian network with an input port (module docstring)::

        dX = [(J − R_θ)∇H_θ + G u] dt (+ Σ_θ dW),    y = Gᵀ∇H_θ

    **Parameters**

    - `state_dim`: ``n``.
    - `G`: ``"default"`` (``[0; I]``: a force on each momentum), a known ``(n, m)``
      array, or ``"learned"`` (a free ``n × m`` matrix; ``input_dim`` = m).
    - `G_mask`: what is known of ``G`` when only part of it is: a 0/1 ``(n, m)``
      pattern ``K`` of the learned entries, ``G = G₀ ∘ (1 − K) + G_θ ∘ K``
      with ``G₀`` the known part (the array or ``"default"`` given as ``G``,
      which also starts ``G_θ``; zero for ``G="learned"``, so that the mask is
      a stated sparsity pattern of a learned port).
    - `stochastic`: ``True`` (default): the noise, damping and energy networks of
      [`StochasticPHNN`][sphnn.nn.StochasticPHNN] (options ``damping``, ``diffusion``,
      ``noise_dim``, ``R_mask``, ``noise_mask``, ``coisotropic``,
      ``hamiltonian=Separable(...)``, …, passed through); ``False``: those of
      [`PHNN`][sphnn.nn.PHNN] (``damping``, ``hamiltonian``, …; ``n`` even).
    - `energy`: ``None`` (the core's energy network, as its options say) or
      ``"mechanical"``: [`MechanicalEnergy`][sphnn.nn.ported.MechanicalEnergy],
      ``½pᵀM_θ⁻¹p + ½qᵀK_θq + V_θ(q)`` (learned SPD mass and stiffness, an
      MLP correction of ``width``/``depth``): the better-posed choice for a
      mechanical part with ``x = (q, p)`` (not with ``coisotropic=True``,
      whose noise is built on the core's own energy network);
      ``energy_options`` its ``mass``, ``stiffness`` (starting values) and
      ``correction`` (``"mlp"`` or ``"none"``).

    The training data must carry the inputs (``Dataset.u``); ``drift(t, x, u)``
    with ``u=None`` is the unforced model.
    """

    core: PHNN | StochasticPHNN
    G_param: Float[Array, "n m"] | None
    G_fixed: tuple | None = eqx.field(static=True)
    G_pattern: tuple | None = eqx.field(static=True)
    n: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    stochastic: bool = eqx.field(static=True)

    def __init__(self, state_dim: int = 2, *, G="default", input_dim: int | None = None,
                 G_mask=None, stochastic: bool = True, width: int = 64, depth: int = 2,
                 activation: str = "tanh", core: dict | None = None,
                 energy: str | None = None, energy_options: dict | None = None,
                 key: PRNGKeyArray | None = None, **options):
        n = int(state_dim)
        kc, kg = jax.random.split(jax.random.key(0) if key is None else key)
        if energy not in (None, "mechanical"):
            raise ValueError(f"energy must be None or 'mechanical', got {energy!r}")
        if energy and (n % 2 or options.get("coisotropic") or "hamiltonian" in options):
            raise ValueError("energy='mechanical' needs an even state_dim (x = (q, p)), and "
                             "neither coisotropic=True nor a hamiltonian= option")
        if energy_options is not None and (not energy or not isinstance(energy_options, dict)):
            raise ValueError(f"energy_options (a dict of MechanicalEnergy's mass, stiffness, "
                             f"correction) needs energy='mechanical', got energy={energy!r} and "
                             f"energy_options={energy_options!r}")
        energy_options = dict(energy_options or {})
        unknown = sorted(set(energy_options) - {"mass", "stiffness", "correction"})
        if unknown:
            raise ValueError(f"energy_options: unknown key(s) {unknown}; expected some of "
                             f"['correction', 'mass', 'stiffness']")
        self.G_fixed, m, learned = _port(G, n, input_dim)
        self.G_pattern = _port_mask(G_mask, n, m)
        self.n, self.m, self.stochastic = n, m, bool(stochastic)
        cls = StochasticPHNN if self.stochastic else PHNN
        if core is not None:
            self.core = cls(**core, key=kc)
        else:
            if "force" in options or (self.stochastic and "G" in options):
                raise ValueError("PortedPHNN: the input enters through G and the recorded u; "
                                 "force/G are not core options")
            extra = {"G": None} if self.stochastic else {}
            self.core = cls(n, width=width, depth=depth, activation=activation, key=kc,
                            **extra, **options)
        core_config = self.core.config()  # the skeleton; the energy is rebuilt from `energy`
        if energy:
            H = MechanicalEnergy(n // 2, width=width, depth=depth, activation=activation,
                                 key=jax.random.fold_in(kc, 1), **energy_options)
            self.core = eqx.tree_at(lambda c: c.H_net, self.core, H)
        if learned:
            init = (np.concatenate([np.zeros((n // 2, m)), np.eye(m)]) if 2 * m == n
                    else 0.1 * np.asarray(jax.random.normal(kg, (n, m))))
            if self.G_pattern is not None:
                init = init * np.asarray(self.G_pattern)
            self.G_param = jnp.asarray(init, dtype=float)
        elif self.G_pattern is not None:  # known G₀, its masked entries learned from G₀
            self.G_param = jnp.asarray(self.G_fixed, dtype=float)
        else:
            self.G_param = None
        G_cfg = "learned" if learned else [list(r) for r in self.G_fixed]
        self.config_json = json.dumps(dict(
            state_dim=n, G=G_cfg, input_dim=m, stochastic=self.stochastic, width=width,
            G_mask=None if self.G_pattern is None else [list(r) for r in self.G_pattern],
            depth=depth, activation=activation, energy=energy, core=core_config,
            **({"energy_options": energy_options} if energy_options else {})))

    # ----------------------------------------------------------- pieces
    @property
    def has_inputs(self) -> bool:
        return True

    @property
    def is_stochastic(self) -> bool:
        return self.stochastic

    @property
    def input_dim(self) -> int:
        return self.m

    def G_matrix(self) -> Float[Array, "n m"]:
        """The port ``G``: known, the learned ``G_θ``, or with ``G_mask`` the
        known part plus the learned entries ``G₀ ∘ (1 − K) + G_θ ∘ K``."""
        if self.G_pattern is not None:
            K = jnp.asarray(self.G_pattern)
            G0 = 0.0 if self.G_fixed is None else jnp.asarray(self.G_fixed)
            return G0 * (1 - K) + self.G_param * K
        return self.G_param if self.G_param is not None else jnp.asarray(self.G_fixed)

    def hamiltonian(self, x: Float[Array, " n"]) -> Float[Array, ""]:
        """``H_θ(x)``."""
        return self.core.hamiltonian(x)

    def output(self, x: Float[Array, " n"]) -> Float[Array, " m"]:
        """The port output ``y = Gᵀ∇H_θ(x)`` (power ``yᵀu``)."""
        return self.G_matrix().T @ jax.grad(self.hamiltonian)(x)

    # ----------------------------------------------------------- system
    def as_system(self, *, validate: bool = False) -> PHS:
        """The part as a [`sphnn.PHS`][sphnn.PHS]: the core's ``H_θ, J, R_θ, Σ_θ``
        (convention included) with the port ``G``, no default input."""
        s = self.core.as_system()
        return PHS(s.hamiltonian, s.J, R=s.R, G=self.G_matrix(), noise=s.noise,
                   convention=s.convention, state_dim=self.n, name="PortedPHNN",
                   params=dict(model="PortedPHNN"), validate=validate)

    def drift(self, t, x: Float[Array, " n"], u: Float[Array, " m"] | None = None):
        """The Itô drift ``f_θ(t, x, u)`` (``u = None``: no input)."""
        if u is None:
            u = jnp.zeros((self.m,), dtype=jnp.result_type(x))
        return self.as_system().drift(t, x, u)

    def diffusion(self, t, x, u=None):
        """``Σ_θ(x)`` (``None`` for the deterministic variant)."""
        return self.core.diffusion(t, x) if self.stochastic else None



# -------------------------------------------------------------- networks
TOPOLOGIES = ("ring", "chain")


def spring_network(part: AbstractExplicitPHS, N: int, *, topology: str = "ring",
                   stiffness: float = 1.0, damping: float = 0.0,
                   name: str | None = None) -> AbstractExplicitPHS:
    """``N`` copies of a one-port part (``input_dim = 1``: a force in, a
    velocity out) joined by linear springs ``H_s = κQ²/2`` between
    neighbours, as [`sphnn.interconnect`][sphnn.interconnect.interconnect] of two replicated
    groups::

        Q̇_n = y_{n+1} − y_n,    u_n = κQ_n − κQ_{n−1} (− β(2y_n − y_{n+1} − y_{n−1}))

    (``topology="ring"``: ``N`` springs, indices mod ``N``; ``"chain"``:
    ``N − 1`` springs, free ends). ``damping`` ``β`` adds a dashpot beside
    each spring. The state is ``(x_part0, …, x_part{N−1}, Q_0, …)``; the
    parts are the group ``"part"``, the springs ``"spring"``. On a ring
    ``Σ Q_n`` is conserved on every path whatever the part (``Σ Q̇_n = 0``).
    Matrix-free beyond 64 states: no ``n × n`` array is formed."""
    if topology not in TOPOLOGIES:
        raise ValueError(f"topology must be one of {TOPOLOGIES}, got {topology!r}")
    if not isinstance(part, AbstractExplicitPHS) or part.input_dim != 1:
        raise ValueError(f"spring_network needs a PHS part with one input (force in, velocity "
                         f"out), got {type(part).__name__} with "
                         f"{getattr(part, 'input_dim', None)} inputs")
    N = int(N)
    if N < (3 if topology == "ring" else 2):
        raise ValueError(f"a {topology} needs N ≥ {3 if topology == 'ring' else 2}, got {N}")
    if stiffness <= 0 or damping < 0:
        raise ValueError(f"stiffness must be > 0 and damping ≥ 0, got {stiffness}, {damping}")
    n = np.arange(N if topology == "ring" else N - 1)
    nxt = (n + 1) % N
    coupling = gyrator(("spring", n), ("part", n)) + gyrator(("part", nxt), ("spring", n))
    if damping:
        coupling = coupling + damper(("part", n), ("part", nxt), damping)
    parts = {"part": replicate(part, N), "spring": replicate(spring(stiffness), len(n))}
    return interconnect(parts, coupling, external=(), name=name or f"{topology}{N}")


class NetworkModel(LearnedModel):
    """One weight-tied part learned from trajectories of a whole network:
    the model's system is [`spring_network`][sphnn.nn.ported.spring_network] of ``N`` copies of
    ``part.as_system()`` (known topology and springs), so every copy shares
    the same ``H_θ, R_θ, Σ_θ`` and the losses fit them to the network's
    increments. ``with_size(N')`` moves the learned part to a network of
    another size."""

    part: PortedPHNN
    N: int = eqx.field(static=True)
    topology: str = eqx.field(static=True)
    stiffness: float = eqx.field(static=True)
    damping_coef: float = eqx.field(static=True)

    def __init__(self, part: PortedPHNN, N: int, *, topology: str = "ring",
                 stiffness: float = 1.0, damping: float = 0.0):
        if not isinstance(part, PortedPHNN):
            raise ValueError(f"NetworkModel needs a PortedPHNN part, got {type(part).__name__}")
        self.part, self.N, self.topology = part, int(N), topology
        self.stiffness, self.damping_coef = float(stiffness), float(damping)
        spring_network(part.as_system(), self.N, topology=topology, stiffness=stiffness,
                       damping=damping)  # validates the arguments now
        self.config_json = json.dumps(dict(N=self.N, topology=topology, stiffness=stiffness,
                                           damping=damping, part=part.config()))

    @property
    def is_stochastic(self) -> bool:
        return self.part.is_stochastic

    @property
    def state_dim(self) -> int:
        k = self.N if self.topology == "ring" else self.N - 1
        return self.N * self.part.n + k

    def with_size(self, N: int) -> NetworkModel:
        return NetworkModel(self.part, N, topology=self.topology, stiffness=self.stiffness,
                            damping=self.damping_coef)

    def as_system(self, *, validate: bool = False) -> PHS:
        return spring_network(self.part.as_system(), self.N, topology=self.topology,
                              stiffness=self.stiffness, damping=self.damping_coef)

    def hamiltonian(self, x):
        return self.as_system().hamiltonian(x)

    def drift(self, t, x):
        return self.as_system().drift(t, x)

    def diffusion(self, t, x):
        return self.as_system().diffusion(t, x) if self.is_stochastic else None




# ------------------------------------------------------------------ loss
def transition_loss(lam: float = 1.0, *, substeps: int = 1) -> Loss:
    """Transition loss with recorded inputs (the mean and covariance of one
    sampling interval)::

        r_k = x_{k+1} − Φ_θ(x_k; u_k),
        L = mean_k ‖r_k‖²/Δt + λ ‖r_k r_kᵀ − Σ_θΣ_θᵀ Δt‖_F² / Δt

    ``Φ_θ`` is ``substeps`` classical RK4 steps of the model's Itô drift
    ``f_θ(t, x, u_k)`` with the input held at its recorded value (``u_k``;
    none for a model without a port): the conditional mean of ``X_{t+Δt}`` to
    ``O(Δt⁴)`` for a linear model, where [`drift_diffusion_loss`][sphnn.nn.drift_diffusion_loss]'s
    Euler residual ``ΔX − fΔt`` carries the ``½A²Δt`` bias that the
    port-Hamiltonian structure turns into a damping bias (measured: +16 % on a
    damped oscillator at Δt = 0.05, since ``q̇ = ∂H/∂p`` cannot absorb it).
    The second term is the centred drift–diffusion term (paper eq.
    (42), centred on the RK4 mean); it is skipped for a
    deterministic model. Valid for additive noise and, to ``O(Δt)``, for
    state-dependent noise."""
    substeps = int(substeps)
    if substeps < 1:
        raise ValueError(f"substeps must be ≥ 1, got {substeps}")

    def fn(model, batch):
        dt = batch.dt
        inputs = batch.u is not None and getattr(model, "has_inputs", False)

        def flow(t, x, h, u):
            f = (lambda s, z: model.drift(s, z, u)) if inputs else model.drift
            k = h / substeps
            for j in range(substeps):
                x = rk4_step(f, t + j * k, k, x)
            return x

        u = batch.u if inputs else jnp.zeros((batch.x.shape[0], 0))
        r = batch.x_next - jax.vmap(flow)(batch.t, batch.x, dt, u)
        total = jnp.sum(r**2, -1) / dt
        if lam and getattr(model, "is_stochastic", False):
            S = jax.vmap(model.diffusion)(batch.t, batch.x)
            cov = jnp.einsum("bik,bjk->bij", S, S) * dt[:, None, None]
            outer = r[:, :, None] * r[:, None, :]
            total = total + lam * jnp.sum((outer - cov) ** 2, axis=(-2, -1)) / dt
        return jnp.mean(total)

    return Loss(fn, name=f"transition(λ={lam:g}, substeps={substeps})")


__all__ = ["TOPOLOGIES", "MechanicalEnergy", "NetworkModel", "PortedPHNN", "spring_network",
           "transition_loss"]
