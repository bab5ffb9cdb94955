"""Transition likelihoods that stay right at coarse sampling: the local-linearisation
(extended-Kalman) Gaussian likelihood and its filter for partial, noisy observations.

The one-step increment losses of arXiv:2509.06674 (eqs. (42),
(44)) and the Euler–Maruyama likelihood read ``ΔX`` as
``N(fΔt, ΣΣᵀΔt)``, which is wrong by ``O(Δt)`` in both moments. Here the law of
``X_{k+1}`` given ``X_k`` is propagated by the model itself over the sampling
interval, with the moment equations of the local linearisation::

    ṁ = f(t, m),      Ṗ = A P + P Aᵀ + Σ(m)Σ(m)ᵀ,      A = ∂f/∂x (t, m)

from ``m(t_k) = x_k, P(t_k) = 0`` (the prediction step of the extended Kalman
filter). They are integrated by [`sphnn.solve`][sphnn.solve.solve] (``scheme="rk4"``,
``substeps`` steps per interval) on a noise-free [`sphnn.PHS`][sphnn.PHS] whose
extra drift is this moment vector field. For a linear drift and additive noise
the moments are exact, so the likelihood is the exact one at any ``Δt``; for a
nonlinear drift it is the local-linearisation (Ozaki/Shoji) approximation,
with an error that shrinks with the curvature of ``f`` over one interval, not
with ``Δt`` itself.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..solve import solve
from ..structure import PHS
from .losses import Loss


class MomentField(eqx.Module):
    """The moment vector field on ``z = (t, m, vec P)`` (``1 + n + n²``): the
    model is a field of this module so that its parameters stay pytree leaves
    through [`sphnn.solve`][sphnn.solve.solve]'s custom reverse pass."""

    model: eqx.Module
    n: int = eqx.field(static=True)

    def __call__(self, z):
        n = self.n
        t, m, P = z[0], z[1: 1 + n], jnp.reshape(z[1 + n:], (n, n))
        f = lambda x: self.model.drift(t, x)
        dm, A = f(m), jax.jacfwd(f)(m)
        S = self.model.diffusion(t, m)
        dP = A @ P + P @ A.T + S @ S.T
        return jnp.concatenate([jnp.ones((1,), z.dtype), dm, jnp.ravel(0.5 * (dP + dP.T))])


def _zero(z):
    return jnp.zeros((), z.dtype)


def moment_system(model, n: int) -> PHS:
    """The moment equations as a noise-free PHS (``H ≡ 0``, ``J = 0``, the
    field as its extra drift): what [`sphnn.solve`][sphnn.solve.solve] integrates."""
    N = 1 + n + n * n
    return PHS(_zero, jnp.zeros((N, N)), extra_drift=MomentField(model, n), name="moments",
               validate=False)


def predict(model, t, x, h, *, P0=None, substeps: int = 4):
    """Mean and covariance ``(m, P)`` of ``X_{t+h}`` given ``X_t ~ N(x, P0)``
    (``P0 = 0``: a known state) by the local-linearisation moment equations
    (module docstring), ``substeps`` RK4 steps of [`sphnn.solve`][sphnn.solve.solve].
    Traceable in ``t``, ``x``, ``h`` and the model's parameters."""
    n = x.shape[-1]
    P0 = jnp.zeros((n, n), x.dtype) if P0 is None else P0
    z0 = jnp.concatenate([jnp.reshape(jnp.asarray(t, x.dtype), (1,)), x, jnp.ravel(P0)])
    z = solve(moment_system(model, n), z0, None, h / substeps, steps=substeps, scheme="rk4",
              keep_increments=False, adjoint="direct").x[0, -1]
    P = jnp.reshape(z[1 + n:], (n, n))
    return z[1: 1 + n], 0.5 * (P + P.T)


def gaussian_nll(r: Float[Array, "... k"], C: Float[Array, "... k k"]) -> Float[Array, "..."]:
    """``−log N(r; 0, C)`` by a Cholesky factor (batched over leading axes)."""
    k = r.shape[-1]
    L = jnp.linalg.cholesky(C)
    z = jax.scipy.linalg.solve_triangular(L, r[..., None], lower=True)[..., 0]
    logdet = 2 * jnp.sum(jnp.log(jnp.diagonal(L, axis1=-2, axis2=-1)), -1)
    return 0.5 * jnp.sum(z**2, -1) + 0.5 * logdet + 0.5 * k * jnp.log(2 * jnp.pi)


def _stochastic(model, loss: str):
    if not getattr(model, "is_stochastic", False):
        raise ValueError(f"{loss} needs a model with a diffusion Σ_θ (e.g. StochasticPHNN), "
                         f"got {type(model).__name__}")


def _substeps(substeps) -> int:
    if isinstance(substeps, bool) or not float(substeps).is_integer() or int(substeps) < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    return int(substeps)


def ekf_likelihood(substeps: int = 4, jitter: float = 1e-8, *, jacobian: str = "stages",
                   frozen: bool = False) -> Loss:
    """Local-linearisation Gaussian transition likelihood (module docstring)::

        L = mean_k −log N(x_{k+1}; m_θ(t_k + Δt), P_θ(t_k + Δt) + jitter·Δt·I)

    with ``(m_θ, P_θ)`` the moment equations from ``(x_k, 0)`` over the
    sampling interval ``Δt`` (``substeps`` RK4 steps). Unbiased in both the
    drift and ``ΣΣᵀ`` at coarse ``Δt`` for linear drifts (exact likelihood), and
    for a degenerate noise (``Σ`` on ``p`` only) ``P`` is still regular since
    ``q`` is driven through ``p``: the likelihood reads the positions too.
    ``jitter`` keeps ``P`` invertible when ``Σ_θ`` is degenerate and ``Δt``
    tiny.

    The moments are batched RK4 steps
    ([`transition_moments`][sphnn.nn.moments.transition_moments]; a model
    with a port reads the recorded ``u``). ``jacobian="stages"`` integrates
    the moment equations above (the numbers of [`predict`][sphnn.nn.likelihood.predict]);
    ``"start"`` freezes ``A`` and ``Σ_θ`` at ``x_k`` for ``P`` (``O(Δt²)``
    relative; identical for a linear drift with additive noise), and
    ``frozen=True`` also keeps ``A`` out of the gradient: the cheap variant
    network models train with by default ([`sphnn.nn.defaults`][sphnn.nn.defaults])."""
    from .moments import transition_moments

    K = _substeps(substeps)

    def fn(model, batch):
        _stochastic(model, "ekf_likelihood")
        n = batch.x.shape[-1]
        u = batch.u if getattr(model, "has_inputs", False) else None
        m, P = transition_moments(model, batch.t, batch.x, batch.dt, u, substeps=K,
                                  jacobian=jacobian, frozen=frozen)
        C = P + jitter * batch.dt[:, None, None] * jnp.eye(n)[None]
        return jnp.mean(gaussian_nll(batch.x_next - m, C))

    extra = "" if jacobian == "stages" else f", jacobian={jacobian}" + (", frozen" if frozen
                                                                           else "")
    return Loss(fn, name=f"ekf(substeps={K}{extra})")


# ------------------------------------------------------------------ filter
def _observation_matrix(observe, n: int):
    C = np.asarray(observe, dtype=float)
    if C.ndim == 1:  # indices of the observed components
        idx = np.asarray(observe, dtype=int)
        if idx.size == 0 or idx.min() < 0 or idx.max() >= n or len(set(idx.tolist())) != idx.size:
            raise ValueError(f"observe must be distinct state indices in [0, {n}), got "
                             f"{list(observe)}")
        C = np.eye(n)[idx]
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"observe must be indices or a (k, {n}) observation matrix, got shape "
                         f"{C.shape}")
    return C


def kalman_filter_loss(observe: Sequence[int] | Array | None = None, obs_noise=0.0, *,
                       period: float = 2.0, n_windows: int = 64, substeps: int = 4,
                       prior_std: float = 3.0, jitter: float = 1e-8) -> Loss:
    """Negative log-likelihood of partial, noisy observations by the extended
    Kalman filter, with the prediction step of
    [`ekf_likelihood`][sphnn.nn.likelihood.ekf_likelihood]::

        y_k = C x_k + v_k,  v_k ~ N(0, diag(obs_noise²))
        predict: (m, P) ← moment equations over Δt from (m, P)
        innovation: e = y_k − C m,  S = C P Cᵀ + V
        update: K = P Cᵀ S⁻¹,  m ← m + K e,  P ← (I − KC) P (I − KC)ᵀ + K V Kᵀ
        L = mean_windows (1/L) Σ_{k=1..L} −log N(e_k; 0, S_k)

    over windows of ``L = round(period/Δt)`` intervals of the data, each
    started from the update of a broad prior ``N(0, prior_std² I)`` with its
    first observation (so the sum is ``−log p(y_{1:L} | y_0)``).

    ``observe``: the observed state indices (e.g. ``[0]``: position only) or a
    ``(k, n)`` matrix ``C`` (``None``: everything observed). The data may hold
    the full state (the observed columns are taken) or only the ``k``
    observations. ``obs_noise``: the known measurement-noise standard
    deviation (a number or one per observation; 0 is allowed with full
    observations). The model's state dimension is ``n``; the filter infers the
    unobserved components."""
    K = _substeps(substeps)
    sd = np.atleast_1d(np.asarray(obs_noise, dtype=float))
    if np.any(sd < 0) or not np.all(np.isfinite(sd)):
        raise ValueError(f"obs_noise must be ≥ 0 and finite, got {obs_noise!r}")
    if prior_std <= 0:
        raise ValueError(f"prior_std must be > 0, got {prior_std!r}")

    def fn(model, batch):
        _stochastic(model, "kalman_filter_loss")
        win = batch.window
        if win is None:
            raise ValueError("kalman_filter_loss needs rollout windows in the batch (fit "
                             "provides them from the loss's period)")
        n = int(model.state_dim) if hasattr(model, "state_dim") else win.shape[-1]
        C = jnp.asarray(_observation_matrix(range(n) if observe is None else observe, n))
        k = C.shape[0]
        if win.shape[-1] == n:
            y = jnp.einsum("ij,wlj->wli", C, win)
        elif win.shape[-1] == k:
            y = win
        else:
            raise ValueError(f"kalman_filter_loss: the data has {win.shape[-1]} columns; "
                             f"expected the full state ({n}) or the {k} observations")
        V = jnp.diag(jnp.broadcast_to(jnp.asarray(sd, y.dtype) ** 2, (k,)))
        h_all = batch.dt[: win.shape[0]]
        eye = jnp.eye(n)

        def update(m, P, yk):
            S = C @ P @ C.T + V + jitter * jnp.eye(k)
            e = yk - C @ m
            G = jnp.linalg.solve(S, C @ P).T
            IKC = eye - G @ C
            return m + G @ e, IKC @ P @ IKC.T + G @ V @ G.T, gaussian_nll(e, S)

        def window(yw, t0, h):
            m, P, _ = update(jnp.zeros((n,), y.dtype), prior_std**2 * eye, yw[0])

            def step(carry, j):
                m, P = carry
                m, P = predict(model, t0 + j * h, m, h, P0=P, substeps=K)
                m, P, nll = update(m, P, yw[j + 1])
                return (m, 0.5 * (P + P.T)), nll

            _, nll = jax.lax.scan(step, (m, P), jnp.arange(yw.shape[0] - 1))
            return jnp.mean(nll)

        return jnp.mean(jax.vmap(window)(y, batch.window_t, h_all))

    what = "all" if observe is None else np.asarray(observe).tolist()
    return Loss(fn, name=f"kalman(observe={what}, obs_noise={sd.tolist()})",
                period=float(period), n_windows=int(n_windows))


def observed_only(data, observe: Sequence[int], obs_noise=0.0, *, key=None):
    """``data`` as a filter sees it: the components ``observe`` kept, with
    Gaussian measurement noise of standard deviation ``obs_noise`` added (a
    ``jax.random`` key is then required), the others set to zero; derivatives
    and energies dropped (they are not observed). The metadata record it."""
    from .data import Dataset

    n = data.state_dim
    idx = np.asarray(_observation_matrix(observe, n).argmax(axis=1))
    mask = np.zeros(n, bool)
    mask[idx] = True
    x = jnp.where(jnp.asarray(mask), data.x, 0.0)
    if np.any(np.asarray(obs_noise) > 0):
        if key is None:
            raise ValueError("observed_only: obs_noise > 0 needs a key (jax.random.key(seed))")
        sd = jnp.broadcast_to(jnp.asarray(obs_noise, x.dtype), (len(idx),))
        noise = jnp.zeros_like(x).at[..., idx].set(
            sd.reshape((1,) * (x.ndim - 1) + (-1,))  # one sd per observed component
            * jax.random.normal(key, x.shape[:-1] + (len(idx),), x.dtype))
        x = x + noise
    meta = {**data.meta, "observed": idx.tolist(), "obs_noise": np.asarray(obs_noise).tolist()}
    return Dataset(data.t, x, None, None, meta=meta, u=data.u)


__all__ = ["MomentField", "observed_only", "ekf_likelihood", "gaussian_nll", "kalman_filter_loss",
           "moment_system", "predict"]
