"""The paper's training objectives (§5), as pure functions ``loss(model, batch) -> scalar``.

Each loss is a [`Loss`][sphnn.nn.losses.Loss] object: callable, named, and declaring what it
reads from a [`Batch`][sphnn.nn.data.Batch] (derivatives, energies, rollout
windows). Losses add: ``drift_diffusion_loss(1e2) + coisotropy_penalty(1.0)``.

Averages are over the batch; squared norms are summed over state components,
as in the paper's formulas.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..schemes import RK4, Midpoint
from ..solve import solve
from .data import Batch
from .loss_base import Loss
from .models import MLPField
from .registry import LOSSES  # one table of loss names for the API and the CLI


def _need(batch: Batch, field: str, loss: str):
    value = getattr(batch, field)
    if value is None:
        what = {"dx": "time derivatives (dx)", "energy": "true energies (energy)",
                "window": "rollout windows"}[field]
        raise ValueError(f"{loss} needs {what} in the data, and they are missing")
    return value


def _drift(model, t, x, u=None):
    """``f_θ(t, x)``, or ``f_θ(t, x, u)`` for a model with an input port
    (``model.has_inputs``) when the batch carries the recorded inputs."""
    if u is not None and getattr(model, "has_inputs", False):
        return jax.vmap(model.drift)(t, x, u)
    return jax.vmap(model.drift)(t, x)


def _no_inputs(model, batch: Batch, loss: str):
    if batch.u is not None and getattr(model, "has_inputs", False):
        raise ValueError(f"{loss} simulates the model without the recorded inputs u; for data "
                         "with inputs use qp_loss, drift_diffusion_loss or gaussian_nll_loss")


def _diffusion(model, t, x, loss):
    if not getattr(model, "is_stochastic", False):
        raise ValueError(
            f"{loss} needs a model with a diffusion Σ_θ (StochasticPHNN), got "
            f"{type(model).__name__}"
        )
    return jax.vmap(model.diffusion)(t, x)


# ---------------------------------------------------------------- L_qp
def _qp(model, batch):
    dx = _need(batch, "dx", "qp_loss")
    r = _drift(model, batch.t, batch.x, batch.u) - dx
    return jnp.mean(jnp.sum(r**2, axis=-1))


qp_loss = Loss(_qp, name="qp", needs=frozenset({"dx"}))
"""Paper eq. (41): ``L_qp = ‖q̂̇ − q̇‖² + ‖p̂̇ − ṗ‖²`` averaged over the batch
(the predicted vector field against the observed time derivatives)."""


# ------------------------------------------------------- drift-diffusion
def drift_diffusion_loss(lam: float = 1.0, alpha: float = 0.0, *, centred: bool = False) -> Loss:
    """Paper eqs. (42) and (44)::

        L = (1/Δt)‖ΔX − f̂Δt‖² + λ (1/Δt)‖ΔXΔXᵀ − Σ̂Σ̂ᵀΔt‖_F² + α‖Σ̂‖₁

    with ``f̂ = f_θ(X_t)`` the Itô drift and ``Σ̂ = Σ_θ(X_t)``: the first two
    moments of the Euler–Maruyama increment, ``E[ΔX] = fΔt + O(Δt²)`` and
    ``cov[ΔX] = ΣΣᵀΔt + O(Δt²)``.

    ``centred=True`` uses the drift residual ``r = ΔX − f̂Δt`` in the second
    moment (``‖rrᵀ − Σ̂Σ̂ᵀΔt‖_F²``): the raw ``ΔXΔXᵀ`` of the paper has mean
    ``ΣΣᵀΔt + ffᵀΔt²``, so its minimiser over-estimates ``ΣΣᵀ`` by ``ffᵀΔt``,
    which the centred form removes."""

    def fn(model, batch):
        dt = batch.dt
        dX = batch.x_next - batch.x
        f = _drift(model, batch.t, batch.x, batch.u)
        S = _diffusion(model, batch.t, batch.x, "drift_diffusion_loss")
        r = dX - f * dt[:, None]
        drift = jnp.sum(r**2, -1) / dt
        m = r if centred else dX
        outer = m[:, :, None] * m[:, None, :]
        cov = jnp.einsum("bik,bjk->bij", S, S) * dt[:, None, None]
        diff = jnp.sum((outer - cov) ** 2, axis=(-2, -1)) / dt
        l1 = jnp.sum(jnp.abs(S), axis=(-2, -1))
        return jnp.mean(drift + lam * diff + alpha * l1)

    name = "dd" + ("-centred" if centred else "")
    return Loss(fn, name=f"{name}(λ={lam:g}, α={alpha:g})")


def gaussian_nll_loss(jitter: float = 1e-8) -> Loss:
    """One-step Gaussian likelihood of Euler–Maruyama (Dietrich et al.), the
    comparison objective for ``drift_diffusion_loss``::

        −log N(ΔX; f̂Δt, Σ̂Σ̂ᵀΔt) = ½ rᵀ(Σ̂Σ̂ᵀΔt)⁻¹r + ½ log det(2π Σ̂Σ̂ᵀΔt)

    averaged over the batch, with ``r = ΔX − f̂Δt`` and ``jitter·I`` added to
    ``Σ̂Σ̂ᵀ`` (a degenerate Σ has no density)."""

    def fn(model, batch):
        dt = batch.dt
        n = batch.x.shape[-1]
        f = _drift(model, batch.t, batch.x, batch.u)
        S = _diffusion(model, batch.t, batch.x, "gaussian_nll_loss")
        cov = (jnp.einsum("bik,bjk->bij", S, S) + jitter * jnp.eye(n)[None]) * dt[:, None, None]
        r = batch.x_next - batch.x - f * dt[:, None]
        chol = jnp.linalg.cholesky(cov)
        z = jax.vmap(lambda c, v: jax.scipy.linalg.solve_triangular(c, v, lower=True))(chol, r)
        logdet = 2 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), -1)
        return jnp.mean(0.5 * jnp.sum(z**2, -1) + 0.5 * logdet + 0.5 * n * jnp.log(2 * jnp.pi))

    return Loss(fn, name=f"em-nll(jitter={jitter:g})")


# ------------------------------------------------------------ VER loss
def _rollout(system, x0, t0, h, steps: int, scheme, *, key=None, n_paths=None, substeps=1,
             adjoint="direct"):
    """States ``(paths, steps + 1, n)`` of ``system`` from ``x0`` at the
    sampling times ``t0 + j h`` (``substeps`` scheme steps each), through
    [`sphnn.solve`][sphnn.solve.solve] (traceable: ``t0`` and ``h`` may be traced)."""
    return solve(system, x0, None, h / substeps, t0=t0, steps=steps * substeps,
                 save_every=substeps, scheme=scheme, key=key, n_paths=n_paths,
                 keep_increments=False, adjoint=adjoint).x


def ver_loss(lam_E: float = 1.0, *, period: float = 2 * jnp.pi, n_rollouts: int = 4,
             rollout_weight: float = 1.0, rollout_warmup: float = 0.2,
             solver: str = "newton") -> Loss:
    """The VER objective (paper §5, third loss)::

        L_VER = L_vf + λ_E L_E + L_roll
        L_vf   = (1/m) Σ ‖f_θ(x_i) − f_i‖²
        L_E    = (1/m) Σ ((H_θ(x_i) − H̄_θ) − (h_i − h̄))²          (batch-centred)
        L_roll = (1/K) Σ_r (1/(L+1)) Σ_t ‖X̂_t^(r) − X_t^(r)‖²

    where ``X̂`` is the implicit-midpoint rollout
    ``X̂_{t+1} = X̂_t + Δt f_θ(t + Δt/2, (X̂_t + X̂_{t+1})/2)`` from ``X̂_0 = X_0``
    over one ``period`` (``L = period/Δt`` steps), ``K = n_rollouts`` windows
    per batch. The paper writes ``f_θ = J∇H_θ`` (an HNN); here ``f_θ`` is the
    model's own vector field (with damping and force for a PHNN). Models
    without a Hamiltonian ([`MLPField`][sphnn.nn.MLPField]) skip ``L_E``.

    ``rollout_warmup``: the weight of ``L_roll`` ramps linearly from 0 to
    ``rollout_weight`` over this fraction of training (``batch.progress``;
    validation uses the full weight). From a random network the one-period
    rollout is a phase-matching problem with a long plateau (measured: a
    16-wide HNN on the unit spring stays at L_VER ≈ 2.4 for 1500 Adam steps
    without the ramp); with it the vector-field and energy terms first shape
    ``H_θ`` and the rollout term then refines it.
    The rollout is [`sphnn.solve`][sphnn.solve.solve] with the implicit midpoint scheme on the
    model's noise-free system (``model.as_system().noise_free()``); its stage
    equation is solved by Newton's method and differentiated by the implicit
    function theorem, or (``solver="fixed_point"``) by 32 fixed-point
    iterations differentiated through, cheaper for small ``h``·Lip(f)."""
    scheme = (Midpoint(iteration="fixed_point", max_steps=32) if solver == "fixed_point"
              else Midpoint())
    if solver not in ("newton", "fixed_point"):
        raise ValueError(f"solver must be 'newton' or 'fixed_point', got {solver!r}")

    def fn(model, batch):
        dx = _need(batch, "dx", "ver_loss")
        if rollout_weight:
            _no_inputs(model, batch, "ver_loss's rollout")
        r = _drift(model, batch.t, batch.x, batch.u) - dx
        total = jnp.mean(jnp.sum(r**2, -1))
        if lam_E and not _no_energy(model):
            h = _need(batch, "energy", "ver_loss")
            H = jax.vmap(model.hamiltonian)(batch.x)
            e = (H - H.mean()) - (h - h.mean())
            total = total + lam_E * jnp.mean(e**2)
        if rollout_weight:
            win = _need(batch, "window", "ver_loss")
            weight = rollout_weight * (jnp.clip(batch.progress / rollout_warmup, 0.0, 1.0)
                                       if rollout_warmup > 0 else 1.0)
            steps = win.shape[1] - 1
            h_step = batch.dt[: win.shape[0]]
            system = model.as_system().noise_free()
            pred = jax.vmap(lambda x0, t0, hh: _rollout(system, x0, t0, hh, steps, scheme)[0])(
                win[:, 0], batch.window_t, h_step)
            total = total + weight * jnp.mean(jnp.sum((pred - win) ** 2, -1))
        return total

    needs = {"dx"} | ({"energy"} if lam_E else set())
    return Loss(fn, name=f"ver(λ_E={lam_E:g})", needs=frozenset(needs),
                period=float(period) if rollout_weight else None,
                n_windows=int(n_rollouts) if rollout_weight else 0)


def _no_energy(model) -> bool:
    return isinstance(model, MLPField)


# ------------------------------------------------------------ coisotropy
def coisotropy_penalty(lam: float = 1.0) -> Loss:
    """``λ ‖∇H_θᵀ Σ_θ‖²`` averaged over the batch (paper eq. (47)
    as a soft constraint, for models not projected by construction)."""

    def fn(model, batch):
        S = _diffusion(model, batch.t, batch.x, "coisotropy_penalty")
        g = jax.vmap(jax.grad(model.hamiltonian))(batch.x)
        z = jnp.einsum("bi,bij->bj", g, S)
        return lam * jnp.mean(jnp.sum(z**2, -1))

    return Loss(fn, name=f"coisotropy(λ={lam:g})")


# ---------------------------------------------------------- embedded RK4
def _rk4(model, batch):
    _no_inputs(model, batch, "rk4_loss")
    system = model.as_system().noise_free()
    pred = jax.vmap(lambda t, x, h: _rollout(system, x, t, h, 1, RK4())[0, -1])(
        batch.t, batch.x, batch.dt)
    r = (pred - batch.x_next) / batch.dt[:, None]
    return jnp.mean(jnp.sum(r**2, -1))


rk4_loss = Loss(_rk4, name="rk4")
"""Desai et al.'s embedded-integrator loss: one RK4 step of the model from
``x_k`` against the observed ``x_{k+1}``, ``‖(RK4_θ(x_k) − x_{k+1})/Δt‖²``
(divided by ``Δt`` so that it is on the scale of ``qp_loss``); needs no
derivatives."""


# ------------------------------------------------------ training by simulation
def rollout_loss(period: float = 1.0, *, n_windows: int = 16, substeps: int = 4,
                 n_paths: int = 64, scheme: str | None = None, jitter: float = 1e-8,
                 seed: int = 0) -> Loss:
    """Training by simulation: the model is integrated by [`sphnn.solve`][sphnn.solve.solve]
    over windows of the data (``L = round(period/Δt)`` sampling intervals,
    ``substeps`` scheme steps each) and gradients flow through the scheme.

    - Deterministic model (multiple shooting): from each window's first
      observed state ``x_0`` the model's flow ``x̂_j`` is compared with the data,
      ``L_roll = mean_windows (1/L) Σ_{j=1..L} ‖x̂_j − x_j‖²`` (RK4 by default).
    - Stochastic model (simulated moment matching): ``n_paths`` paths of the
      model from each ``x_0`` under **common random numbers** (increments from
      a fixed key, the same at every evaluation, so the loss is a smooth
      function of θ), their mean ``m_j`` and covariance ``P_j`` at each
      sampling time, and the Gaussian negative log-likelihood of the observed
      states, ``mean_windows (1/L) Σ_j −log N(x_j; m_j, P_j + jitter·I)``
      (a composite likelihood of the marginals). The transition law over a
      sampling interval is the model's own, propagated by the scheme over
      ``substeps`` steps, not one Euler step: it stays right at coarse Δt.
      Scheme: Heun for a Stratonovich model, Euler–Maruyama otherwise.

    ``n_windows`` windows per batch; ``seed`` fixes the common random numbers.
    """
    key = jax.random.key(seed)

    def fn(model, batch):
        win = _need(batch, "window", "rollout_loss")
        _no_inputs(model, batch, "rollout_loss")
        L = win.shape[1] - 1
        h = batch.dt[: win.shape[0]]
        system = model.as_system()
        if not system.is_stochastic:
            pred = jax.vmap(lambda x0, t0, hh: _rollout(
                system, x0, t0, hh, L, scheme or "rk4", substeps=substeps)[0])(
                win[:, 0], batch.window_t, h)
            return jnp.mean(jnp.sum((pred[:, 1:] - win[:, 1:]) ** 2, -1))
        sch = scheme or ("heun" if system.convention == "stratonovich" else "euler_maruyama")
        n = win.shape[-1]

        def window_nll(x0, t0, hh, obs, w):
            xs = _rollout(system, x0, t0, hh, L, sch, key=jax.random.fold_in(key, w),
                          n_paths=n_paths, substeps=substeps)[:, 1:]      # (paths, L, n)
            m = jnp.mean(xs, 0)
            d = xs - m[None]
            P = jnp.einsum("pli,plj->lij", d, d) / (n_paths - 1) + jitter * jnp.eye(n)[None]
            chol = jnp.linalg.cholesky(P)
            z = jax.vmap(lambda c, v: jax.scipy.linalg.solve_triangular(c, v, lower=True))(
                chol, obs[1:] - m)
            logdet = 2 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), -1)
            return jnp.mean(0.5 * jnp.sum(z**2, -1) + 0.5 * logdet
                            + 0.5 * n * jnp.log(2 * jnp.pi))

        w_idx = jnp.arange(win.shape[0])
        return jnp.mean(jax.vmap(window_nll)(win[:, 0], batch.window_t, h, win, w_idx))

    return Loss(fn, name=f"rollout(period={period:g}, substeps={substeps})",
                period=float(period), n_windows=int(n_windows))


def qp_loss_factory(**_):
    """``L_qp`` has no options: the loss itself (the ``"qp"`` entry of ``LOSSES``)."""
    return qp_loss


def rk4_loss_factory(**_):
    """The RK4 loss has no options: the loss itself (the ``"rk4"`` entry of ``LOSSES``)."""
    return rk4_loss


__all__ = ["LOSSES", "Loss", "coisotropy_penalty", "drift_diffusion_loss", "gaussian_nll_loss",
           "qp_loss", "rk4_loss", "rollout_loss", "ver_loss"]
