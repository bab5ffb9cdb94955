"""Experiment ``agents``: the ring of agents (paper §4.3), Monte Carlo vs its exact law.

The ring is linear with additive noise, so the law of ``Z_t`` is Gaussian with
known mean and covariance (:mod:`sphnn.moments`). Euler–Maruyama's own law is
also Gaussian, ``m ← (I + Ah) m``, ``P ← (I + Ah) P (I + Ah)ᵀ + SSᵀh``; the
Monte Carlo estimate is compared with both so that sampling error and
discretisation bias are seen separately.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import plots
from ..moments import gaussian_moments, linear_drift_matrix, quadratic_expectation
from ..simulate import simulate
from ..systems import agents_ring, agents_ring_initial
from .base import Claim, Context, Result


def _em_moments(A, SS, x0, h, n_steps, save_every):
    Phi = jnp.eye(A.shape[0]) + A * h
    Qd = SS * h

    def step(carry, _):
        m, P = carry
        return (Phi @ m, Phi @ P @ Phi.T + Qd), None

    def interval(carry, _):
        carry, _ = jax.lax.scan(step, carry, None, save_every)
        return carry, carry

    init = (x0, jnp.zeros_like(A))
    _, (ms, Ps) = jax.lax.scan(interval, init, None, n_steps // save_every)
    return jnp.concatenate([x0[None], ms]), jnp.concatenate([init[1][None], Ps])


def run(ctx: Context) -> Result:
    N = ctx.setting("N", 8, 20)
    paths = ctx.setting("paths", 2000, 20000)
    T = ctx.setting("t1", 5.0, 20.0)
    dt = ctx.setting("dt", 0.01, 0.005)
    big_N = ctx.setting("big_N", 10_000, 10_000)
    alpha, beta, sigma = 1.0, 0.5, 0.3
    save_every = max(1, round(0.1 / dt))
    sys = agents_ring(N=N, alpha=alpha, beta=beta, sigma=sigma)
    x0 = agents_ring_initial(N)
    traj = simulate(sys, x0, T, dt, key=ctx.key(0), n_paths=paths, save_every=save_every,
                    keep_increments=False, progress=ctx.progress)
    x = np.asarray(traj.x)
    t = np.asarray(traj.t)

    ms, Ps = gaussian_moments(sys, x0, traj.t)
    A = linear_drift_matrix(sys)
    S = sigma * jnp.concatenate([jnp.zeros((N, N)), jnp.eye(N)])
    em_m, em_P = _em_moments(A, S @ S.T, x0, dt, round(T / dt), save_every)

    mc_mean = x[:, -1].mean(0)
    mc_cov = np.cov(x[:, -1].T)
    se_mean = x[:, -1].std(0, ddof=1) / np.sqrt(paths)
    z_mean_em = float(np.max(np.abs(mc_mean - np.asarray(em_m[-1])) / se_mean))
    # Covariance entries: standard error of a sample covariance ≈ sqrt((P_ii P_jj + P_ij²)/n)
    Pe = np.asarray(em_P[-1])
    se_cov = np.sqrt((np.outer(np.diag(Pe), np.diag(Pe)) + Pe**2) / paths)
    z_cov_em = float(np.max(np.abs(mc_cov - Pe) / se_cov))
    bias_cov = float(np.max(np.abs(Pe - np.asarray(Ps[-1]))) / np.max(np.abs(Ps[-1])))
    total_Q = x[:, :, :N].sum(-1)
    conservation = float(np.max(np.abs(total_Q - total_Q[:, :1])))
    # Rounding only: each step adds Σ_n (p_{n+1} − p_n) dt = 0 up to a few ulps.
    eps = float(np.finfo(x.dtype).eps)
    tol = lambda n_agents, steps: 100 * eps * n_agents * np.sqrt(steps)
    mean_v = x[:, :, N:].mean(-1)
    var_mean_v = mean_v.var(0, ddof=1)
    H = np.asarray(jax.vmap(jax.vmap(sys.hamiltonian))(traj.x))
    Q = np.diag(np.concatenate([np.full(N, alpha**2), np.ones(N)]))
    H_exact = np.asarray(quadratic_expectation(jnp.asarray(Q), ms, Ps))

    start = time.perf_counter()
    big = agents_ring(N=big_N, alpha=alpha, beta=beta, sigma=sigma)
    big_traj = simulate(big, agents_ring_initial(big_N), 1.0, dt, key=ctx.key(1), n_paths=16,
                        save_every=round(1.0 / dt), keep_increments=False)
    big_time = time.perf_counter() - start
    big_Q = np.asarray(big_traj.x[:, :, :big_N].sum(-1))
    big_conservation = float(np.max(np.abs(big_Q - big_Q[:, :1])))

    figs = []
    figs.append(plots.energy_vs_time(
        t, {"Monte Carlo Var(mean velocity)": var_mean_v, "σ² t / N (exact)": sigma**2 * t / N},
        ctx.figures / "mean_velocity_variance.png", ylabel="variance",
        title="the mean velocity is a Brownian motion"))
    figs.append(plots.energy_vs_time(
        t, {"Monte Carlo E[H]": H.mean(0), "exact E[H]": H_exact},
        ctx.figures / "energy_vs_time.png",
        bands={"Monte Carlo E[H]": (H.mean(0) - 2 * H.std(0) / np.sqrt(paths),
                                    H.mean(0) + 2 * H.std(0) / np.sqrt(paths))},
        title="E[H(Z_t)] of the ring: Monte Carlo (±2 s.e.) vs exact"))
    figs.append(plots.covariance_comparison(
        mc_cov, np.asarray(Ps[-1]), ctx.figures / "covariance_at_T.png",
        title=f"covariance of Z at t = {T:g}"))
    figs.append(plots.paths_vs_time(
        t, x[:5, :, N], ctx.figures / "velocity_paths.png", ylabel="p₁(t)",
        title="velocity of agent 1, five paths"))

    claims = [
        Claim("Σ Q_n is conserved (ring length)", "conserved on every path",
              f"max drift {conservation:.2e} (N={N}), {big_conservation:.2e} (N={big_N})",
              conservation < tol(N, T / dt) and big_conservation < tol(big_N, 1.0 / dt),
              f"rounding tolerance 100·eps·N·√steps, eps = {eps:.1e}"),
        Claim("the law is Gaussian with known mean and covariance",
              "converges to a normal law with known moments",
              f"max |z| of MC mean {z_mean_em:.2f}, of covariance {z_cov_em:.2f} "
              f"(vs Euler–Maruyama's exact law)", z_mean_em < 4.5 and z_cov_em < 4.5,
              f"EM's O(h) covariance bias vs the exact OU law: {bias_cov:.1e} relative"),
        Claim("E[H] can increase with time", "its expectation could increase with time",
              f"E[H] {H_exact[0]:.3f} → {H_exact[-1]:.3f} (exact), "
              f"{H.mean(0)[-1]:.3f} (MC)", bool(H_exact[-1] > H_exact[0])),
    ]
    metrics = {
        "N": N, "paths": paths, "conservation_max_abs": conservation,
        "z_mean_max": z_mean_em, "z_cov_max": z_cov_em, "em_cov_bias_rel": bias_cov,
        "var_mean_velocity_T": float(var_mean_v[-1]), "var_mean_velocity_exact": sigma**2 * T / N,
        "big_N": big_N, "big_N_seconds": round(big_time, 2),
        "big_N_conservation_max_abs": big_conservation,
    }
    config = {"N": N, "alpha": alpha, "beta": beta, "sigma": sigma, "t1": T, "dt": dt,
              "paths": paths, "scheme": "euler_maruyama", "big_N": big_N}
    summary = (f"{paths} Euler–Maruyama paths of {N} agents on a ring (α={alpha}, β={beta}, "
               f"σ={sigma}) up to t={T:g}, compared with the exact Gaussian law; plus a run "
               f"with N={big_N} agents ({big_time:.1f} s for 16 paths over t ∈ [0, 1]).")
    return Result(config, metrics, claims, [f"figures/{f.name}" for f in figs], summary)
