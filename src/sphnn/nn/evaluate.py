"""Evaluation of learned models: rollouts from test initial states and metrics.

Every rollout runs on the model's ``as_system()`` (a learned model is a
system): deterministic models with 16 RK4 steps per sampling interval through
[`sphnn.solve`][sphnn.solve.solve] (or Diffrax's adaptive ``Tsit5``,
[`sphnn.solve_adaptive`][sphnn.solve_adaptive]) on the test time grid, as Desai et al.
integrate theirs with an accurate ODE solver; stochastic models with
[`sphnn.simulate`][sphnn.simulate.simulate].

Metrics (Desai et al.): the state MSE ``(1/2N) Σ ((q − q̂)² + (p − p̂)²)``, i.e.
the mean over trajectories, times and components of the squared error, and
the energy MSE ``mean (H(x) − H(x̂))²`` under the true Hamiltonian; the mean
absolute error over time ``MAE(t)``; for stochastic models the learned
``Σ_θΣ_θᵀ`` against the true one and the law of the learned SDE (mean and
variance over time) against the data.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from ..simulate import simulate
from ..solve import solve, solve_adaptive
from .data import Dataset
from .excitation import replay


def rollout(
    model,
    x0: Float[ArrayLike, "P n"] | Float[ArrayLike, " n"],
    t: Float[ArrayLike, " T"],
    *,
    rtol: float | None = None,
    atol: float | None = None,
    key: PRNGKeyArray | None = None,
    paths_per_state: int = 1,
    substeps: int = 16,
    scheme: str | None = None,
    method: str = "rk4",
    sde_substeps: int = 10,
    u: Float[ArrayLike, "P T m"] | None = None,
) -> Float[Array, "paths T n"]:
    """Trajectories of a learned model from ``x0`` on the times ``t``.

    Deterministic: ``substeps`` RK4 steps per interval of the (uniform) grid
    ``t`` (``method="rk4"``), or Diffrax's adaptive ``Tsit5`` to
    ``rtol = atol = 1e-9`` (float64; 1e-6 in float32) on any grid
    (``method="diffrax"``); returns ``(P, T, n)``. Stochastic: ``paths_per_state``
    paths per initial state (``(P·k, T, n)``, state-major) by
    [`sphnn.simulate`][sphnn.simulate.simulate] with ``sde_substeps`` steps per interval of ``t``
    (uniform) and ``scheme`` (Heun for a Stratonovich model, else
    Euler–Maruyama). ``u``: recorded inputs ``(P, T, m)`` of a model with an
    input port, one row per initial state, held over each interval of ``t``
    ([`sphnn.nn.excitation.replay`][sphnn.nn.excitation.replay])."""
    x0 = jnp.atleast_2d(jnp.asarray(x0, float))
    t = jnp.asarray(t, float)
    if not getattr(model, "is_stochastic", False):
        return flow(model.as_system(), x0, t, rtol=rtol, atol=atol, substeps=substeps,
                    method=method, u=u)
    dts = _uniform(t)
    if key is None:
        raise ValueError("a stochastic rollout needs a key (jax.random.key(seed))")
    system = model.as_system()
    if scheme is None:
        scheme = "heun" if system.convention == "stratonovich" else "euler_maruyama"
    X0 = jnp.repeat(x0, paths_per_state, axis=0)
    if u is not None:
        return replay(system, jnp.repeat(jnp.asarray(u, float), paths_per_state, axis=0), X0,
                      float(t[0]), float(dts[0]), key=key, substeps=sde_substeps, scheme=scheme)
    traj = simulate(system, X0, float(t[-1]), float(dts[0]) / sde_substeps, key=key, scheme=scheme,
                    save_every=sde_substeps, t0=float(t[0]), keep_increments=False,
                    progress=False)
    return traj.x


def flow(system, x0: Float[ArrayLike, "P n"] | Float[ArrayLike, " n"], t: Float[ArrayLike, " T"],
         *, substeps: int = 16, method: str = "rk4", rtol: float | None = None,
         atol: float | None = None, u: Float[ArrayLike, "P T m"] | None = None
         ) -> Float[Array, "P T n"]:
    """The noise-free flow of ``system`` (``system.noise_free()``) from ``x0`` on
    the times ``t``: ``substeps`` RK4 steps per interval of a uniform grid
    (``method="rk4"``) or Diffrax's adaptive ``Tsit5`` to ``rtol = atol = 1e-9``
    (float64; 1e-6 in float32) on any grid (``method="diffrax"``). ``u``:
    recorded inputs ``(P, T, m)``, held over each interval (RK4 only)."""
    system = system.noise_free()
    if u is not None:
        if method != "rk4":
            raise ValueError("recorded inputs are replayed with method='rk4' (held over each "
                             f"interval of the grid), got method={method!r}")
        dts = _uniform(t)
        return replay(system, u, jnp.atleast_2d(jnp.asarray(x0, float)), float(t[0]),
                      float(dts[0]), substeps=substeps)
    if method == "rk4":
        dts = _uniform(t)
        return solve(system, x0, float(t[-1]), float(dts[0]) / substeps, scheme="rk4",
                     save_every=substeps, t0=float(t[0])).x
    if method != "diffrax":
        raise ValueError(f"method must be 'rk4' or 'diffrax', got {method!r}")
    tol = 1e-9 if x0.dtype == jnp.float64 else 1e-6
    return solve_adaptive(system, x0, t, rtol=rtol or tol, atol=atol or tol, throw=False)


def _uniform(t):
    dts = np.diff(np.asarray(t))
    if not np.allclose(dts, dts[0], rtol=1e-4, atol=0.0):
        raise ValueError("this rollout needs a uniform time grid (use method='diffrax')")
    return dts


def state_mse(x_true: Float[ArrayLike, "*shape"], x_pred: Float[ArrayLike, "*shape"]) -> float:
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


def diffusion_error(model, system, x: Float[ArrayLike, "k n"] | Float[ArrayLike, " n"],
                    t: float = 0.0) -> dict:
    """Learned ``Σ_θΣ_θᵀ`` against the true ``ΣΣᵀ`` at the states ``x``.

    ``Σ`` itself is identified only up to an orthogonal factor, so the
    comparison is of the diffusion matrices: ``rel_error`` is
    ``mean ‖Σ_θΣ_θᵀ − ΣΣᵀ‖_F / mean ‖ΣΣᵀ‖_F``; ``std_true`` and
    ``std_learned`` are the per-component noise amplitudes
    ``√diag(ΣΣᵀ)`` averaged over the states."""
    from ..structure import as_dense

    if not getattr(model, "is_stochastic", False):
        raise ValueError(f"diffusion_error compares a learned noise Σ_θ, and "
                         f"{type(model).__name__} is deterministic (it has none); train a "
                         f"StochasticPHNN to learn Σ")
    if not getattr(system, "noise_dim", 0):
        raise ValueError("diffusion_error: the reference system has no noise Σ to compare with")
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
                   substeps: int = 10, system=None) -> dict:
    """The law of the learned SDE against the truth, **per initial state**.

    The trajectories of ``data`` are grouped by initial state (identical
    ``x₀``); from each, ``paths_per_state`` paths of the model are simulated,
    and their mean and variance at every time are compared with the truth's
    *from the same initial state*: those of ``paths_per_state`` paths of
    ``system`` when it is given, else those of the data's paths from that state
    (which needs several per state). Pooling paths from different initial
    states would compare mixtures instead, where the spread of the initial
    states hides errors in the noise. For a model with an input port and
    data with recorded inputs, a group shares its initial state *and* its
    input sequence, and every path (model and ``system``) is driven by it.

    Returns ``t``; per-state moments ``mean_true, mean_model, var_true,
    var_model`` (``(S, T, n)``); ``mean_rel_error`` and ``var_rel_error``, the RMS
    over states, times and components of the per-state differences relative
    to the RMS of the true per-state moments (``None`` when no truth per state
    is available); ``calibration``: the mean over the data's samples of
    ``(x − m_model)² / v_model`` (≈ 1 for a right model, ≫ 1 when the model's
    spread is too narrow or its mean off) and ``coverage``, the fraction of
    data samples inside the model's ±1.96 σ band (≈ 0.95); ``n_states``,
    ``paths_per_state`` and ``truth`` (``"system"``, ``"data"`` or ``None``)."""
    t = np.asarray(data.t[0])
    x = np.asarray(data.x, dtype=np.float64)  # moments in float64 whatever JAX runs in
    u = recorded_inputs(model, data)
    start = x[:, 0] if u is None else np.concatenate([x[:, 0], u.reshape(len(u), -1)], 1)
    _, first, group = np.unique(start, axis=0, return_index=True, return_inverse=True)
    group = np.asarray(group).reshape(-1)
    x0 = x[first, 0]
    u0 = None if u is None else u[first]
    S = x0.shape[0]
    k_model, k_true = key, jax.random.fold_in(key, 1)
    xs = np.asarray(rollout(model, jnp.asarray(x0), t, key=k_model,
                            paths_per_state=paths_per_state, sde_substeps=substeps, u=u0),
                    dtype=np.float64)
    xs = xs.reshape(S, paths_per_state, *xs.shape[1:])
    m_mod, v_mod = xs.mean(1), xs.var(1)
    truth = None
    m_true = v_true = None
    if system is not None:
        dts = _uniform(t)
        X0 = jnp.repeat(jnp.asarray(x0), paths_per_state, axis=0)
        if u0 is None:
            ref = simulate(system, X0, float(t[-1]), float(dts[0]) / substeps, key=k_true,
                           save_every=substeps, t0=float(t[0]), keep_increments=False,
                           progress=False).x
        else:
            ref = replay(system, jnp.repeat(jnp.asarray(u0), paths_per_state, axis=0), X0,
                         float(t[0]), float(dts[0]), key=k_true, substeps=substeps,
                         scheme="heun" if system.convention == "stratonovich"
                         else "euler_maruyama")
        xr = np.asarray(ref, dtype=np.float64).reshape(S, paths_per_state, *xs.shape[2:])
        m_true, v_true, truth = xr.mean(1), xr.var(1), "system"
    elif np.all(np.bincount(group, minlength=S) >= 2):
        m_true = np.stack([x[group == s].mean(0) for s in range(S)])
        v_true = np.stack([x[group == s].var(0) for s in range(S)])
        truth = "data"
    rel = lambda a, b: float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2)))
    z2 = (x - m_mod[group]) ** 2 / np.maximum(v_mod[group], 1e-300)
    inside = z2[:, 1:] <= 1.96**2  # the common initial state has no spread
    return {"t": t, "mean_true": m_true, "mean_model": m_mod, "var_true": v_true,
            "var_model": v_mod,
            "mean_rel_error": None if truth is None else rel(m_mod, m_true),
            "var_rel_error": None if truth is None else rel(v_mod[:, 1:], v_true[:, 1:]),
            "calibration": float(np.mean(z2[:, 1:])), "coverage": float(np.mean(inside)),
            "n_states": S, "paths_per_state": paths_per_state, "truth": truth}


def drift_error(model, system, x: Float[ArrayLike, "k n"] | Float[ArrayLike, " n"],
                t: float = 0.0, u: Float[ArrayLike, "k m"] | None = None) -> dict:
    """Learned drift against the true one at the states ``x`` (and, for a
    model with an input port, the recorded inputs ``u``): ``rel_error`` is
    the relative RMS ``‖f_θ − f‖ / ‖f‖`` over states and components,
    ``rel_error_per_component`` the same per component."""
    x = jnp.atleast_2d(jnp.asarray(x, float))
    if u is None:
        f_hat = np.asarray(jax.vmap(lambda z: model.drift(t, z))(x))
        f = np.asarray(jax.vmap(lambda z: system.drift(t, z))(x))
    else:
        u = jnp.reshape(jnp.asarray(u, float), (x.shape[0], -1))
        f_hat = np.asarray(jax.vmap(lambda z, v: model.drift(t, z, v))(x, u))
        f = np.asarray(jax.vmap(lambda z, v: system.drift(t, z, v))(x, u))
    per = np.sqrt(np.mean((f_hat - f) ** 2, 0) / np.maximum(np.mean(f**2, 0), 1e-300))
    return {"rel_error": float(np.sqrt(np.mean((f_hat - f) ** 2) / np.mean(f**2))),
            "rel_error_per_component": per.tolist()}


def recorded_inputs(model, data: Dataset) -> np.ndarray | None:
    """The data's recorded inputs ``(N, T, m)`` when ``model`` has an input port
    ([`PortedPHNN`][sphnn.nn.PortedPHNN]) and the data carry them, else ``None``."""
    if not getattr(model, "has_inputs", False) or data.u is None:
        return None
    u = np.asarray(data.u, dtype=np.float64)
    if u.shape[-1] != model.input_dim:
        raise ValueError(f"the model has {model.input_dim} input(s) but the data record "
                         f"{u.shape[-1]}")
    return u


def evaluate(model, test: Dataset, system=None, *, key: PRNGKeyArray | None = None,
             paths_per_state: int = 100) -> dict:
    """Roll the model out from the test initial states on the test time grid and
    report ``state_mse``, ``energy_mse`` (when the true system is known),
    ``mae`` (the time-averaged MAE) and ``mae_t`` (``(T, n)`` as a list); with a
    known system also ``drift`` (see [`drift_error`][sphnn.nn.evaluate.drift_error], at the test
    states). For a stochastic model: ``law`` (see
    [`law_comparison`][sphnn.nn.evaluate.law_comparison], per initial state, against the system when
    known), ``mean_state_mse`` (the model's mean path against the true one, or the data) and, with a
    known system, ``sigma`` (see [`diffusion_error`][sphnn.nn.evaluate.diffusion_error]). The same
    ``key`` gives the same numbers.
    ``paths_per_state`` sets the Monte Carlo floor of the law errors: two variance estimates from
    ``P`` paths each differ by about ``2/√P`` of the variance (0.2 at the default 100) even for a
    perfect model.

    A model with an input port is driven by the test data's recorded inputs
    (held over each sampling interval, as in training) in every rollout, and
    so is ``system``; ``inputs`` says which: ``"recorded"``, ``"none"`` (a
    ported model on data without inputs: unforced) or ``"ignored"`` (the
    data's inputs, for a model without a port)."""
    t = test.t[0]
    if not np.allclose(np.asarray(test.t), np.asarray(t)[None]):
        raise ValueError("evaluate needs all test trajectories on the same time grid")
    key = jax.random.key(0) if key is None else key
    k1, k2 = jax.random.split(key)
    out: dict = {"n_test": test.n_traj, "t1": float(t[-1]), "model": type(model).__name__}
    stride = max(1, test.x.shape[1] // 50)
    states = test.x.reshape(-1, test.state_dim)[::stride]
    u = recorded_inputs(model, test)
    if getattr(model, "has_inputs", False):
        out["inputs"] = "none" if u is None else "recorded"
    elif test.u is not None:
        out["inputs"] = "ignored"
    u_states = None if u is None else u.reshape(-1, u.shape[-1])[::stride]
    if getattr(model, "is_stochastic", False):
        law = law_comparison(model, test, key=k1, paths_per_state=paths_per_state,
                             system=system)
        if law["mean_true"] is not None:  # per initial state
            out["mean_state_mse"] = state_mse(law["mean_true"], law["mean_model"])
        else:  # one data path per state: the mean over the test set
            out["mean_state_mse"] = state_mse(np.asarray(test.x).mean(0),
                                              law["mean_model"].mean(0))
        out["law"] = {k: law[k] for k in ("mean_rel_error", "var_rel_error", "calibration",
                                          "coverage", "n_states", "paths_per_state", "truth")}
        if system is not None:
            out["sigma"] = diffusion_error(model, system, states)
        pred = flow(model.as_system(), test.x[:, 0], t, u=u)
    else:
        pred = rollout(model, test.x[:, 0], t, u=u)
    if system is not None:
        out["drift"] = drift_error(model, system, states, u=u_states)
    out["state_mse"] = state_mse(test.x, pred)
    mae_t = mae_over_time(test.x, pred)
    out["mae"] = float(jnp.mean(mae_t))
    out["mae_t"] = np.asarray(mae_t).tolist()
    if system is not None:
        out["energy_mse"] = energy_mse(system.hamiltonian, test.x, pred)
    out["finite"] = bool(jnp.all(jnp.isfinite(pred)))
    return out


__all__ = ["diffusion_error", "drift_error", "energy_mse", "evaluate", "flow", "law_comparison",
           "mae_over_time", "recorded_inputs", "rollout", "state_mse"]
