"""Port-Hamiltonian networks with input ports, and networks of learned parts.

A learned *part* with a port (arXiv 2509.06674, eq. (2.1) with the control
term; the paper's ``new``/``eq:phs_drift``)::

    dX = [(J − R_θ(X)) ∇H_θ(X) + G u] dt + Σ_θ(X) dW,       y = Gᵀ ∇H_θ(X)

is :class:`PortedPHNN`: the energy, damping and (for the stochastic variant)
noise networks of :class:`~sphnn.nn.PHNN` / :class:`~sphnn.nn.StochasticPHNN`
(composed, not re-implemented), plus an input port ``G`` that is known (an
``(n, m)`` array, or ``[0; I]`` for ``x = (q, p)``) or learned as a free
constant matrix ``G_θ ∈ R^{n×m}`` (``G="learned"``, initialised at ``[0; I]``
when ``m = n/2``). Its drift takes the recorded input, ``f_θ(t, x, u)``: the
losses :func:`~sphnn.nn.qp_loss`, :func:`~sphnn.nn.drift_diffusion_loss` and
:func:`~sphnn.nn.gaussian_nll_loss` read ``u`` from the batch. Its
:meth:`PortedPHNN.as_system` is a :class:`sphnn.PHS` with that ``G`` and the
output ``y = Gᵀ∇H_θ``, so :func:`sphnn.interconnect` composes learned parts
as it does hand-written ones; ``sphnn.replicate(model.as_system(), N)`` makes
``N`` weight-tied copies (one vectorised group, matrix-free beyond 64
states).

Passivity by construction: ``J − Jᵀ = 0``, ``R_θ = L Lᵀ ⪰ 0`` and a power-
preserving coupling give a composite whose deterministic part satisfies
``dH/dt = −∇HᵀR∇H + yᵀv ≤ yᵀv``; with ``coisotropic=True`` (noise tangent to
the level sets of ``H_θ``, read in the Stratonovich sense) every part, and so
the composite, is also mean-square passive (``check_passivity(kind="msp")``).

:func:`spring_network` closes ``N`` copies of a part with ``N`` (ring) or
``N − 1`` (chain) linear springs between neighbouring ports, and
:class:`NetworkModel` is one weight-tied part learned from trajectories of a
whole network (when the parts cannot be measured alone).
"""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ..interconnect import damper, gyrator, interconnect, replicate, spring
from ..structure import PHS
from .losses import Loss
from .models import MODELS, PHNN, LearnedModel, StochasticPHNN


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


class PortedPHNN(LearnedModel):
    """A port-Hamiltonian network with an input port (module docstring)::

        dX = [(J − R_θ)∇H_θ + G u] dt (+ Σ_θ dW),    y = Gᵀ∇H_θ

    Parameters
    ----------
    state_dim: ``n``.
    G: ``"default"`` (``[0; I]``: a force on each momentum), a known ``(n, m)``
        array, or ``"learned"`` (a free ``n × m`` matrix; ``input_dim`` = m).
    stochastic: ``True`` (default): the noise, damping and energy networks of
        :class:`StochasticPHNN` (options ``damping``, ``diffusion``,
        ``noise_dim``, ``R_mask``, ``noise_mask``, ``coisotropic``,
        ``hamiltonian=Separable(...)``, …, passed through); ``False``: those of
        :class:`PHNN` (``damping``, ``hamiltonian``, …; ``n`` even).

    The training data must carry the inputs (``Dataset.u``); ``drift(t, x, u)``
    with ``u=None`` is the unforced model.
    """

    core: PHNN | StochasticPHNN
    G_param: Float[Array, "n m"] | None
    G_fixed: tuple | None = eqx.field(static=True)
    n: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    stochastic: bool = eqx.field(static=True)

    def __init__(self, state_dim: int = 2, *, G="default", input_dim: int | None = None,
                 stochastic: bool = True, width: int = 64, depth: int = 2,
                 activation: str = "tanh", core: dict | None = None,
                 key: PRNGKeyArray | None = None, **options):
        n = int(state_dim)
        kc, kg = jax.random.split(jax.random.key(0) if key is None else key)
        self.G_fixed, m, learned = _port(G, n, input_dim)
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
        if learned:
            init = (np.concatenate([np.zeros((n // 2, m)), np.eye(m)]) if 2 * m == n
                    else 0.1 * np.asarray(jax.random.normal(kg, (n, m))))
            self.G_param = jnp.asarray(init, dtype=float)
        else:
            self.G_param = None
        G_cfg = "learned" if learned else [list(r) for r in self.G_fixed]
        self.config_json = json.dumps(dict(
            state_dim=n, G=G_cfg, input_dim=m, stochastic=self.stochastic, width=width,
            depth=depth, activation=activation, core=self.core.config()))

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
        """The port ``G`` (known, or the learned ``G_θ``)."""
        return self.G_param if self.G_param is not None else jnp.asarray(self.G_fixed)

    def hamiltonian(self, x: Float[Array, " n"]) -> Float[Array, ""]:
        """``H_θ(x)``."""
        return self.core.hamiltonian(x)

    def output(self, x: Float[Array, " n"]) -> Float[Array, " m"]:
        """The port output ``y = Gᵀ∇H_θ(x)`` (power ``yᵀu``)."""
        return self.G_matrix().T @ jax.grad(self.hamiltonian)(x)

    # ----------------------------------------------------------- system
    def as_system(self, *, validate: bool = False) -> PHS:
        """The part as a :class:`sphnn.PHS`: the core's ``H_θ, J, R_θ, Σ_θ``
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


MODELS["PortedPHNN"] = PortedPHNN  # so that sphnn.nn.save / load know it


# -------------------------------------------------------------- networks
TOPOLOGIES = ("ring", "chain")


def spring_network(part: PHS, N: int, *, topology: str = "ring", stiffness: float = 1.0,
                   damping: float = 0.0, name: str | None = None) -> PHS:
    """``N`` copies of a one-port part (``input_dim = 1``: a force in, a
    velocity out) joined by linear springs ``H_s = κQ²/2`` between
    neighbours, as :func:`sphnn.interconnect` of two replicated groups::

        Q̇_n = y_{n+1} − y_n,    u_n = κQ_n − κQ_{n−1} (− β(2y_n − y_{n+1} − y_{n−1}))

    (``topology="ring"``: ``N`` springs, indices mod ``N``; ``"chain"``:
    ``N − 1`` springs, free ends). ``damping`` ``β`` adds a dashpot beside
    each spring. The state is ``(x_part0, …, x_part{N−1}, Q_0, …)``; the
    parts are the group ``"part"``, the springs ``"spring"``. On a ring
    ``Σ Q_n`` is conserved on every path whatever the part (``Σ Q̇_n = 0``).
    Matrix-free beyond 64 states: no ``n × n`` array is formed."""
    if topology not in TOPOLOGIES:
        raise ValueError(f"topology must be one of {TOPOLOGIES}, got {topology!r}")
    if not isinstance(part, PHS) or part.input_dim != 1:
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
    the model's system is :func:`spring_network` of ``N`` copies of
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
    ``O(Δt⁴)`` for a linear model, where :func:`~sphnn.nn.drift_diffusion_loss`'s
    Euler residual ``ΔX − fΔt`` carries the ``½A²Δt`` bias that the
    port-Hamiltonian structure turns into a damping bias (measured: +16 % on a
    damped oscillator at Δt = 0.05, since ``q̇ = ∂H/∂p`` cannot absorb it).
    The second term is the centred drift–diffusion term (paper eq.
    ``stoch_loss``, centred on the RK4 mean); it is skipped for a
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
                s = t + j * k
                k1 = f(s, x)
                k2 = f(s + k / 2, x + k / 2 * k1)
                k3 = f(s + k / 2, x + k / 2 * k2)
                k4 = f(s + k, x + k * k3)
                x = x + k / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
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


__all__ = ["TOPOLOGIES", "NetworkModel", "PortedPHNN", "spring_network", "transition_loss"]
