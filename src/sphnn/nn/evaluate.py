"""Evaluation of learned models: rollouts from test initial states and metrics.

Deterministic models are integrated with 16 RK4 steps per sampling interval
(or Diffrax's adaptive ``Tsit5``) on the test time grid, as Desai et al.
integrate theirs with an accurate ODE solver; stochastic
models are simulated with :func:`sphnn.simulate` on their ``as_system()``.

Metrics (Desai et al.): the state MSE ``(1/2N) Σ ((q − q̂)² + (p − p̂)²)``, i.e.
the mean over trajectories, times and components of the squared error, and
the energy MSE ``mean (H(x) − H(x̂))²`` under the true Hamiltonian; the mean
absolute error over time ``MAE(t)``; for stochastic models the learned
``Σ_θΣ_θᵀ`` against the true one and the law of the learned SDE (mean and
variance over time) against the data.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .data import Dataset, integrate_grid


@eqx.filter_jit
def _ode_rollout(model, x0, ts, rtol, atol):
    import diffrax

    term = diffrax.ODETerm(lambda t, x, args: model.drift(t, x))
    ctrl = diffrax.PIDController(rtol=rtol, atol=atol)

    def one(x):
        sol = diffrax.diffeqsolve(term, diffrax.Tsit5(), ts[0], ts[-1], (ts[1] - ts[0]) / 4, x,
                                  saveat=diffrax.SaveAt(ts=ts), stepsize_controller=ctrl,
                                  max_steps=None, throw=False)
        return sol.ys

    return jax.vmap(one)(x0)


def rollout(
    model,
    x0: Float[Array, "P n"],
    t: Float[Array, " T"],
    *,
    rtol: float | None = None,
    atol: float | None = None,
    key: PRNGKeyArray | None = None,
    paths_per_state: int = 1,
    substeps: int = 16,
    scheme: str | None = None,
    method: str = "rk4",
    sde_substeps: int = 10,
) -> Float[Array, "paths T n"]:
    """Trajectories of a learned model from ``x0`` on the times ``t``.

    Deterministic: ``substeps`` RK4 steps per interval of the (uniform) grid
    ``t`` (``method="rk4"``), or Diffrax's adaptive ``Tsit5`` to
    ``rtol = atol = 1e-9`` (float64; 1e-6 in float32) on any grid
    (``method="diffrax"``); returns ``(P, T, n)``. Stochastic: ``paths_per_state``
    paths per initial state (``(P·k, T, n)``, state-major) by
    :func:`sphnn.simulate` with ``sde_substeps`` steps per interval of ``t``
    (uniform) and ``scheme`` (Heun for a Stratonovich model, else
    Euler–Maruyama)."""
    x0 = jnp.atleast_2d(jnp.asarray(x0, float))
    t = jnp.asarray(t, float)
    if not getattr(model, "is_stochastic", False):
        if method == "rk4":
            _uniform(t)
            return integrate_grid(model.drift, x0, t, substeps)
        if method != "diffrax":
            raise ValueError(f"method must be 'rk4' or 'diffrax', got {method!r}")
        tol = 1e-9 if x0.dtype == jnp.float64 else 1e-6
        return _ode_rollout(model, x0, t, rtol or tol, atol or tol)
    from ..simulate import simulate

    dts = _uniform(t)
    if key is None:
        raise ValueError("a stochastic rollout needs a key (jax.random.key(seed))")
    sys = model.as_system()
    if scheme is None:
        scheme = "heun" if sys.convention == "stratonovich" else "euler_maruyama"
    X0 = jnp.repeat(x0, paths_per_state, axis=0)
    traj = simulate(sys, X0, float(t[-1]), float(dts[0]) / sde_substeps, key=key, scheme=scheme,
                    save_every=sde_substeps, t0=float(t[0]), keep_increments=False,
                    progress=False)
    return traj.x


def _uniform(t):
    dts = np.diff(np.asarray(t))
    if not np.allclose(dts, dts[0], rtol=1e-4, atol=0.0):
        raise ValueError("this rollout needs a uniform time grid (use method='diffrax')")
    return dts


def state_mse(x_true: Float[Array, "P T n"], x_pred: Float[Array, "P T n"]) -> float:
    """Desai et al.'s state MSE ``(1/2N) Σ ((q − q̂)² + (p − p̂)²)``: the mean
    over trajectories, times and the ``n`` components of the squared error."""
    return float(jnp.mean((jnp.asarray(x_true) - jnp.asarray(x_pred)) ** 2))


def energy_mse(hamiltonian, x_true, x_pred) -> float:
    """``mean (H(x) − H(x̂))²`` over trajectories and times under the true ``H``."""
    H = jax.vmap(jax.vmap(hamiltonian))
    return float(jnp.mean((H(jnp.asarray(x_true)) - H(jnp.asarray(x_pred))) ** 2))


def mae_over_time(x_true, x_pred) -> Float[Array, "T n"]:
    """Mean absolute error per time and component, averaged over trajectories."""
    return jnp.mean(jnp.abs(jnp.asarray(x_true) - jnp.asarray(x_pred)), axis=0)


def diffusion_error(model, system, x: Float[Array, "k n"], t: float = 0.0) -> dict:
    """Learned ``Σ_θΣ_θᵀ`` against the true ``ΣΣᵀ`` at the states ``x``.

    ``Σ`` itself is identified only up to an orthogonal factor, so the
    comparison is of the diffusion matrices: ``rel_error`` is
    ``mean ‖Σ_θΣ_θᵀ − ΣΣᵀ‖_F / mean ‖ΣΣᵀ‖_F``; ``std_true`` and
    ``std_learned`` are the per-component noise amplitudes
    ``√diag(ΣΣᵀ)`` averaged over the states."""
    from ..structure import as_dense

    x = jnp.atleast_2d(jnp.asarray(x, float))
    S_hat = jax.vmap(lambda z: model.diffusion(t, z))(x)
    S = jax.vmap(lambda z: as_dense(system.diffusion(t, z)))(x)
    D_hat = jnp.einsum("bik,bjk->bij", S_hat, S_hat)
    D = jnp.einsum("bik,bjk->bij", S, S)
    num = jnp.mean(jnp.linalg.norm(D_hat - D, axis=(-2, -1)))
    den = jnp.mean(jnp.linalg.norm(D, axis=(-2, -1)))
    std_hat = jnp.mean(jnp.sqrt(jnp.clip(jnp.diagonal(D_hat, axis1=-2, axis2=-1), 0)), 0)
    std = jnp.mean(jnp.sqrt(jnp.clip(jnp.diagonal(D, axis1=-2, axis2=-1), 0)), 0)
    return {"rel_error": float(num / den) if float(den) > 0 else math.inf,
            "std_true": np.asarray(std).tolist(), "std_learned": np.asarray(std_hat).tolist()}


def law_comparison(model, data: Dataset, *, key: PRNGKeyArray, paths_per_state: int = 20,
                   substeps: int = 10) -> dict:
    """The law of the learned SDE against the data: simulate ``paths_per_state``
    paths of the model from each trajectory's initial state and compare the
    mean and variance over paths at every time with those of the data.

    Returns the per-time ``mean_true, mean_model, var_true, var_model``
    (``(T, n)``) and their RMS differences relative to the data's RMS."""
    t = np.asarray(data.t[0])
    xs = rollout(model, data.x[:, 0], t, key=key, paths_per_state=paths_per_state,
                 sde_substeps=substeps)
    m_true, v_true = jnp.mean(data.x, 0), jnp.var(data.x, 0)
    m_mod, v_mod = jnp.mean(xs, 0), jnp.var(xs, 0)
    rel = lambda a, b: float(jnp.sqrt(jnp.mean((a - b) ** 2)) / jnp.sqrt(jnp.mean(b**2)))
    return {"t": t, "mean_true": m_true, "mean_model": m_mod, "var_true": v_true,
            "var_model": v_mod, "mean_rel_error": rel(m_mod, m_true),
            "var_rel_error": rel(v_mod, v_true)}


def evaluate(model, test: Dataset, system=None, *, key: PRNGKeyArray | None = None,
             paths_per_state: int = 20) -> dict:
    """Roll the model out from the test initial states on the test time grid and
    report ``state_mse``, ``energy_mse`` (when the true system is known),
    ``mae`` (the time-averaged MAE) and ``mae_t`` (``(T, n)`` as a list). For a
    stochastic model with a known system, also ``sigma`` (see
    :func:`diffusion_error`) and ``law`` (see :func:`law_comparison`)."""
    t = test.t[0]
    if not np.allclose(np.asarray(test.t), np.asarray(t)[None]):
        raise ValueError("evaluate needs all test trajectories on the same time grid")
    key = jax.random.key(0) if key is None else key
    k1, k2 = jax.random.split(key)
    out: dict = {"n_test": test.n_traj, "t1": float(t[-1]), "model": type(model).__name__}
    if getattr(model, "is_stochastic", False):
        law = law_comparison(model, test, key=k1, paths_per_state=paths_per_state)
        out["mean_state_mse"] = state_mse(test.x.mean(0), law["mean_model"])
        out["law"] = {"mean_rel_error": law["mean_rel_error"],
                      "var_rel_error": law["var_rel_error"]}
        if system is not None:
            states = test.x.reshape(-1, test.state_dim)[:: max(1, test.x.shape[1] // 50)]
            out["sigma"] = diffusion_error(model, system, states)
        pred = integrate_grid(_DriftOnly(model).drift, test.x[:, 0], t, 16)
    else:
        pred = rollout(model, test.x[:, 0], t)
    out["state_mse"] = state_mse(test.x, pred)
    mae_t = mae_over_time(test.x, pred)
    out["mae"] = float(jnp.mean(mae_t))
    out["mae_t"] = np.asarray(mae_t).tolist()
    if system is not None:
        out["energy_mse"] = energy_mse(system.hamiltonian, test.x, pred)
    out["finite"] = bool(jnp.all(jnp.isfinite(pred)))
    return out


class _DriftOnly(eqx.Module):
    """The noise-free flow of a stochastic model (its Itô drift as an ODE)."""

    model: eqx.Module

    def drift(self, t, x):
        return self.model.drift(t, x)


__all__ = ["diffusion_error", "energy_mse", "evaluate", "law_comparison", "mae_over_time",
           "rollout", "state_mse"]
