"""Helpers shared by the experiments: measurements, fits and figure styles.

One module for what several experiments use (none imports from a sibling
experiment): error measures of a learned drift or noise, the validation-loss
summaries of a training history, the ``L_VER`` curriculum and its MLP
baseline, rollout comparisons, and the labels and styles of the figures.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .. import nn
from ..solve import solve


# --------------------------------------------------- drift and noise errors
def grid_states(half_width: float, n: int):
    """``n × n`` states on ``[−a, a]²``, ``(n², 2)``."""
    g = jnp.linspace(-half_width, half_width, n)
    q, p = jnp.meshgrid(g, g, indexing="ij")
    return jnp.stack([q.ravel(), p.ravel()], -1)


def drift_error(model, system, X) -> float:
    """Relative RMS error ``√(mean‖f̂ − f‖² / mean‖f‖²)`` of a drift at the states ``X``."""
    f = jax.vmap(lambda x: system.drift(0.0, x))(X)
    fh = jax.vmap(lambda x: model.drift(0.0, x))(X)
    return float(jnp.sqrt(jnp.mean(jnp.sum((fh - f) ** 2, -1)) / jnp.mean(jnp.sum(f**2, -1))))


def noise_amplitudes(model, X):
    """``√diag(Σ_θΣ_θᵀ)`` at the states ``X``, ``(k, n)``."""
    S = jax.vmap(lambda x: model.diffusion(0.0, x))(X)
    return np.asarray(jnp.sqrt(jnp.einsum("bik,bik->bi", S, S)))


def relative_rmse(x_true, x_pred) -> float:
    return float(jnp.sqrt(jnp.mean(jnp.sum((x_pred - x_true) ** 2, -1))
                          / jnp.mean(jnp.sum(x_true**2, -1))))


def final(history, key="val_loss") -> float:
    values = np.asarray(history[key], float)
    values = values[np.isfinite(values)]
    return float(values[-1]) if values.size else float("nan")


def best(history, key="val_loss") -> float:
    values = np.asarray(history[key], float)
    values = values[np.isfinite(values)]
    return float(values.min()) if values.size else float("nan")


def eval_interval(steps: int, evaluations: int = 15, most: int = 100) -> int:
    """About ``evaluations`` validation points, at most every ``most`` steps, and
    a divisor of ``steps`` (the trainer compiles one chunk length only then)."""
    target = max(1, min(most, steps // evaluations))
    return max(d for d in range(1, target + 1) if steps % d == 0)


def test_loss(loss, model, data) -> float:
    """``loss`` over every transition of ``data``."""
    return float(loss(model, nn.make_batch(data, *nn.sample_indices(data))))


# ------------------------------------------------- labels and figure styles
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
