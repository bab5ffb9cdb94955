"""Experiment ``arm``: the 3-DOF robot arm, ``L_VER`` PHNN vs an MLP baseline (paper §5).

System: [`sphnn.systems.robot_arm`][sphnn.systems.robot_arm] with its defaults (three unit rods,
joint springs ``k = (4, 2, 1)``, no gravity, no damping): a conservative
system, so the paper's ``L_VER`` model ``f_θ = J∇H_θ`` (an
[`HNN`][sphnn.nn.HNN], called "PHNN" in the paper and in the figures) can
represent it exactly.

Data: ``n_traj`` trajectories from ``x₀ ~ U[−a, a]⁶`` on ``t ∈ [0, 20]``
sampled every ``Δt = 0.05`` with exact derivatives and energies, split 80/20
into training and validation by trajectory; ``n_test`` further trajectories
on ``[0, 120]``. Both models are trained on ``[0, 20]`` and rolled out from
the test initial states with 16 RK4 steps per sampling interval: the
``[0, 20]`` horizon is the training window, ``[0, 120]`` six times longer.

The amplitude ``a = 0.2`` is chosen, and reported, because the arm is
chaotic at larger amplitudes: at ``a = 0.5`` (the ``sphnn train`` default) a
``10⁻⁶`` perturbation of the initial state grows to the size of the states
by ``t ≈ 60`` (measured here on the true system), so no model, however
accurate, can have a small error at ``t = 120`` there; at ``a = 0.2`` the
motion is regular (the perturbation grows linearly).

Training (the paper's ``L_VER = L_vf + λ_E L_E + L_roll``, a curriculum):
``steps_vf`` steps of ``L_vf + λ_E L_E`` (the rollout weight at 0, where
[`sphnn.nn.ver_loss`][sphnn.nn.ver_loss]'s own ramp starts) and then ``steps_roll`` steps
of the full ``L_VER`` with the one-period (``2π``) implicit-midpoint rollout
at the data step ``Δt``. The one-period rollout costs ~20× a vector-field
step, so the ramp inside one fit would spend the budget on a slowly learning
objective. The MLP ([`MLPField`][sphnn.nn.MLPField], a black-box ``ẋ = f_θ(x)``)
gets the vector-field MSE ``L_vf`` for the same total number of steps.
Validation curves are ``L_vf`` on the validation trajectories for both
models (the one metric they share); the training curves are each model's own
objective (``L_VER ≥ L_vf`` for the PHNN).

Measured against the paper's claims: the validation ``L_vf`` (lower, and the
step at which a common level is reached), the relative MAE on ``[0, 20]``
and the phase lag of ``q₁`` at ``t = 20``, ``MAE(t)`` at ``t = 20`` and
``t = 120`` with the ratio MLP/PHNN, and the growth of each model's error.
Also reported: the PHNN before the rollout phase (the effect of ``L_roll``),
and ``L_roll`` of the *true* vector field under the implicit midpoint rule
at ``Δt`` — the floor the rollout term cannot go below, which pulls
``f_θ`` towards the midpoint rule's modified vector field.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .. import nn, plots
from ..systems import robot_arm
from .base import Claim, Context, Result
from .helpers import (
    CURVE_STYLES,
    MID_LABEL,
    MLP_LABEL,
    PHNN_LABEL,
    STYLES,
    TRUE_MID_LABEL,
    TRUTH_LABEL,
    at,
    best_val,
    divergence,
    first_step_below,
    fit_mlp,
    fit_ver,
    mae_t,
    midpoint_floor,
    midpoint_rollouts,
    phase_lag,
    short_keys,
    window_mean,
)
from .settings import Settings


@dataclass(frozen=True)
class ArmSettings(Settings):
    """The settings of the robot arm: the defaults are the quick profile."""

    x0_range: float = 0.2
    n_traj: int = 25
    n_test: int = 8
    t_train: float = 20.0
    t_long: float = 120.0
    dt: float = 0.05
    width: int = 64
    depth: int = 2
    steps_vf: int = 12000
    steps_roll: int = 300
    lr: float = 3e-3
    lr_roll: float = 3e-4
    batch_size: int = 256
    lam_E: float = 1.0
    period: float = 2 * math.pi
    n_rollouts: int = 4
    chaos_x0_range: float = 0.5

    @classmethod
    def full(cls):
        """The paper-sized profile."""
        return cls(n_traj=50, n_test=16, width=128, steps_vf=40000, steps_roll=2000,
                   batch_size=512, n_rollouts=8)


SETTINGS = ArmSettings


def _fmt(v) -> str:
    return "diverged" if not np.isfinite(v) else f"{v:.3g}"


def _ratio(a, b) -> float:
    if not np.isfinite(a):
        return math.inf
    return float(a / b) if b > 0 else math.inf


# ----------------------------------------------------------------------- run
def run(ctx: Context) -> Result:
    s = ArmSettings.of(ctx)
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
    chaos_range = s.chaos_x0_range
    rel_threshold = 0.05  # "nearly indistinguishable": relative MAE on [0, t_train] below 5 %
    low_threshold = 0.10  # "errors remain low": relative MAE at t_long below 10 %
    t_short = t_train

    system = robot_arm()
    d = 3
    sampler = nn.uniform(-amp, amp)
    data = nn.generate(system, n_traj, t_train, dt, key=ctx.key(0), x0=sampler)
    train, val = data.split((0.8, 0.2), seed=ctx.seed)
    test = nn.generate(system, n_test, t_long, dt, key=ctx.key(1), x0=sampler)
    t = np.asarray(test.t[0])
    x_true = np.asarray(test.x)

    start = time.perf_counter()
    phnn = fit_ver(nn.HNN(2 * d, width=width, depth=depth, key=ctx.key(2)), train, val,
                   lam_E=lam_E, period=period, steps_vf=steps_vf, steps_roll=steps_roll, lr=lr,
                   lr_roll=lr_roll, batch_size=batch_size, n_rollouts=n_rollouts,
                   seed=ctx.seed, progress=ctx.progress)
    mlp = fit_mlp(nn.MLPField(2 * d, width=width, depth=depth, key=ctx.key(3)), train, val,
                  steps=steps_vf + steps_roll, lr=lr, batch_size=batch_size, seed=ctx.seed,
                  progress=ctx.progress)
    train_seconds = time.perf_counter() - start

    preds = {PHNN_LABEL: np.asarray(nn.rollout(phnn["model"], test.x[:, 0], test.t[0])),
             MLP_LABEL: np.asarray(nn.rollout(mlp["model"], test.x[:, 0], test.t[0]))}
    pred_phase1 = np.asarray(nn.rollout(phnn["phase1"], test.x[:, 0], test.t[0]))
    maes = {k: mae_t(x_true, v) for k, v in preds.items()}
    mae_phase1 = mae_t(x_true, pred_phase1)
    # The integrator L_roll trains for: implicit midpoint at the data step.
    n_steps = len(t) - 1
    mae_mid = mae_t(x_true, midpoint_rollouts(phnn["model"].as_system(), test.x[:, 0], dt,
                                                n_steps))
    mae_true_mid = mae_t(x_true, midpoint_rollouts(system, test.x[:, 0], dt, n_steps))
    scale = float(np.abs(x_true).mean())

    # --- chaos check on the true system (regular at amp, chaotic at chaos_range?)
    k_chaos = ctx.key(4)
    _, div_used = divergence(system, test.x[:, 0], t_long, dt, k_chaos)
    x0_big = sampler(k_chaos, n_test, 2 * d) * (chaos_range / amp)
    _, div_big = divergence(system, x0_big, t_long, dt, k_chaos)
    floor = midpoint_floor(system, train, period)

    # --- training curves
    hp, hm = phnn["history"], mlp["history"]
    best_p, best_m = best_val(hp), best_val(hm)
    target = 1.5 * max(best_p, best_m)
    step_p, step_m = first_step_below(hp, target), first_step_below(hm, target)
    vf = lambda model, ds: float(nn.qp_loss(model, nn.make_batch(ds, *nn.sample_indices(ds))))
    final_train_vf = {PHNN_LABEL: vf(phnn["model"], train), MLP_LABEL: vf(mlp["model"], train)}
    final_val_vf = {PHNN_LABEL: vf(phnn["model"], val), MLP_LABEL: vf(mlp["model"], val)}

    # --- per-horizon numbers
    horizon = {}
    for T in (t_short, t_long):
        row = {}
        for label, m in maes.items():
            row[label] = {
                "mae_at_t": at(t, m, T),
                "mae_mean": window_mean(t, m, 0.0, T),
                "relative_mae": window_mean(t, m, 0.0, T) / scale,
                "q1_lag": float(np.nanmean([
                    phase_lag(t, x_true[i, :, 0], preds[label][i, :, 0], end=T,
                              window=min(5.0, T / 2), max_lag=0.5) for i in range(n_test)])),
                "q1_lag_abs": float(np.nanmean([
                    abs(phase_lag(t, x_true[i, :, 0], preds[label][i, :, 0], end=T,
                                  window=min(5.0, T / 2), max_lag=0.5)) for i in range(n_test)])),
            }
        row["ratio_mlp_over_phnn_at_t"] = _ratio(row[MLP_LABEL]["mae_at_t"],
                                                 row[PHNN_LABEL]["mae_at_t"])
        horizon[f"{T:g}"] = row
    growth = {label: _ratio(window_mean(t, m, t_long - t_short, t_long),
                            window_mean(t, m, 0.0, t_short)) for label, m in maes.items()}
    hs, hl = horizon[f"{t_short:g}"], horizon[f"{t_long:g}"]

    # --- figures
    figs = []
    figs.append(plots.loss_curves(
        {PHNN_LABEL: hp, MLP_LABEL: hm}, ctx.figures / "training_curves.png",
        styles=CURVE_STYLES, ylabel="loss (validation: vector-field MSE L_vf)",
        floors={"L_roll of the true field (midpoint, Δt)": floor},
        title=f"3-DOF arm: PHNN vs MLP (PHNN's rollout term from step {steps_vf})"))
    i = 0
    for T in (t_short, t_long):
        sel = t <= T + 1e-9
        tag = f"{T:g}"
        series = lambda j, sel=sel: {TRUTH_LABEL: x_true[i, sel, j],
                                     **{k: v[i, sel, j] for k, v in preds.items()}}
        figs.append(plots.curves_vs_time(
            t[sel], series(d), ctx.figures / f"p1_t{tag}.png", ylabel="p₁(t)",
            styles=STYLES, title=f"3-DOF arm: momentum p₁, test trajectory 1, t ∈ [0, {tag}]"))
        figs.append(plots.curves_vs_time(
            t[sel], series(0), ctx.figures / f"q1_t{tag}.png", ylabel="q₁(t)",
            styles=STYLES, title=f"3-DOF arm: joint angle q₁, test trajectory 1, t ∈ [0, {tag}]"))
        figs.append(plots.curves_vs_time(
            t[sel][1:], {**{k: v[sel][1:] for k, v in maes.items()},
                         MID_LABEL: mae_mid[sel][1:], TRUE_MID_LABEL: mae_true_mid[sel][1:]},
            ctx.figures / f"mae_t{tag}.png",
            ylabel="MAE(t) (mean over test trajectories, q and p)", logy=True, styles=STYLES,
            title=f"3-DOF arm: mean absolute error, {n_test} test trajectories, "
                  f"t ∈ [0, {tag}]"))
        figs.append(plots.phase_curves(
            {TRUTH_LABEL: x_true[i, sel][:, [0, d]],
             **{k: v[i, sel][:, [0, d]] for k, v in preds.items()}},
            ctx.figures / f"phase_t{tag}.png", labels=("q₁", "p₁"), styles=STYLES,
            equal=False, title=f"3-DOF arm: phase portrait (q₁, p₁), t ∈ [0, {tag}]"))

    # --- claims
    lower = best_p < best_m
    faster = step_p is not None and (step_m is None or step_p < step_m)
    claims = [
        Claim("PHNN converges faster and lower than the MLP",
              "PHNN converges faster and lower; training and validation track closely",
              f"best validation L_vf: PHNN {best_p:.3g}, MLP {best_m:.3g}; steps to reach "
              f"{target:.3g}: PHNN {step_p}, MLP {step_m}; final train/validation L_vf: PHNN "
              f"{final_train_vf[PHNN_LABEL]:.3g}/{final_val_vf[PHNN_LABEL]:.3g}, MLP "
              f"{final_train_vf[MLP_LABEL]:.3g}/{final_val_vf[MLP_LABEL]:.3g}",
              lower and faster,
              "validation metric L_vf for both models; 'faster' = first evaluation at "
              "1.5 × the larger best value"),
        Claim("PHNN trajectories nearly indistinguishable from ground truth",
              f"on [0, {t_short:g}] the PHNN is on top of the truth",
              f"relative MAE on [0, {t_short:g}]: PHNN {hs[PHNN_LABEL]['relative_mae']:.1%} "
              f"(MLP {hs[MLP_LABEL]['relative_mae']:.1%}); MAE at t = {t_short:g}: PHNN "
              f"{_fmt(hs[PHNN_LABEL]['mae_at_t'])}, mean|x| = {scale:.3g}",
              hs[PHNN_LABEL]["relative_mae"] < rel_threshold,
              f"'indistinguishable' taken as relative MAE (mean MAE / mean|x|) < "
              f"{rel_threshold:.0%}"),
        Claim("the MLP shows phase lag (the PHNN tracks the phase)",
              "the MLP accumulates phase error, the PHNN tracks amplitude and phase",
              f"mean |time shift| of q₁ over t ∈ [{t_short - 5:g}, {t_short:g}]: PHNN "
              f"{hs[PHNN_LABEL]['q1_lag_abs']:.3f}, MLP {hs[MLP_LABEL]['q1_lag_abs']:.3f} "
              f"(signed mean: PHNN {hs[PHNN_LABEL]['q1_lag']:+.3f}, MLP "
              f"{hs[MLP_LABEL]['q1_lag']:+.3f}); over [{t_long - 5:g}, {t_long:g}]: PHNN "
              f"{hl[PHNN_LABEL]['q1_lag_abs']:.3f}, MLP {hl[MLP_LABEL]['q1_lag_abs']:.3f}",
              hs[MLP_LABEL]["q1_lag_abs"] > hs[PHNN_LABEL]["q1_lag_abs"],
              "shift s, |s| ≤ 0.5, minimising the squared difference of q₁(t) and the "
              "prediction at t + s; either sign is a phase error"),
        Claim("PHNN errors remain low and consistent",
              f"the PHNN's error stays low and bounded on [0, {t_long:g}]",
              f"MAE at t = {t_short:g}: PHNN {_fmt(hs[PHNN_LABEL]['mae_at_t'])}; at t = "
              f"{t_long:g}: {_fmt(hl[PHNN_LABEL]['mae_at_t'])} "
              f"({hl[PHNN_LABEL]['mae_at_t'] / scale:.0%} of mean|x|); mean MAE on the last "
              f"{t_short:g} / on the first {t_short:g}: {growth[PHNN_LABEL]:.3g}",
              hl[PHNN_LABEL]["mae_at_t"] / scale < low_threshold,
              f"'low' taken as MAE(t = {t_long:g}) < {low_threshold:.0%} of mean|x|"),
        Claim("MLP errors increase over time, above the PHNN's",
              "the MLP's error grows progressively",
              f"MAE at t = {t_short:g}: MLP {_fmt(hs[MLP_LABEL]['mae_at_t'])} vs PHNN "
              f"{_fmt(hs[PHNN_LABEL]['mae_at_t'])} (MLP/PHNN "
              f"{hs['ratio_mlp_over_phnn_at_t']:.3g}); at t = {t_long:g}: MLP "
              f"{_fmt(hl[MLP_LABEL]['mae_at_t'])} vs PHNN {_fmt(hl[PHNN_LABEL]['mae_at_t'])} "
              f"(MLP/PHNN {hl['ratio_mlp_over_phnn_at_t']:.3g}); growth (last {t_short:g} / first "
              f"{t_short:g}): MLP {growth[MLP_LABEL]:.3g}, PHNN {growth[PHNN_LABEL]:.3g}",
              growth[MLP_LABEL] > 2 and hs[MLP_LABEL]["mae_at_t"] > hs[PHNN_LABEL]["mae_at_t"]
              and hl[MLP_LABEL]["mae_at_t"] > hl[PHNN_LABEL]["mae_at_t"],
              "both models' errors grow; the ratio shows which grows more"),
    ]

    metrics = short_keys({
        "train_seconds": round(train_seconds, 2),
        "training": {
            "best_val_vf_mse": {PHNN_LABEL: best_p, MLP_LABEL: best_m},
            "steps_to_target": {PHNN_LABEL: step_p, MLP_LABEL: step_m, "target": target},
            "final_train_vf_mse": final_train_vf, "final_val_vf_mse": final_val_vf,
            "stopped": {PHNN_LABEL: phnn["stopped"], MLP_LABEL: mlp["stopped"]},
            "train_time_s": {PHNN_LABEL: round(phnn["train_time"], 2),
                             MLP_LABEL: round(mlp["train_time"], 2)},
            "midpoint_rollout_floor": floor,
        },
        "horizons": horizon,
        "error_growth": growth,
        "mean_abs_state": scale,
        "implicit_midpoint_rollouts": {
            "phnn": {f"mae_at_{T:g}": at(t, mae_mid, T) for T in (t_short, t_long)},
            "true_field": {f"mae_at_{T:g}": at(t, mae_true_mid, T) for T in (t_short, t_long)},
        },
        "phnn_before_rollout_phase": {
            f"mae_at_{t_short:g}": at(t, mae_phase1, t_short),
            f"mae_at_{t_long:g}": at(t, mae_phase1, t_long),
            f"mae_mean_0_{t_long:g}": window_mean(t, mae_phase1, 0.0, t_long),
        },
        "chaos": {
            f"perturbation_1e-6_at_{t_long:g}_x0_range_{amp:g}": float(div_used[-1]),
            f"perturbation_1e-6_at_{t_long:g}_x0_range_{chaos_range:g}": float(div_big[-1]),
            f"perturbation_1e-6_at_{t_short:g}_x0_range_{chaos_range:g}": at(t, div_big,
                                                                             t_short),
        },
        "mae_t": {k: v[:: max(1, round(1.0 / dt))].tolist() for k, v in maes.items()},
    })
    config = {
        "system": {"name": "robot_arm", **dict(system.params)},
        "data": {"n_traj": n_traj, "split": [0.8, 0.2], "x0": f"uniform[-{amp:g}, {amp:g}]^6",
                 "t_train": t_train, "dt": dt, "derivatives": "exact", "n_test": n_test,
                 "t_test": t_long, "n_train": train.n_traj, "n_val": val.n_traj},
        "phnn": {"model": "HNN (f = J∇H_θ)", "width": width, "depth": depth,
                 "activation": "tanh", "loss": "ver", "lam_E": lam_E, "period": period,
                 "n_rollouts": n_rollouts, "rollout_solver": "newton",
                 "steps_vf": steps_vf, "lr": lr, "steps_roll": steps_roll, "lr_roll": lr_roll,
                 "schedule": "cosine", "model_selection": "phase 1 best validation L_vf; "
                 "phase 2 last parameters"},
        "mlp": {"model": "MLPField (autonomous)", "width": width, "depth": depth,
                "activation": "tanh", "loss": "qp (L_vf)", "steps": steps_vf + steps_roll,
                "lr": lr, "schedule": "cosine", "model_selection": "best validation L_vf"},
        "batch_size": batch_size,
        "rollout": "16 RK4 steps per sampling interval",
        "chaos_x0_range": chaos_range,
        "thresholds": {"indistinguishable_relative_mae": rel_threshold,
                       "low_relative_mae": low_threshold},
    }
    summary = (
        f"3-DOF arm (k = (4, 2, 1), no damping), {train.n_traj} training / {val.n_traj} "
        f"validation trajectories from U[−{amp:g}, {amp:g}]⁶ on [0, {t_train:g}] (Δt = {dt:g}); "
        f"{n_test} test trajectories rolled out to t = {t_long:g}. PHNN = J∇H_θ trained with "
        f"L_VER ({steps_vf} steps of L_vf + λ_E L_E, then {steps_roll} of the full loss with the "
        f"{period:.3g}-long midpoint rollout); MLP with L_vf for {steps_vf + steps_roll} steps. "
        f"MAE at t = {t_short:g}: PHNN {_fmt(hs[PHNN_LABEL]['mae_at_t'])}, MLP "
        f"{_fmt(hs[MLP_LABEL]['mae_at_t'])}; at t = {t_long:g}: PHNN "
        f"{_fmt(hl[PHNN_LABEL]['mae_at_t'])}, MLP {_fmt(hl[MLP_LABEL]['mae_at_t'])} "
        f"(mean |x| = {scale:.3g}). The rollout phase changed the PHNN's MAE at t = {t_long:g} "
        f"from {at(t, mae_phase1, t_long):.3g} to {hl[PHNN_LABEL]['mae_at_t']:.3g}; the true "
        f"field's own midpoint L_roll at Δt is {floor:.2g}. At U[−{chaos_range:g}, "
        f"{chaos_range:g}]⁶ the true arm is chaotic: a 1e-6 perturbation grows to "
        f"{div_big[-1]:.2g} by t = {t_long:g} (at U[−{amp:g}, {amp:g}]⁶: {div_used[-1]:.2g})."
    )
    return Result(config, metrics, claims, [f"figures/{f.name}" for f in figs], summary)
