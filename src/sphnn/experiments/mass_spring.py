"""Experiment ``mass-spring``: ``L_qp`` vs ``L_DDpHNN`` on the damped mass-spring (paper §5).

System: ``H = (q² + p²)/2``, damping ``c = 0.3`` on p and, for the stochastic
data, additive noise ``σ = 0.1`` on p (``dp = (−q − c p) dt + σ dW``).

Data (one set of initial states ``x₀ ~ U[−1, 1]²``, Desai et al.: 25
trajectories on ``t ∈ [0, 30]`` sampled every ``Δt = 0.1``; split 80/10/10
by trajectory, the same split for both data sets):

- ``L_qp`` is trained on the noise-free system (``σ = 0``) with its exact
  derivatives ``(q̇, ṗ)`` at the sampled states, as Desai et al. did;
- ``L_DDpHNN`` is trained on Euler–Maruyama paths of the SDE (10 substeps per
  sampling interval) from the same initial states, using only the observed
  increments ``ΔX`` over ``Δt`` (no derivatives).

Models: the Desai PHNN of paper eq. (40) (learned ``H``, free damping ``N``,
no force network: the system is unforced) with ``qp_loss``; the DDpHNN, a
[`StochasticPHNN`][sphnn.nn.StochasticPHNN] (canonical ``J``, constant ``R = LLᵀ``,
state-dependent diagonal ``Σ_θ(x)``, as the paper's; ``state_noise=False``
for a constant one) with the paper's uncentred
``drift_diffusion_loss(λ, α)``. Two comparison fits isolate the two effects
the measurements show: the same DDpHNN with the *centred* second moment
(``ΔX − f̂Δt`` in place of ``ΔX``; the paper's form has the mean
``ΣΣᵀΔt + ffᵀΔt²`` and so over-estimates ``ΣΣᵀ`` by ``ffᵀΔt``), and the PHNN
with ``qp_loss`` on the *noisy* paths' finite differences (whose noise floor is
``σ²/Δt``, against ``σ²`` for ``L_DDpHNN``: the ratio of the two loss values
is ``1/Δt`` whatever the models learned).

Evaluation: noise-free rollouts (16 RK4 steps per interval; the DDpHNN's
drift as an ODE) from ``n_eval`` new initial states (the 10 % test split is
only two trajectories; its losses are reported too) against the noise-free
truth over the training window; drift and noise errors at the states of SDE
paths from those initial states (where the stochastic data live) and on a
grid of ``[−1, 1]²``; ``E[H(X_t)]`` of the learned SDEs against the true SDE.
The Euler-mean bias ``‖((e^{AΔt} − I)/Δt − A)x‖/‖Ax‖`` is reported as the
floor of any drift fitted to one-step increments at this ``Δt``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .. import nn, plots
from ..moments import linear_drift_matrix
from ..simulate import simulate
from ..structure import as_dense
from ..systems import mass_spring
from .base import Claim, Context, Result
from .helpers import (
    best,
    drift_error,
    eval_interval,
    final,
    grid_states,
    noise_amplitudes,
    relative_rmse,
    test_loss,
)
from .settings import Settings


@dataclass(frozen=True)
class MassSpringSettings(Settings):
    """The settings of the damped mass-spring: the defaults are the quick profile."""

    n_traj: int = 25
    t1: float = 30.0
    dt: float = 0.1
    c: float = 0.3
    sigma: float = 0.1
    substeps: int = 10
    scheme: str = "euler_maruyama"
    steps: int = 1500
    width: int = 32
    depth: int = 2
    batch_size: int = 256
    lr: float = 3e-3
    lam: float = 1.0
    alpha: float = 1e-5
    sde_paths: int = 200
    grid: int = 21
    n_eval: int = 10
    state_noise: bool = True
    centred_variant: bool = True
    noisy_qp_variant: bool = True

    @classmethod
    def full(cls):
        """The paper-sized profile."""
        return cls(steps=10000, width=64, lr=2e-3, sde_paths=1000, grid=41, n_eval=25)


SETTINGS = MassSpringSettings


def run(ctx: Context) -> Result:
    s = MassSpringSettings.of(ctx)
    n_traj = s.n_traj
    t1 = s.t1
    dt = s.dt
    c = s.c
    sigma = s.sigma
    substeps = s.substeps
    scheme = s.scheme
    steps = s.steps
    width = s.width
    depth = s.depth
    batch_size = s.batch_size
    lr = s.lr
    lam = s.lam
    alpha = s.alpha
    sde_paths = s.sde_paths
    grid_n = s.grid
    n_eval = s.n_eval
    state_noise = s.state_noise
    centred_variant = s.centred_variant
    noisy_qp_variant = s.noisy_qp_variant
    eval_every = eval_interval(steps)

    det_sys = mass_spring(c=c)
    sde_sys = mass_spring(c=c, sigma=sigma)
    key = ctx.key(0)  # one key: both data sets start from the same initial states
    det = nn.generate(det_sys, n_traj, t1, dt, key=key)
    sto = nn.generate(sde_sys, n_traj, t1, dt, key=key, substeps=substeps, scheme=scheme)
    d_train, d_val, d_test = det.split((0.8, 0.1, 0.1), seed=ctx.seed)
    s_train, s_val, s_test = sto.split((0.8, 0.1, 0.1), seed=ctx.seed)

    fit_kw = dict(steps=steps, batch_size=batch_size, lr=lr, eval_every=eval_every,
                  progress=ctx.progress)
    arch = dict(width=width, depth=depth, activation="tanh")
    fits = {}
    fits["PHNN (L_qp)"] = nn.fit(
        nn.PHNN(2, damping="free", t_scale=det.horizon, key=ctx.key(1), **arch), d_train,
        nn.qp_loss, val_data=d_val, seed=ctx.seed + 1, **fit_kw)
    dd = nn.drift_diffusion_loss(lam, alpha)

    def ddphnn(k):
        return nn.StochasticPHNN(2, damping="constant", diffusion="diagonal",
                                 state_dependent_noise=state_noise, t_scale=sto.horizon,
                                 key=ctx.key(k), **arch)

    fits["DDpHNN (L_DD)"] = nn.fit(ddphnn(2), s_train, dd, val_data=s_val,
                                   seed=ctx.seed + 2, **fit_kw)
    if centred_variant:
        fits["DDpHNN (L_DD centred)"] = nn.fit(
            ddphnn(2), s_train, nn.drift_diffusion_loss(lam, alpha, centred=True),
            val_data=s_val, seed=ctx.seed + 2, **fit_kw)
    if noisy_qp_variant:
        fits["PHNN (L_qp, noisy FD)"] = nn.fit(
            nn.PHNN(2, damping="free", t_scale=sto.horizon, key=ctx.key(1), **arch), s_train,
            nn.qp_loss, val_data=s_val, seed=ctx.seed + 1, **fit_kw)
    models = {k: r.model for k, r in fits.items()}
    loss_fns = {k: (nn.qp_loss if isinstance(m, nn.PHNN) else
                    nn.drift_diffusion_loss(lam, alpha, centred="centred" in k))
                for k, m in models.items()}
    losses = {k: (nn.qp_loss.name if isinstance(m, nn.PHNN) else
                  f"{dd.name}{' centred' if 'centred' in k else ''}") for k, m in models.items()}
    qp_name, dd_name = "PHNN (L_qp)", "DDpHNN (L_DD)"

    # ------------------------------------------------------------ evaluation
    # Rollouts from n_eval fresh initial states of the training distribution
    # (the test split holds only 10 % of the trajectories); drift and noise
    # errors at the states of SDE paths from the same initial states (where
    # the stochastic data live) and on a grid.
    ev = nn.generate(det_sys, n_eval, t1, dt, key=ctx.key(3))
    ev_sde = nn.generate(sde_sys, n_eval, t1, dt, key=ctx.key(3), substeps=substeps,
                         scheme=scheme)
    t = np.asarray(ev.t[0])
    x0 = ev.x[:, 0]
    truth = ev.x
    X = ev_sde.x.reshape(-1, 2)
    Xg = grid_states(1.0, grid_n)
    flows = {k: nn.flow(m.as_system(), x0, t)
             for k, m in models.items()}
    H = jax.vmap(jax.vmap(det_sys.hamiltonian))
    H_truth = np.asarray(H(truth))
    H_flow = {k: np.asarray(H(v)) for k, v in flows.items()}
    A = linear_drift_matrix(det_sys)
    euler_mean = (jax.scipy.linalg.expm(A * dt) - jnp.eye(2)) / dt
    euler_bias = float(jnp.sqrt(jnp.mean(jnp.sum((X @ (euler_mean - A).T) ** 2, -1))
                                / jnp.mean(jnp.sum((X @ A.T) ** 2, -1))))
    SS = np.asarray(as_dense(sde_sys.diffusion(0.0, X[0])))
    SS = SS @ SS.T
    true_amp = np.sqrt(np.diag(SS))
    # What the paper's (uncentred) second moment converges to: E[ΔXΔXᵀ]/Δt ≈ ΣΣᵀ + ffᵀΔt
    f_true = np.asarray(jax.vmap(lambda x: det_sys.drift(0.0, x))(X))
    raw_optimum = np.sqrt(np.diag(SS)[None] + f_true**2 * dt)
    per_model = {}
    for k, m in models.items():
        rec = {"drift_rel_error": drift_error(m, det_sys, X),
               "drift_rel_error_grid": drift_error(m, det_sys, Xg),
               "state_rel_rmse": relative_rmse(truth, flows[k]),
               "state_mse": nn.state_mse(truth, flows[k]),
               "energy_mse": nn.energy_mse(det_sys.hamiltonian, truth, flows[k]),
               "energy_ratio_T": float(np.mean(H_flow[k][:, -1] / H_flow[k][:, 0])),
               "final_train_loss": final(fits[k].history, "train_loss"),
               "final_val_loss": final(fits[k].history),
               "best_val_loss": best(fits[k].history),
               "test_loss": test_loss(loss_fns[k], m, d_test if "FD" not in k and
                                      isinstance(m, nn.PHNN) else s_test),
               "stopped": fits[k].stopped, "train_time_s": round(fits[k].train_time, 2)}
        if isinstance(m, nn.PHNN):
            rec["learned_N"] = float(m.damping()[0, 0])
        if m.is_stochastic:
            rec["learned_R"] = np.asarray(m.R_matrix()).tolist()
            amps = noise_amplitudes(m, X)
            rec["sigma"] = {"rel_error_SSt": nn.diffusion_error(m, sde_sys, X)["rel_error"],
                            "rel_error_SSt_grid": nn.diffusion_error(m, sde_sys, Xg)["rel_error"],
                            "sigma_q_mean": float(amps[:, 0].mean()),
                            "sigma_p_mean": float(amps[:, 1].mean()),
                            "sigma_p_rel_error": float(abs(amps[:, 1].mean() - sigma) / sigma)}
        per_model[k] = rec
    energy_ratio_truth = float(np.mean(H_truth[:, -1] / H_truth[:, 0]))

    # E[H(X_t)] of the true SDE and of the learned SDEs from the widest evaluation state
    i_show = int(np.argmax(H_truth[:, 0]))
    x_show = x0[i_show]
    sde_dt = dt / substeps
    true_paths = simulate(sde_sys, jnp.broadcast_to(x_show, (sde_paths, 2)), t1, sde_dt,
                          key=ctx.key(10), scheme=scheme, save_every=substeps,
                          keep_increments=False).x
    sde_H = {"true SDE": np.asarray(H(true_paths))}
    for i, (k, m) in enumerate((k, m) for k, m in models.items() if m.is_stochastic):
        xs = nn.rollout(m, x_show[None], t, key=ctx.key(11 + i), paths_per_state=sde_paths,
                        sde_substeps=substeps)
        sde_H[k] = np.asarray(H(xs))
    stationary = sigma**2 / (2 * c)  # E[H] of the stationary OU law (m = k = 1)

    # ---------------------------------------------------------------- figures
    figs = []
    styles = {"truth": {"color": "k", "lw": 2.0}, qp_name: {"color": "tab:blue"},
              dd_name: {"color": "tab:orange", "ls": "--"},
              "DDpHNN (L_DD centred)": {"color": "tab:green", "ls": "-."},
              "PHNN (L_qp, noisy FD)": {"color": "tab:purple", "ls": ":"}}
    floors = {f"σ² = {sigma**2:g} (noise floor of L_DD)": sigma**2}
    if noisy_qp_variant:
        floors[f"σ²/Δt = {sigma**2 / dt:g} (noise floor of L_qp on noisy FD)"] = sigma**2 / dt
    figs.append(plots.loss_curves(
        {k: r.history for k, r in fits.items()}, ctx.figures / "training_curves.png",
        floors=floors, styles={**styles, "DDpHNN (L_DD centred)": {"color": "tab:green",
                                                                   "marker": "x"}},
        title="training curves: L_qp and L_DDpHNN (dashed: validation)"))
    main = ("truth", qp_name, dd_name)
    show = {"truth": truth[i_show], **{k: flows[k][i_show] for k in (qp_name, dd_name)}}
    figs.append(plots.phase_curves(
        show, ctx.figures / "phase_portrait.png", styles=styles,
        title=f"phase portrait, t ∈ [0, {t1:g}] (noise-free flows)"))
    figs.append(plots.curves_vs_time(
        t, {"truth": H_truth[i_show], **{k: H_flow[k][i_show] for k in main[1:]}},
        ctx.figures / "energy_vs_time.png", ylabel="true energy H(q, p)", logy=True,
        styles=styles, title="energy along the noise-free flows (log scale)"))
    figs.append(plots.states_vs_time(
        t, show, ctx.figures / "q_p_vs_time.png", styles=styles,
        title="position and momentum (noise-free flows)"))
    se = lambda v: 2 * v.std(0) / np.sqrt(v.shape[0])
    figs.append(plots.curves_vs_time(
        t, {k: v.mean(0) for k, v in sde_H.items()}, ctx.figures / "energy_sde.png",
        bands={k: (v.mean(0) - se(v), v.mean(0) + se(v)) for k, v in sde_H.items()},
        ylabel="E[H(X_t)]", logy=True, hline=stationary,
        styles={"true SDE": {"color": "k", "lw": 2.0}, **styles},
        title=f"E[H] of {sde_paths} SDE paths (±2 s.e.); dotted: stationary σ²/2c"))
    learned_amp = {k: noise_amplitudes(m, X) for k, m in models.items() if m.is_stochastic}
    optimum_name = "optimum of the paper's loss √(σ² + f²Δt)"
    learned_amp[optimum_name] = raw_optimum
    figs.append(plots.sigma_comparison(
        ["σ on q", "σ on p"], true_amp, learned_amp, ctx.figures / "sigma_learned_vs_true.png",
        colors={k: v.get("color") for k, v in styles.items()} | {optimum_name: "0.7"},
        title=f"learned vs true noise at the states of {n_eval} new SDE paths\n"
              "(bars: mean; whiskers: 10th–90th percentile)"))

    # ----------------------------------------------------------------- claims
    qp, ddm = per_model[qp_name], per_model[dd_name]
    l_qp, l_dd = qp["best_val_loss"], ddm["best_val_loss"]
    ratio = l_qp / l_dd
    sig = ddm["sigma"]
    claims = [
        Claim("the DDpHNN diffusion is well-calibrated",
              "the λ-weighted, ℓ₁-regularised loss gives well-calibrated diffusion",
              f"paper's loss: mean σ̂_p = {sig['sigma_p_mean']:.3f}, σ̂_q = "
              f"{sig['sigma_q_mean']:.3f} (true {sigma:g}, 0); ‖Σ̂Σ̂ᵀ − ΣΣᵀ‖/‖ΣΣᵀ‖ = "
              f"{sig['rel_error_SSt']:.2f}" + (
                  f"; centred: σ̂_p = "
                  f"{per_model['DDpHNN (L_DD centred)']['sigma']['sigma_p_mean']:.3f}, σ̂_q = "
                  f"{per_model['DDpHNN (L_DD centred)']['sigma']['sigma_q_mean']:.3f}, rel. "
                  f"{per_model['DDpHNN (L_DD centred)']['sigma']['rel_error_SSt']:.2f}"
                  if centred_variant else ""),
              sig["rel_error_SSt"] < 0.25,
              "holds if ‖Σ̂Σ̂ᵀ − ΣΣᵀ‖_F/‖ΣΣᵀ‖_F < 0.25 at the evaluation states; the paper's raw "
              "ΔXΔXᵀ has mean (ΣΣᵀ + ffᵀΔt)Δt, so its minimiser over-estimates the noise by "
              f"ffᵀΔt (that optimum: σ_q ≈ {raw_optimum[:, 0].mean():.3f}, σ_p ≈ "
              f"{raw_optimum[:, 1].mean():.3f})"),
        Claim("L_DDpHNN learns the drift as well as L_qp",
              "drift learning is left intact by the diffusion term",
              f"relative drift error at the states of {n_eval} new SDE paths: DDpHNN "
              f"{ddm['drift_rel_error']:.3f}, PHNN (L_qp) {qp['drift_rel_error']:.3f}; "
              f"Euler-mean bias at Δt = {dt:g}: {euler_bias:.3f}" + (
                  f"; centred DDpHNN "
                  f"{per_model['DDpHNN (L_DD centred)']['drift_rel_error']:.3f}"
                  if centred_variant else ""),
              ddm["drift_rel_error"] <= max(2 * qp["drift_rel_error"], 0.02),
              "holds if within 2× the L_qp error (or < 2 %). L_DD fits E[ΔX]/Δt = "
              "(e^{AΔt} − I)/Δt·x, not f: an O(Δt) bias that no fit to one-step increments "
              "avoids, and the gap to L_qp is that bias, not the diffusion term (the raw and "
              "centred second moments give the same drift)"),
        Claim("L_DDpHNN decays one order of magnitude below L_qp",
              "L_DDpHNN ends ≈ 10× below L_qp",
              f"best validation L_qp = {l_qp:.2e}, L_DD = {l_dd:.2e} (ratio L_qp/L_DD = "
              f"{ratio:.3g})" + (
                  f"; L_qp on the noisy paths' finite differences: "
                  f"{per_model['PHNN (L_qp, noisy FD)']['best_val_loss']:.2e} (ratio "
                  f"{per_model['PHNN (L_qp, noisy FD)']['best_val_loss'] / l_dd:.3g})"
                  if noisy_qp_variant else ""),
              ratio >= 5.0,
              "two different losses: their values are not comparable. L_DD's drift term has "
              f"the floor tr(ΣΣᵀ) = σ² = {sigma**2:g}; L_qp on exact derivatives goes to 0, "
              f"on noisy finite differences its floor is σ²/Δt = {sigma**2 / dt:g}, i.e. "
              "exactly 1/Δt times L_DD's"),
        Claim("both models closely follow the true spiral trajectory",
              "both follow the true spiral for the entire time window",
              f"relative state RMSE over t ∈ [0, {t1:g}] from {n_eval} new initial states: PHNN "
              f"{qp['state_rel_rmse']:.3f}, DDpHNN {ddm['state_rel_rmse']:.3f}",
              max(qp["state_rel_rmse"], ddm["state_rel_rmse"]) < 0.1,
              "noise-free flows against the noise-free truth; holds below 10 %"),
        Claim("both exhibit the dissipative trend",
              "H decreases along both models' trajectories",
              f"H(T)/H(0): truth {energy_ratio_truth:.2e}, PHNN {qp['energy_ratio_T']:.2e}, "
              f"DDpHNN {ddm['energy_ratio_T']:.2e}; learned N = {qp['learned_N']:.3f} "
              f"(true −c = {-c:g})",
              max(qp["energy_ratio_T"], ddm["energy_ratio_T"]) < 0.1,
              "holds if the true energy along each model's flow falls below 10 % of its start"),
    ]
    metrics = {
        "models": per_model, "euler_mean_drift_bias": euler_bias,
        "loss_ratio_qp_over_dd": ratio, "energy_ratio_truth": energy_ratio_truth,
        "n_train": d_train.n_traj, "n_val": d_val.n_traj, "n_test": d_test.n_traj,
        "sde_energy_T": {k: float(v.mean(0)[-1]) for k, v in sde_H.items()},
        "sigma_optimum_of_paper_loss": raw_optimum.mean(0).tolist(),
        "stationary_energy": stationary,
    }
    config = {
        "system": {"name": "mass_spring", "m": 1.0, "k": 1.0, "c": c, "sigma": sigma},
        "n_traj": n_traj, "t1": t1, "dt": dt, "substeps": substeps, "scheme": scheme,
        "x0": "uniform[-1, 1]^2",
        "split": [0.8, 0.1, 0.1], "steps": steps, "width": width, "depth": depth,
        "activation": "tanh", "batch_size": batch_size, "lr": lr, "schedule": "cosine",
        "eval_every": eval_every, "lam": lam, "alpha": alpha, "sde_paths": sde_paths,
        "grid": grid_n, "n_eval": n_eval, "state_noise": state_noise,
        "centred_variant": centred_variant,
        "noisy_qp_variant": noisy_qp_variant,
        "models": {k: {"class": type(m).__name__, "loss": losses[k], **m.config()}
                   for k, m in models.items()},
        "data": {"qp": "noise-free system, exact derivatives",
                 "dd": f"{scheme} paths, {substeps} substeps per Δt, increments only",
                 "noisy FD": "the dd paths' forward differences"},
    }
    summary = (
        f"Damped mass-spring (c = {c:g}, σ = {sigma:g} on p), {n_traj} trajectories on "
        f"t ∈ [0, {t1:g}], Δt = {dt:g} ({d_train.n_traj}/{d_val.n_traj}/{d_test.n_traj} "
        f"train/val/test). PHNN with L_qp on exact derivatives; DDpHNN (StochasticPHNN) "
        f"with the paper's L_DD(λ={lam:g}, α={alpha:g}) on the noisy paths' increments; "
        f"{steps} Adam steps each (width {width}). Comparison fits: the centred L_DD "
        f"{'(run)' if centred_variant else '(off)'} and L_qp on noisy finite differences "
        f"{'(run)' if noisy_qp_variant else '(off)'}. Drift errors: PHNN "
        f"{qp['drift_rel_error']:.3f}, DDpHNN {ddm['drift_rel_error']:.3f} (the Euler-mean "
        f"bias at this Δt is {euler_bias:.3f}); learned σ_p {sig['sigma_p_mean']:.3f} "
        f"vs {sigma:g}.")
    return Result(config, metrics, claims, [f"figures/{f.name}" for f in figs], summary)
