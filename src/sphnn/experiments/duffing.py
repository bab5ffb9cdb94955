"""Experiment ``duffing``: the Duffing oscillator in three settings (paper §5, Desai et al.).

1. ``L_VER`` PHNN vs MLP (paper §5, "The Duffing oscillator"). The paper's
   ``L_VER`` model is ``f_θ = J∇H_θ`` and its ground-truth orbits are closed,
   so the system here is the *conservative* double well
   ``H = p²/2 − q²/2 + q⁴/4`` ([`duffing`][sphnn.systems.duffing] with
   ``δ = γ = 0``). Data: ``n_traj`` trajectories from ``x₀ ~ U[−2, 2]²`` on
   ``[0, 20]``, ``Δt = 0.05``; the PHNN (an [`HNN`][sphnn.nn.HNN]) is
   trained as in the ``arm`` experiment (``L_vf + λ_E L_E``, then the full
   ``L_VER`` with its one-period midpoint rollout), the MLP with ``L_vf`` for
   the same number of steps. Two test trajectories, one inside the right well
   and one around both wells, are rolled out to ``t = 120`` (16 RK4 steps per
   interval), with ``n_test`` random ones for the error statistics.
2. The forced Duffing with a learned force (Desai et al.'s setup:
   ``α = −1, β = 1, δ = 0.3, γ = 0.2, ω = 1.2``, ``x₀ ~ U[−2.5, 2.5]²``,
   ``t ∈ [0, 10]``, ``Δt = 0.01``): the PHNN of paper eq. (40)
   (``H_θ``, dissipative ``N = −LLᵀ``, force ``F_θ(t)``) trained with
   ``L_qp``; the test state MSE against Desai's published PHNN value, and
   ``F_θ(t)`` against ``γ sin ωt`` (``F`` is identified up to a constant:
   ``F + c`` and ``H − cq`` give the same vector field, so both the raw and the
   offset-removed errors are reported).
3. The chaotic Duffing (``δ = 0.1``, ``γ = 0.39``, forcing ``cos 1.4t``): its
   Poincaré section (strobe at the forcing period ``2π/1.4``) from the true
   system and from a PHNN learned from ``n_traj`` trajectories. ``F_θ(t)`` is
   a network of ``t/T`` that does not extrapolate to the hundreds of periods a
   section needs, so this PHNN learns ``H_θ`` and ``N_θ`` with the *known*
   input ``u = γ cos ωt`` through ``G = [0; 1]`` (trained with ``L_qp`` on
   ``ẋ − Gu``). The sections are compared by the total-variation distance of
   their 2-D histograms, against the distance between two sections of the
   true system from different initial states (the sampling floor).

One idea: the Duffing experiment; its three settings share the system, the models and
the report.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .. import nn, plots
from ..solve import solve
from ..systems import duffing
from .base import Claim, Context, Result
from .helpers import (
    CURVE_STYLES,
    MLP_LABEL,
    PHNN_LABEL,
    STYLES,
    TRUTH_LABEL,
    at,
    best_val,
    first_step_below,
    fit_mlp,
    fit_ver,
    short_keys,
    window_mean,
)
from .settings import Settings


@dataclass(frozen=True)
class DuffingSettings(Settings):
    """The settings of the Duffing experiment (its three parts); the defaults are the
    quick profile."""

    x0_range: float = 2.0
    n_traj: int = 25
    n_test: int = 8
    t_train: float = 20.0
    t_long: float = 120.0
    dt: float = 0.05
    width: int = 64
    depth: int = 2
    steps_vf: int = 8000
    steps_roll: int = 300
    lr: float = 3e-3
    lr_roll: float = 3e-4
    batch_size: int = 256
    lam_E: float = 1.0
    period: float = 2 * math.pi
    n_rollouts: int = 4
    forced_n_traj: int = 10
    forced_n_test: int = 25
    forced_t1: float = 10.0
    forced_dt: float = 0.01
    forced_x0_range: float = 2.5
    forced_width: int = 64
    forced_steps: int = 6000
    forced_lr: float = 3e-3
    forced_batch_size: int = 256
    chaotic_n_traj: int = 16
    chaotic_t1: float = 60.0
    chaotic_dt: float = 0.05
    chaotic_x0_range: float = 1.5
    chaotic_width: int = 64
    chaotic_steps: int = 6000
    chaotic_lr: float = 3e-3
    poincare_n_ic: int = 32
    poincare_periods: int = 300
    poincare_skip: int = 50
    poincare_steps_per_period: int = 200

    @classmethod
    def full(cls):
        """The paper-sized profile."""
        return cls(n_traj=50, n_test=16, width=128, steps_vf=40000, steps_roll=2000,
                   batch_size=512, n_rollouts=8, forced_steps=30000, chaotic_n_traj=32,
                   chaotic_t1=100.0, chaotic_steps=30000, poincare_n_ic=64, poincare_periods=1000,
                   poincare_skip=100, poincare_steps_per_period=400)


SETTINGS = DuffingSettings


DESAI_STATE_MSE = 3.50e-4  # Desai et al. (2021), PHNN on the forced Duffing


# ----------------------------------------------------------------- Poincaré
def strobe(system, x0, *, period: float, n_periods: int, steps_per_period: int,
           skip: int, control=None) -> np.ndarray:
    """States at ``t = k·period`` for ``k = skip … n_periods`` of ``system``'s
    noise-free flow (RK4 through [`sphnn.solve`][sphnn.solve.solve], ``steps_per_period`` steps
    a period), ``(n_periods − skip, P, n)``; non-finite paths stay NaN."""
    sol = solve(system.noise_free(), x0, n_periods * period, period / steps_per_period,
                scheme="rk4", control=control, save_every=steps_per_period,
                keep_increments=False)
    return np.asarray(sol.x[:, 1:].swapaxes(0, 1)[max(0, skip - 1):])


def tv_distance(a, b, bounds, bins: int = 24) -> float:
    """Total-variation distance ``½ Σ |P − Q|`` of two point clouds' 2-D histograms."""
    (q0, q1), (p0, p1) = bounds
    rng = [[q0, q1], [p0, p1]]
    ha, _, _ = np.histogram2d(a[:, 0], a[:, 1], bins=bins, range=rng)
    hb, _, _ = np.histogram2d(b[:, 0], b[:, 1], bins=bins, range=rng)
    na, nb = ha.sum(), hb.sum()
    if na == 0 or nb == 0:
        return 1.0
    return float(0.5 * np.abs(ha / na - hb / nb).sum())


def _finite_points(x) -> np.ndarray:
    x = np.asarray(x).reshape(-1, 2)
    return x[np.all(np.isfinite(x), axis=1)]


def _vf(model, ds) -> float:
    return float(nn.qp_loss(model, nn.make_batch(ds, *nn.sample_indices(ds))))


# ------------------------------------------------------- part 1: L_VER vs MLP
def _ver_part(ctx: Context, figs: list) -> tuple[dict, dict, list]:
    s = DuffingSettings.of(ctx)
    amp = s.x0_range
    n_traj = s.n_traj
    n_test = s.n_test
    t_train = s.t_train
    t_long = s.t_long
    dt = s.dt
    width = s.width
    depth = s.depth
    steps_vf = s.steps_vf
    steps_roll = s.steps_roll
    lr = s.lr
    lr_roll = s.lr_roll
    batch_size = s.batch_size
    lam_E = s.lam_E
    period = s.period
    n_rollouts = s.n_rollouts
    shown = np.array([[1.2, 0.3], [-1.5, 1.0]])  # inside the right well; around both wells

    system = duffing(delta=0.0, gamma=0.0)
    H = jax.vmap(jax.vmap(system.hamiltonian))
    sampler = nn.uniform(-amp, amp)
    data = nn.generate(system, n_traj, t_train, dt, key=ctx.key(10), x0=sampler)
    train, val = data.split((0.8, 0.2), seed=ctx.seed)
    x0_rand = sampler(ctx.key(11), n_test, 2)
    x0_all = jnp.concatenate([jnp.asarray(shown), x0_rand])
    test = nn.generate(system, x0_all.shape[0], t_long, dt, key=ctx.key(11), x0=x0_all)
    t = np.asarray(test.t[0])
    x_true = np.asarray(test.x)

    phnn = fit_ver(nn.HNN(2, width=width, depth=depth, key=ctx.key(12)), train, val,
                   lam_E=lam_E, period=period, steps_vf=steps_vf, steps_roll=steps_roll, lr=lr,
                   lr_roll=lr_roll, batch_size=batch_size, n_rollouts=n_rollouts,
                   seed=ctx.seed, progress=ctx.progress)
    mlp = fit_mlp(nn.MLPField(2, width=width, depth=depth, key=ctx.key(13)), train, val,
                  steps=steps_vf + steps_roll, lr=lr, batch_size=batch_size, seed=ctx.seed,
                  progress=ctx.progress)
    preds = {PHNN_LABEL: np.asarray(nn.rollout(phnn["model"], test.x[:, 0], test.t[0])),
             MLP_LABEL: np.asarray(nn.rollout(mlp["model"], test.x[:, 0], test.t[0]))}
    pred_phase1 = np.asarray(nn.rollout(phnn["phase1"], test.x[:, 0], test.t[0]))

    def mae_qp(pred, sel):  # (T, 2): MAE of q and of p over the selected trajectories
        err = np.abs(x_true[sel] - pred[sel]).mean(0)
        return np.where(np.isfinite(err), err, np.inf)

    two, rand = slice(0, 2), slice(2, None)
    mae2 = {k: mae_qp(v, two) for k, v in preds.items()}
    maeR = {k: mae_qp(v, rand) for k, v in preds.items()} if n_test else mae2
    H0 = np.asarray(H(test.x[:, :1]))
    drift = {k: np.abs(np.asarray(H(jnp.asarray(v))) - H0) for k, v in preds.items()}

    hp, hm = phnn["history"], mlp["history"]
    best_p, best_m = best_val(hp), best_val(hm)
    target = 1.5 * max(best_p, best_m)
    step_p, step_m = first_step_below(hp, target), first_step_below(hm, target)

    # figures
    figs.append(plots.loss_curves(
        {PHNN_LABEL: hp, MLP_LABEL: hm}, ctx.figures / "ver_training_curves.png",
        styles=CURVE_STYLES, ylabel="loss (validation: vector-field MSE L_vf)",
        title=f"Duffing (δ = γ = 0): PHNN vs MLP (rollout term from step {steps_vf})"))
    names = ["in the right well", "around both wells"]
    for i, name in enumerate(names):
        figs.append(plots.states_vs_time(
            t, {TRUTH_LABEL: x_true[i], **{k: v[i] for k, v in preds.items()}},
            ctx.figures / f"ver_states_traj{i + 1}.png", styles=STYLES,
            title=f"Duffing: trajectory {i + 1} ({name}, x₀ = ({shown[i, 0]:g}, "
                  f"{shown[i, 1]:g})), t ∈ [0, {t_long:g}]"))
        figs.append(plots.phase_curves(
            {TRUTH_LABEL: x_true[i], **{k: v[i] for k, v in preds.items()}},
            ctx.figures / f"ver_phase_traj{i + 1}.png", styles=STYLES, equal=False,
            title=f"Duffing: trajectory {i + 1} ({name}), t ∈ [0, {t_long:g}]"))
    mae_series, mae_styles = {}, {}
    for k, m in mae2.items():
        for j, comp in enumerate(("q", "p")):
            lab = f"{k}: {comp}"
            mae_series[lab] = m[1:, j]
            mae_styles[lab] = {**STYLES[k], "ls": "-" if j == 0 else ":"}
    figs.append(plots.curves_vs_time(
        t[1:], mae_series, ctx.figures / "ver_mae.png", logy=True, styles=mae_styles,
        ylabel="MAE(t) over the two trajectories",
        title=f"Duffing: mean absolute error of q and p, t ∈ [0, {t_long:g}]"))

    row = {}
    for k in preds:
        row[k] = {
            "mae_at_t_long_two": at(t, mae2[k].mean(1), t_long),
            "mae_at_t_train_two": at(t, mae2[k].mean(1), t_train),
            "mae_q_at_t_long_two": at(t, mae2[k][:, 0], t_long),
            "mae_p_at_t_long_two": at(t, mae2[k][:, 1], t_long),
            "mae_at_t_long_random": at(t, maeR[k].mean(1), t_long),
            "mae_mean_random": window_mean(t, maeR[k].mean(1), 0.0, t_long),
            "energy_drift_at_t_long": float(np.nanmean(drift[k][:, -1])),
            "growth": float(window_mean(t, mae2[k].mean(1), t_long - t_train, t_long)
                            / window_mean(t, mae2[k].mean(1), 0.0, t_train)),
        }
    ratio = lambda key: (row[MLP_LABEL][key] / row[PHNN_LABEL][key]
                         if row[PHNN_LABEL][key] > 0 else math.inf)
    metrics = {
        "best_val_vf_mse": {PHNN_LABEL: best_p, MLP_LABEL: best_m},
        "steps_to_target": {PHNN_LABEL: step_p, MLP_LABEL: step_m, "target": target},
        "final_train_vf_mse": {PHNN_LABEL: _vf(phnn["model"], train),
                               MLP_LABEL: _vf(mlp["model"], train)},
        "final_val_vf_mse": {PHNN_LABEL: _vf(phnn["model"], val),
                             MLP_LABEL: _vf(mlp["model"], val)},
        "rollouts": row,
        "ratio_mlp_over_phnn_mae_at_t_long_two": ratio("mae_at_t_long_two"),
        "ratio_mlp_over_phnn_mae_at_t_long_random": ratio("mae_at_t_long_random"),
        "phnn_before_rollout_phase_mae_at_t_long_two": at(
            t, mae_qp(pred_phase1, two).mean(1), t_long),
        "train_time_s": {PHNN_LABEL: round(phnn["train_time"], 2),
                         MLP_LABEL: round(mlp["train_time"], 2)},
    }
    config = {
        "system": {"name": "duffing", **dict(system.params)},
        "data": {"n_traj": n_traj, "split": [0.8, 0.2], "x0": f"uniform[-{amp:g}, {amp:g}]^2",
                 "t_train": t_train, "dt": dt, "derivatives": "exact",
                 "test_shown_x0": shown.tolist(), "n_test_random": n_test, "t_test": t_long},
        "phnn": {"model": "HNN (f = J∇H_θ)", "width": width, "depth": depth, "loss": "ver",
                 "lam_E": lam_E, "period": period, "n_rollouts": n_rollouts,
                 "steps_vf": steps_vf, "lr": lr, "steps_roll": steps_roll, "lr_roll": lr_roll},
        "mlp": {"model": "MLPField (autonomous)", "width": width, "depth": depth,
                "loss": "qp (L_vf)", "steps": steps_vf + steps_roll, "lr": lr},
        "batch_size": batch_size,
    }
    P, M = row[PHNN_LABEL], row[MLP_LABEL]
    claims = [
        Claim("Duffing: PHNN converges faster and to a lower level than the MLP",
              "both drop quickly; PHNN faster and lower; train and validation track",
              f"best validation L_vf: PHNN {best_p:.3g}, MLP {best_m:.3g}; steps to reach "
              f"{target:.3g}: PHNN {step_p}, MLP {step_m}",
              best_p < best_m and step_p is not None and (step_m is None or step_p < step_m),
              "validation metric L_vf for both"),
        Claim("Duffing: PHNN stays on the closed orbits; MLP drifts in amplitude",
              f"PHNN synchronised over [0, {t_long:g}], MLP accumulates phase lag and "
              "amplitude drift",
              f"|H(x̂(t)) − H(x₀)| at t = {t_long:g} (true H, mean over {2 + n_test} "
              f"trajectories): PHNN {P['energy_drift_at_t_long']:.3g}, MLP "
              f"{M['energy_drift_at_t_long']:.3g}",
              P["energy_drift_at_t_long"] < M["energy_drift_at_t_long"]),
        Claim("Duffing: PHNN's q and p errors remain low; the MLP's grow (MAE at t = 120)",
              "PHNN errors low and bounded over time, MLP errors grow progressively",
              f"MAE at t = {t_long:g} over the two trajectories: PHNN "
              f"{P['mae_at_t_long_two']:.3g} (q {P['mae_q_at_t_long_two']:.3g}, p "
              f"{P['mae_p_at_t_long_two']:.3g}), MLP {M['mae_at_t_long_two']:.3g} (q "
              f"{M['mae_q_at_t_long_two']:.3g}, p {M['mae_p_at_t_long_two']:.3g}), MLP/PHNN "
              f"{metrics['ratio_mlp_over_phnn_mae_at_t_long_two']:.3g}; over {n_test} random "
              f"test trajectories: PHNN {P['mae_at_t_long_random']:.3g}, MLP "
              f"{M['mae_at_t_long_random']:.3g}; growth (last {t_train:g} / first "
              f"{t_train:g}): PHNN {P['growth']:.3g}, MLP {M['growth']:.3g}",
              P["mae_at_t_long_two"] < M["mae_at_t_long_two"] and P["growth"] < M["growth"],
              "holds if the PHNN's MAE at t = 120 is below the MLP's and grows less"),
    ]
    return metrics, config, claims


# --------------------------------------------------- part 2: forced, learned F
def _forced_part(ctx: Context, figs: list) -> tuple[dict, dict, list]:
    s = DuffingSettings.of(ctx)
    n_traj = s.forced_n_traj
    n_test = s.forced_n_test
    t1 = s.forced_t1
    dt = s.forced_dt
    amp = s.forced_x0_range
    width = s.forced_width
    steps = s.forced_steps
    lr = s.forced_lr
    batch_size = s.forced_batch_size
    alpha, beta, delta, gamma, omega = -1.0, 1.0, 0.3, 0.2, 1.2

    system = duffing(alpha=alpha, beta=beta, delta=delta, gamma=gamma, omega=omega)
    sampler = nn.uniform(-amp, amp)
    data = nn.generate(system, n_traj, t1, dt, key=ctx.key(20), x0=sampler)
    train, val = data.split((0.8, 0.2), seed=ctx.seed)
    test = nn.generate(system, n_test, t1, dt, key=ctx.key(21), x0=sampler)
    model = nn.PHNN(2, width=width, force=True, t_scale=data.horizon, key=ctx.key(22))
    r = nn.fit(model, train, nn.qp_loss, val_data=val, steps=steps, batch_size=batch_size,
               lr=lr, eval_every=max(1, steps // 20), seed=ctx.seed, progress=ctx.progress)
    ev = nn.evaluate(r.model, test, system)
    pred = np.asarray(nn.rollout(r.model, test.x[:, 0], test.t[0]))
    per_traj = np.mean((pred - np.asarray(test.x)) ** 2, axis=(1, 2))
    tt = np.linspace(0.0, t1, 401)
    F = np.asarray(jax.vmap(r.model.force)(jnp.asarray(tt)))[:, 0]
    F_true = gamma * np.sin(omega * tt)
    offset = float(np.mean(F - F_true))
    rms_raw = float(np.sqrt(np.mean((F - F_true) ** 2)))
    rms_centred = float(np.sqrt(np.mean((F - offset - F_true) ** 2)))
    damping = float(-np.asarray(r.model.damping())[0, 0])

    figs.append(plots.curves_vs_time(
        tt, {"γ sin ωt (true)": F_true, "F_θ(t) (learned)": F,
             f"F_θ(t) − {offset:.3g} (offset removed)": F - offset},
        ctx.figures / "forced_force.png", ylabel="force on p",
        styles={"γ sin ωt (true)": {"color": "k", "lw": 1.8},
                "F_θ(t) (learned)": {"color": "tab:blue"},
                f"F_θ(t) − {offset:.3g} (offset removed)": {"color": "tab:green", "ls": "--"}},
        title=f"forced Duffing: learned force vs γ sin ωt (γ = {gamma}, ω = {omega})"))
    order = np.argsort(per_traj)
    e_train = float(np.max(np.asarray(train.energy)))
    e_test = np.max(np.asarray(test.energy), axis=1)
    inside = e_test <= e_train
    for which, idx in (("median", int(order[len(order) // 2])), ("worst", int(order[-1]))):
        figs.append(plots.states_vs_time(
            np.asarray(test.t[0]),
            {TRUTH_LABEL: np.asarray(test.x[idx]), "PHNN (L_qp)": pred[idx]},
            ctx.figures / f"forced_states_{which}.png",
            styles={TRUTH_LABEL: STYLES[TRUTH_LABEL], "PHNN (L_qp)": {"color": "tab:blue"}},
            title=f"forced Duffing, the {which} test trajectory: state MSE {per_traj[idx]:.2g}\n"
                  f"(max H along it {e_test[idx]:.3g}; max H in the training data "
                  f"{e_train:.3g})"))

    metrics = {
        "state_mse": ev["state_mse"], "state_mse_median_trajectory": float(np.median(per_traj)),
        "state_mse_per_trajectory_max": float(np.max(per_traj)),
        "n_test_above_desai": int(np.sum(per_traj > DESAI_STATE_MSE)),
        "state_mse_within_training_energy": (float(np.mean(per_traj[inside]))
                                             if inside.any() else math.nan),
        "n_test_within_training_energy": int(inside.sum()),
        "max_energy_train": e_train,
        "energy_mse": ev.get("energy_mse"), "desai_state_mse": DESAI_STATE_MSE,
        "best_val_loss": r.best_val_loss, "train_time_s": round(r.train_time, 2),
        "force_rms_error": rms_raw, "force_rms_error_offset_removed": rms_centred,
        "force_offset": offset, "learned_damping": damping, "true_damping": delta,
        "test_vf_mse": _vf(r.model, test), "val_vf_mse": _vf(r.model, val),
    }
    config = {
        "system": {"name": "duffing", **dict(system.params)},
        "data": {"n_traj": n_traj, "split": [0.8, 0.2], "n_test": n_test,
                 "x0": f"uniform[-{amp:g}, {amp:g}]^2", "t1": t1, "dt": dt,
                 "derivatives": "exact"},
        "model": {"class": "PHNN", "width": width, "depth": 2, "damping": "dissipative",
                  "force": True, "t_scale": data.horizon},
        "loss": "qp", "steps": steps, "lr": lr, "batch_size": batch_size,
    }
    ok = ev["state_mse"] <= 3 * DESAI_STATE_MSE
    claims = [
        Claim("forced Duffing: the PHNN learns the dynamics (Desai et al.)",
              f"test state MSE {DESAI_STATE_MSE:.2e} (Desai's PHNN)",
              f"test state MSE {ev['state_mse']:.3g} (mean over {n_test} test trajectories); "
              f"median trajectory {np.median(per_traj):.3g}, worst {np.max(per_traj):.3g}; "
              f"{metrics['n_test_above_desai']} of {n_test} above {DESAI_STATE_MSE:.2e}; "
              f"{int(inside.sum())} test trajectories whose energy stays within the training "
              f"range: {metrics['state_mse_within_training_energy']:.3g}",
              ok, f"holds if within a factor 3 of Desai's value; the mean is dominated by the "
                  f"test trajectories whose energy exceeds every one of the {train.n_traj} "
                  f"training trajectories' (the network extrapolates there)"),
        Claim("forced Duffing: the learned force recovers γ sin ωt and the damping δ",
              "the PHNN recovers the time-dependent force and the dissipative coefficient",
              f"RMS(F_θ − γ sin ωt) = {rms_raw:.3g} ({rms_raw / gamma:.1%} of γ); offset "
              f"removed {rms_centred:.3g} ({rms_centred / gamma:.1%}; offset {offset:+.3g}); "
              f"learned δ = {damping:.4g} (true {delta})",
              rms_centred < 0.1 * gamma and abs(damping - delta) < 0.1 * delta,
              "F is identifiable only up to a constant (absorbed by a linear term of H_θ); "
              "holds if the offset-removed RMS < 10 % of γ and δ within 10 %"),
    ]
    return metrics, config, claims


# --------------------------------------------------- part 3: chaotic Poincaré
def _chaotic_part(ctx: Context, figs: list) -> tuple[dict, dict, list]:
    s = DuffingSettings.of(ctx)
    n_traj = s.chaotic_n_traj
    t1 = s.chaotic_t1
    dt = s.chaotic_dt
    amp = s.chaotic_x0_range
    width = s.chaotic_width
    steps = s.chaotic_steps
    lr = s.chaotic_lr
    n_ic = s.poincare_n_ic
    n_periods = s.poincare_periods
    skip = s.poincare_skip
    spp = s.poincare_steps_per_period
    bins = 24

    system = duffing(chaotic=True)
    params = dict(system.params)
    gamma, omega = params["gamma"], params["omega"]
    period = 2 * math.pi / omega
    u = lambda t: gamma * jnp.cos(omega * t)
    sampler = nn.uniform(-amp, amp)
    data = nn.generate(system, n_traj, t1, dt, key=ctx.key(30), x0=sampler)
    u_data = jax.vmap(jax.vmap(u))(data.t)
    autonomous = nn.Dataset(data.t, data.x, data.dx.at[..., 1].add(-u_data), data.energy,
                            meta={**data.meta, "targets": "dx - G u(t), u = known forcing"})
    train, val = autonomous.split((0.8, 0.2), seed=ctx.seed)
    model = nn.PHNN(2, width=width, key=ctx.key(31))
    r = nn.fit(model, train, nn.qp_loss, val_data=val, steps=steps, lr=lr,
               eval_every=max(1, steps // 20), seed=ctx.seed, progress=ctx.progress)
    learned = r.model
    forcing = lambda t, x: jnp.reshape(u(t), (1,))

    x0a = sampler(ctx.key(32), n_ic, 2)
    x0b = sampler(ctx.key(33), n_ic, 2)
    kw = dict(period=period, n_periods=n_periods, steps_per_period=spp, skip=skip)
    start = time.perf_counter()
    truth = _finite_points(strobe(system, x0a, **kw))
    truth_b = _finite_points(strobe(system, x0b, **kw))
    model_pts = _finite_points(strobe(learned.as_system(), x0a, control=forcing, **kw))
    strobe_seconds = time.perf_counter() - start
    lo, hi = truth.min(0), truth.max(0)
    pad = 0.05 * (hi - lo)
    bounds = ((lo[0] - pad[0], hi[0] + pad[0]), (lo[1] - pad[1], hi[1] + pad[1]))
    tv_model = tv_distance(truth, model_pts, bounds, bins)
    tv_floor = tv_distance(truth, truth_b, bounds, bins)
    outside = float(np.mean((model_pts[:, 0] < bounds[0][0]) | (model_pts[:, 0] > bounds[0][1])
                            | (model_pts[:, 1] < bounds[1][0])
                            | (model_pts[:, 1] > bounds[1][1]))) if len(model_pts) else 1.0
    damping = float(-np.asarray(learned.damping())[0, 0])

    figs.append(plots.poincare_sections(
        {"true system": truth, "learned PHNN (known input)": model_pts},
        ctx.figures / "chaotic_poincare.png",
        colors={"true system": "k", "learned PHNN (known input)": "tab:blue"},
        title=f"chaotic Duffing (δ = 0.1, γ = {gamma}, ω = {omega}): Poincaré section, strobe "
              f"2π/ω, {n_ic} initial states × {n_periods - skip + 1} periods"))

    metrics = {
        "tv_distance_model_vs_truth": tv_model, "tv_distance_truth_vs_truth": tv_floor,
        "fraction_model_points_outside_truth_box": outside,
        "n_points": {"truth": len(truth), "model": len(model_pts)},
        "best_val_loss": r.best_val_loss, "val_vf_mse": _vf(learned, val),
        "train_vf_mse": _vf(learned, train), "learned_damping": damping,
        "true_damping": params["delta"], "train_time_s": round(r.train_time, 2),
        "strobe_seconds": round(strobe_seconds, 2),
    }
    config = {
        "system": {"name": "duffing", **params},
        "data": {"n_traj": n_traj, "split": [0.8, 0.2], "x0": f"uniform[-{amp:g}, {amp:g}]^2",
                 "t1": t1, "dt": dt, "targets": "exact dx minus the known input G u(t)"},
        "model": {"class": "PHNN", "width": width, "depth": 2, "damping": "dissipative",
                  "force": False, "input": f"known u = {gamma} cos({omega} t) through G = [0; 1]"},
        "loss": "qp", "steps": steps, "lr": lr,
        "poincare": {"period": period, "n_initial_states": n_ic, "n_periods": n_periods,
                     "skip": skip, "steps_per_period": spp, "integrator": "RK4",
                     "histogram_bins": bins},
    }
    claims = [
        Claim("chaotic Duffing: a PHNN learned from limited data reconstructs the Poincaré "
              "section",
              "pHNNs can reconstruct Poincaré sections of chaotic systems (Desai et al.)",
              f"histogram TV distance learned vs true section {tv_model:.3f}, against "
              f"{tv_floor:.3f} between two true sections from different initial states; "
              f"learned δ = {damping:.4g} (true {params['delta']}); {n_traj} training "
              f"trajectories of length {t1:g}",
              tv_model < 2 * tv_floor + 0.05,
              "learned H_θ and N_θ with the known input u = γ cos ωt (F_θ(t) cannot be "
              "extrapolated over hundreds of periods); holds if TV < 2 × floor + 0.05"),
    ]
    return metrics, config, claims


def run(ctx: Context) -> Result:
    figs: list = []
    m1, c1, cl1 = _ver_part(ctx, figs)
    m2, c2, cl2 = _forced_part(ctx, figs)
    m3, c3, cl3 = _chaotic_part(ctx, figs)
    P, M = m1["rollouts"][PHNN_LABEL], m1["rollouts"][MLP_LABEL]
    summary = (
        f"(1) Conservative double-well Duffing, PHNN = J∇H_θ with L_VER vs MLP with L_vf; MAE "
        f"at t = {c1['data']['t_test']:g} over the two shown trajectories: PHNN "
        f"{P['mae_at_t_long_two']:.3g}, MLP {M['mae_at_t_long_two']:.3g}. (2) Forced Duffing "
        f"(Desai's setup), PHNN with a learned force and L_qp: test state MSE "
        f"{m2['state_mse']:.3g} (median trajectory {m2['state_mse_median_trajectory']:.3g}; "
        f"Desai {DESAI_STATE_MSE:.2e}); force error after removing the unidentifiable offset "
        f"{m2['force_rms_error_offset_removed']:.3g}, learned δ = {m2['learned_damping']:.4g}. "
        f"(3) Chaotic Duffing: Poincaré sections of the true system and of a PHNN learned "
        f"with the known input, histogram TV distance {m3['tv_distance_model_vs_truth']:.3f} "
        f"(truth vs truth {m3['tv_distance_truth_vs_truth']:.3f})."
    )
    metrics = short_keys({"ver": m1, "forced": m2, "chaotic": m3})
    config = {"ver": c1, "forced": c2, "chaotic": c3}
    return Result(config, metrics, cl1 + cl2 + cl3, [f"figures/{f.name}" for f in figs],
                  summary)
