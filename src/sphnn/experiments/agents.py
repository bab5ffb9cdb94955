"""Experiment ``agents``: the ring of agents (paper §4.3), Monte Carlo vs its exact law.

The ring is linear with additive noise, so the law of ``Z_t`` is Gaussian with
known mean and covariance ([`sphnn.moments`][sphnn.moments]). Euler–Maruyama's own law is
also Gaussian, ``m ← (I + Ah) m``, ``P ← (I + Ah) P (I + Ah)ᵀ + SSᵀh``; the
Monte Carlo estimate is compared with both so that sampling error and
discretisation bias are seen separately.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .. import plots
from ..moments import gaussian_moments, linear_drift_matrix, quadratic_expectation
from ..simulate import simulate
from ..systems import agents_ring, agents_ring_initial
from .base import Claim, Context, Result
from .settings import Settings


@dataclass(frozen=True)
class AgentsSettings(Settings):
    """The settings of the ring of agents: the defaults are the quick profile."""

    N: int = 8
    paths: int = 2000
    t1: float = 5.0
    dt: float = 0.01
    big_N: int = 10_000

    @classmethod
    def full(cls):
        """The paper-sized profile."""
        return cls(N=20, paths=20000, t1=20.0, dt=0.005)


SETTINGS = AgentsSettings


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
    s = AgentsSettings.of(ctx)
    N = s.N
    paths = s.paths
    T = s.t1
    dt = s.dt
    big_N = s.big_N
    alpha, beta, sigma = 1.0, 0.5, 0.3
    save_every = max(1, round(0.1 / dt))
    system = agents_ring(N=N, alpha=alpha, beta=beta, sigma=sigma)
    x0 = agents_ring_initial(N)
    # The law needs only moments: stream them over chunks of paths (memory
    # O(chunk), not O(paths)); a few stored paths give the pathwise quantities.
    stats = simulate(system, x0, T, dt, key=ctx.key(0), n_paths=paths, save_every=save_every,
                     observe={"moments": "moments", "H": "H",
                              "mean_v": lambda _, z: z[N:].mean()},
                     chunk_size=min(paths, 4096), progress=ctx.progress).observed
    shown = simulate(system, x0, T, dt, key=ctx.key(2), n_paths=64, save_every=save_every,
                     keep_increments=False)
    x = np.asarray(shown.x)
    t = np.asarray(shown.t)

    ms, Ps = gaussian_moments(system, x0, shown.t)
    A = linear_drift_matrix(system)
    S = sigma * jnp.concatenate([jnp.zeros((N, N)), jnp.eye(N)])
    em_m, em_P = _em_moments(A, S @ S.T, x0, dt, round(T / dt), save_every)

    mx, mxx = stats["moments"]["x"], stats["moments"]["xx"]
    mc_mean = np.asarray(mx["mean"][-1])
    mc_cov = (np.asarray(mxx["mean"][-1]) - np.outer(mc_mean, mc_mean)) * paths / (paths - 1)
    se_mean = np.asarray(mx["se"][-1])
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
    var_mean_v = np.asarray(stats["mean_v"]["var"])
    H_mean, H_se = np.asarray(stats["H"]["mean"]), np.asarray(stats["H"]["se"])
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
        t, {"Monte Carlo E[H]": H_mean, "exact E[H]": H_exact},
        ctx.figures / "energy_vs_time.png",
        bands={"Monte Carlo E[H]": (H_mean - 2 * H_se, H_mean + 2 * H_se)},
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
              f"{H_mean[-1]:.3f} (MC)", bool(H_exact[-1] > H_exact[0])),
    ]
    metrics = {
        "N": N, "paths": paths, "conservation_max_abs": conservation,
        "z_mean_max": z_mean_em, "z_cov_max": z_cov_em, "em_cov_bias_rel": bias_cov,
        "var_mean_velocity_T": float(var_mean_v[-1]), "var_mean_velocity_exact": sigma**2 * T / N,
        "big_N": big_N, "big_N_seconds": round(big_time, 2),
        "big_N_conservation_max_abs": big_conservation,
    }
    config = {"N": N, "alpha": alpha, "beta": beta, "sigma": sigma, "t1": T, "dt": dt,
              "paths": paths, "stored_paths": 64, "moments": "streamed", "scheme": "euler_maruyama",
              "big_N": big_N}
    summary = (f"{paths} Euler–Maruyama paths (moments streamed over chunks; 64 stored "
               f"paths for the pathwise figures) of {N} agents on a ring (α={alpha}, β={beta}, "
               f"σ={sigma}) up to t={T:g}, compared with the exact Gaussian law; plus a run "
               f"with N={big_N} agents ({big_time:.1f} s for 16 paths over t ∈ [0, 1]).")
    return Result(config, metrics, claims, [f"figures/{f.name}" for f in figs], summary)
