"""Experiment ``arm``: the 3-DOF robot arm, ``L_VER`` PHNN vs an MLP baseline (paper §5).

System: :func:`sphnn.systems.robot_arm` with its defaults (three unit rods,
joint springs ``k = (4, 2, 1)``, no gravity, no damping): a conservative
system, so the paper's ``L_VER`` model ``f_θ = J∇H_θ`` (an
:class:`~sphnn.nn.HNN`, called "PHNN" in the paper and in the figures) can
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
:func:`sphnn.nn.ver_loss`'s own ramp starts) and then ``steps_roll`` steps
of the full ``L_VER`` with the one-period (``2π``) implicit-midpoint rollout
at the data step ``Δt``. The one-period rollout costs ~20× a vector-field
step, so the ramp inside one fit would spend the budget on a slowly learning
objective. The MLP (:class:`~sphnn.nn.MLPField`, a black-box ``ẋ = f_θ(x)``)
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

import jax.numpy as jnp
import numpy as np

from .. import nn, plots
from ..solve import solve
from ..systems import robot_arm
from .base import Claim, Context, Result

PHNN_LABEL = "PHNN (J∇H_θ, L_VER)"
MLP_LABEL = "MLP (L_vf)"
TRUTH_LABEL = "ground truth"
STYLES = {
    TRUTH_LABEL: {"color": "k", "lw": 1.8},
    PHNN_LABEL: {"color": "tab:blue", "lw": 1.2},
    MLP_LABEL: {"color": "tab:orange", "lw": 1.2, "ls": "--"},
}
MID_LABEL = "PHNN, implicit midpoint at Δt"
TRUE_MID_LABEL = "true field, implicit midpoint at Δt"
STYLES.update({MID_LABEL: {"color": "tab:blue", "lw": 0.9, "ls": ":"},
               TRUE_MID_LABEL: {"color": "0.45", "lw": 0.9, "ls": ":"}})
CURVE_STYLES = {PHNN_LABEL: {"color": "tab:blue", "marker": "o"},
                MLP_LABEL: {"color": "tab:orange", "marker": "s"}}


# ------------------------------------------------------------------ training
def merge_histories(first: dict, second: dict) -> dict:
    """``second`` appended to ``first`` with its steps and times shifted."""
    s0 = first["step"][-1] if first["step"] else 0
    t0 = first["time"][-1] if first["time"] else 0.0
    out = {k: list(v) for k, v in first.items() if isinstance(v, list)}
    for k in out:
        extra = list(second.get(k, []))
        if k == "step":
            extra = [s + s0 for s in extra]
        elif k == "time":
            extra = [t + t0 for t in extra]
        out[k] += extra
    return out


def fit_ver(model, train, val, *, lam_E: float, period: float, steps_vf: int, steps_roll: int,
            lr: float, lr_roll: float, batch_size: int, n_rollouts: int, seed: int,
            progress: bool) -> dict:
    """Train with ``L_VER``: ``steps_vf`` steps without the rollout term, then
    ``steps_roll`` steps of the full loss (validation: ``L_vf``).

    Returns the final model (``model``: the last parameters of the rollout
    phase, which selection by ``L_vf`` would undo), the model before the
    rollout phase (``phase1``), the merged history and bookkeeping."""
    vf_val = nn.qp_loss
    r1 = nn.fit(model, train, nn.ver_loss(lam_E, rollout_weight=0.0), val_data=val,
                val_loss=vf_val, steps=steps_vf, batch_size=batch_size, lr=lr,
                eval_every=max(1, steps_vf // 20), seed=seed, progress=progress)
    out = {"phase1": r1.model, "model": r1.model, "history": r1.history,
           "train_time": r1.train_time, "stopped": [r1.stopped], "steps_vf": steps_vf,
           "steps_roll": 0}
    if steps_roll > 0:
        r2 = nn.fit(r1.model, train,
                    nn.ver_loss(lam_E, period=period, n_rollouts=n_rollouts, rollout_warmup=0.0),
                    val_data=val, val_loss=vf_val, steps=steps_roll, batch_size=batch_size,
                    lr=lr_roll, eval_every=max(1, steps_roll // 10), seed=seed + 1,
                    progress=progress)
        out.update(model=r2.last_model, history=merge_histories(r1.history, r2.history),
                   train_time=r1.train_time + r2.train_time,
                   stopped=[r1.stopped, r2.stopped], steps_roll=steps_roll)
    return out


def fit_mlp(model, train, val, *, steps: int, lr: float, batch_size: int, seed: int,
            progress: bool) -> dict:
    """The baseline: ``L_vf`` (``qp_loss``) for ``steps`` steps, best validation model."""
    r = nn.fit(model, train, nn.qp_loss, val_data=val, steps=steps, batch_size=batch_size,
               lr=lr, eval_every=max(1, steps // 20), seed=seed, progress=progress)
    return {"model": r.model, "history": r.history, "train_time": r.train_time,
            "stopped": [r.stopped]}


# --------------------------------------------------------------- measurement
def best_val(history) -> float:
    v = np.asarray(history["val_loss"], float)
    v = v[np.isfinite(v)]
    return float(v.min()) if v.size else math.inf


def first_step_below(history, level: float) -> int | None:
    """The first evaluation step at which the validation loss is ≤ ``level``."""
    for s, v in zip(history["step"], history["val_loss"], strict=True):
        if np.isfinite(v) and v <= level:
            return int(s)
    return None


def mae_t(x_true, x_pred) -> np.ndarray:
    """``MAE(t)`` averaged over trajectories and components (non-finite → inf)."""
    err = np.abs(np.asarray(x_true) - np.asarray(x_pred)).mean(axis=(0, 2))
    return np.where(np.isfinite(err), err, np.inf)


def at(t, values, when: float) -> float:
    return float(np.asarray(values)[int(np.argmin(np.abs(np.asarray(t) - when)))])


def window_mean(t, values, lo: float, hi: float) -> float:
    t = np.asarray(t)
    sel = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    return float(np.mean(np.asarray(values)[sel]))


def phase_lag(t, y_true, y_pred, *, end: float, window: float, max_lag: float) -> float:
    """Time shift ``s`` (|s| ≤ ``max_lag``) minimising ``mean (y_true(t) − y_pred(t + s))²``
    over ``t ∈ [end − window, end]``: ``s > 0`` means the prediction lags behind."""
    t = np.asarray(t)
    y_true, y_pred = np.asarray(y_true), np.asarray(y_pred)
    dt = float(t[1] - t[0])
    k_max = max(1, int(round(max_lag / dt)))
    hi = int(np.argmin(np.abs(t - end)))
    lo = max(k_max, hi - int(round(window / dt)))
    hi = min(hi, len(t) - 1 - k_max)
    if hi <= lo or not np.all(np.isfinite(y_pred)):
        return math.nan
    shifts = np.arange(-k_max, k_max + 1)
    errs = [np.mean((y_true[lo:hi + 1] - y_pred[lo + s:hi + 1 + s]) ** 2) for s in shifts]
    return float(shifts[int(np.argmin(errs))] * dt)


def midpoint_floor(system, data, period: float, n: int = 4) -> float:
    """``L_roll`` of the *true* system: one-period implicit-midpoint rollouts
    at the data step from the first ``n`` trajectories against the data."""
    steps = min(max(1, round(period / data.dt)), data.n_times - 1)
    k = min(n, data.n_traj)
    pred = midpoint_rollouts(system, data.x[:k, 0], data.dt, steps)
    err = jnp.mean(jnp.sum((pred - data.x[:k, : steps + 1]) ** 2, -1), axis=1)
    return float(np.mean(np.asarray(err)))


def midpoint_rollouts(system, x0, dt: float, steps: int) -> np.ndarray:
    """Implicit-midpoint rollouts ``(P, steps + 1, n)`` of ``system``'s
    noise-free flow at step ``dt`` (the integrator of ``L_roll``) from each row
    of ``x0``."""
    sol = solve(system.noise_free(), x0, steps * dt, dt, scheme="midpoint",
                      keep_increments=False)
    return np.asarray(sol.x)


def divergence(system, x0, t1, dt, key, eps=1e-6):
    """Mean |x(t) − x̃(t)| of the true flow from ``x0`` and ``x0 + eps``: the
    intrinsic sensitivity (chaos) of the system, ``(T,)``."""
    a = nn.generate(system, x0.shape[0], t1, dt, key=key, x0=x0)
    b = nn.generate(system, x0.shape[0], t1, dt, key=key, x0=x0 + eps)
    return np.asarray(a.t[0]), np.abs(np.asarray(a.x - b.x)).mean(axis=(0, 2))


def short_keys(obj):
    """Metrics keyed ``phnn`` / ``mlp`` instead of the figure labels."""
    names = {PHNN_LABEL: "phnn", MLP_LABEL: "mlp"}
    if isinstance(obj, dict):
        return {names.get(k, k): short_keys(v) for k, v in obj.items()}
    return obj


def _fmt(v) -> str:
    return "diverged" if not np.isfinite(v) else f"{v:.3g}"


def _ratio(a, b) -> float:
    if not np.isfinite(a):
        return math.inf
    return float(a / b) if b > 0 else math.inf


# ----------------------------------------------------------------------- run
def run(ctx: Context) -> Result:
    amp = ctx.setting("x0_range", 0.2, 0.2)
    n_traj = ctx.setting("n_traj", 25, 50)
    n_test = ctx.setting("n_test", 8, 16)
    t_train = ctx.setting("t_train", 20.0, 20.0)
    t_long = ctx.setting("t_long", 120.0, 120.0)
    dt = ctx.setting("dt", 0.05, 0.05)
    width = ctx.setting("width", 64, 128)
    depth = ctx.setting("depth", 2, 2)
    steps_vf = ctx.setting("steps_vf", 12000, 40000)
    steps_roll = ctx.setting("steps_roll", 300, 2000)
    lr = ctx.setting("lr", 3e-3, 3e-3)
    lr_roll = ctx.setting("lr_roll", 3e-4, 3e-4)
    batch_size = ctx.setting("batch_size", 256, 512)
    lam_E = ctx.setting("lam_E", 1.0, 1.0)
    period = ctx.setting("period", 2 * math.pi, 2 * math.pi)
    n_rollouts = ctx.setting("n_rollouts", 4, 8)
    chaos_range = ctx.setting("chaos_x0_range", 0.5, 0.5)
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
