"""Experiment ``undamped``: energy drift of unstructured vs structured models (paper §5 remark).

The paper's remark on the undamped mass-spring: networks that "only
empirically learn the flow" drift off the constant-energy orbit ("predicted
amplitudes drift above (stochastic model) or below (deterministic model)"),
and embedding the port-Hamiltonian structure in a stochastic network is the
announced remedy. Here the undamped spring ``H = (q² + p²)/2`` (``c = 0``) is
learned by

- unstructured models: [`MLPField`][sphnn.nn.MLPField] (a black-box field) and the
  paper's pHNN of eq. (40) with *free* damping ``N`` (nothing stops it from
  learning a small ``N ≠ 0``), both with ``L_qp``; and the paper's stochastic
  model, the same free-``N`` pHNN with a learned diagonal ``Σ`` trained with
  ``L_DDpHNN`` ([`NoisyPHNN`][sphnn.nn.NoisyPHNN]);
- structured models: [`HNN`][sphnn.nn.HNN] (``J∇H_θ``) with ``L_qp`` and a
  [`StochasticPHNN`][sphnn.nn.StochasticPHNN] without damping (``R = 0``: drift
  ``J∇H_θ``, learned ``Σ``) with ``L_DDpHNN``; optionally
  (``damped_variant``) the mass-spring DDpHNN with a learned ``R = LLᵀ ⪰ 0``.

Data as in ``mass-spring`` (x₀ ~ U[−1, 1]², t ∈ [0, 30], Δt = 0.1): exact
derivatives of the noise-free spring for ``L_qp``; SDE paths with ``σ = 0.1``
on p, increments only, for ``L_DDpHNN`` (centred second moment by default, see
``mass-spring``: the drift part is the paper's). The paths are simulated by
the implicit midpoint scheme (10 substeps per Δt; for additive noise the Itô
and Stratonovich readings agree), not Euler–Maruyama: on an undamped
oscillator EM multiplies the energy by ``1 + h²`` per step (measured: E[H]
0.81 instead of 0.65 at t = 30 from H₀ = 0.5 with h = 0.01), an energy drift of
the *data* that would be confused with the models'. The stochastic models'
SDE paths use the same scheme (their noise is constant).

Every model's noise-free flow (16 RK4 steps per Δt; for the stochastic models
their Itô drift) is rolled out from unseen initial states
to ``t = 100`` and the *true* energy along it is measured: the relative drift
is ``|⟨H⟩_last period − ⟨H⟩_first period| / ⟨H⟩_first period`` (aggregated
over the initial states), which ignores the bounded oscillation of a model
that conserves its own ``H_θ ≠ H``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .. import nn, plots
from ..simulate import simulate
from ..systems import mass_spring
from .base import Claim, Context, Result
from .helpers import best, eval_interval, final
from .settings import Settings


@dataclass(frozen=True)
class UndampedSettings(Settings):
    """The settings of the undamped spring: the defaults are the quick profile."""

    n_traj: int = 25
    t1: float = 30.0
    dt: float = 0.1
    sigma: float = 0.1
    substeps: int = 10
    scheme: str = "midpoint"
    t_long: float = 100.0
    steps: int = 1500
    width: int = 32
    depth: int = 2
    batch_size: int = 256
    lr: float = 3e-3
    lam: float = 1.0
    alpha: float = 1e-5
    centred: bool = True
    n_eval: int = 8
    sde_paths: int = 100
    damped_variant: bool = True

    @classmethod
    def full(cls):
        """The paper-sized profile."""
        return cls(steps=10000, width=64, lr=2e-3, n_eval=25, sde_paths=500)


SETTINGS = UndampedSettings


def energy_drift(H, window: int) -> dict:
    """Drift of the energies ``H (P, T)``: first- vs last-window means, and the
    largest deviation from ``H(0)``, aggregated over the ``P`` initial states
    (sums of the deviations over sums of the energies)."""
    first = H[:, :window].mean(1)
    last = H[:, -window:].mean(1)
    return {"rel_drift": float(np.sum(np.abs(last - first)) / np.sum(first)),
            "signed_drift": float(np.sum(last - first) / np.sum(first)),
            "max_rel_dev": float(np.sum(np.max(np.abs(H - H[:, :1]), 1)) / np.sum(H[:, 0]))}


def run(ctx: Context) -> Result:
    s = UndampedSettings.of(ctx)
    n_traj = s.n_traj
    t1 = s.t1
    dt = s.dt
    sigma = s.sigma
    substeps = s.substeps
    scheme = s.scheme
    t_long = s.t_long
    steps = s.steps
    width = s.width
    depth = s.depth
    batch_size = s.batch_size
    lr = s.lr
    lam = s.lam
    alpha = s.alpha
    centred = s.centred
    n_eval = s.n_eval
    sde_paths = s.sde_paths
    damped_variant = s.damped_variant
    eval_every = eval_interval(steps)

    det_sys = mass_spring(c=0.0)
    sde_sys = mass_spring(c=0.0, sigma=sigma)
    key = ctx.key(0)
    det = nn.generate(det_sys, n_traj, t1, dt, key=key)
    sto = nn.generate(sde_sys, n_traj, t1, dt, key=key, substeps=substeps, scheme=scheme)
    d_train, d_val, _ = det.split((0.8, 0.1, 0.1), seed=ctx.seed)
    s_train, s_val, _ = sto.split((0.8, 0.1, 0.1), seed=ctx.seed)

    fit_kw = dict(steps=steps, batch_size=batch_size, lr=lr, eval_every=eval_every,
                  progress=ctx.progress)
    arch = dict(width=width, depth=depth, activation="tanh")
    dd = nn.drift_diffusion_loss(lam, alpha, centred=centred)
    specs = {  # name: (model, loss, data, structured: True, False or None = dissipative)
        "MLPField (L_qp)": (nn.MLPField(2, key=ctx.key(1), **arch), nn.qp_loss, "qp", False),
        "PHNN, free N (L_qp)": (nn.PHNN(2, damping="free", key=ctx.key(2), **arch), nn.qp_loss,
                                "qp", False),
        "HNN (L_qp)": (nn.HNN(2, key=ctx.key(3), **arch), nn.qp_loss, "qp", True),
        "pHNN-SDE, free N (L_DD)": (
            nn.NoisyPHNN(nn.PHNN(2, damping="free", key=ctx.key(4), **arch)), dd, "dd", False),
        "StochasticPHNN, R = 0 (L_DD)": (
            nn.StochasticPHNN(2, damping=None, key=ctx.key(5), **arch), dd, "dd", True),
    }
    if damped_variant:
        specs["StochasticPHNN, R = LLᵀ (L_DD)"] = (
            nn.StochasticPHNN(2, damping="constant", key=ctx.key(6), **arch), dd, "dd", None)
    data = {"qp": (d_train, d_val), "dd": (s_train, s_val)}
    fits = {}
    for i, (name, (model, loss, which, _)) in enumerate(specs.items()):
        train, val = data[which]
        fits[name] = nn.fit(model, train, loss, val_data=val, seed=ctx.seed + i, **fit_kw)
    models = {k: r.model for k, r in fits.items()}
    structured = {k: s for k, (_, _, _, s) in specs.items()}

    # ------------------------------------------------------------ long rollouts
    x_show = jnp.array([[1.0, 0.0]])
    x_rand = nn.uniform(-1.0, 1.0)(ctx.key(7), n_eval - 1, 2)
    x0 = jnp.concatenate([x_show, x_rand])
    ev = nn.generate(det_sys, n_eval, t_long, dt, key=ctx.key(8), x0=x0)
    t = np.asarray(ev.t[0])
    H = jax.vmap(jax.vmap(det_sys.hamiltonian))
    flows = {k: nn.flow(m.as_system(), x0, t)
             for k, m in models.items()}
    window = max(1, round(2 * np.pi / dt))
    H_truth = np.asarray(H(ev.x))
    H_flow = {k: np.asarray(H(v)) for k, v in flows.items()}
    per_model = {}
    for k, m in models.items():
        rec = {**energy_drift(H_flow[k], window),
               "structured": structured[k],
               "state_mse_train_window": nn.state_mse(ev.x[:, t <= t1], flows[k][:, t <= t1]),
               "state_mse_long": nn.state_mse(ev.x, flows[k]),
               "final_train_loss": final(fits[k].history, "train_loss"),
               "final_val_loss": final(fits[k].history),
               "best_val_loss": best(fits[k].history), "stopped": fits[k].stopped,
               "train_time_s": round(fits[k].train_time, 2)}
        if isinstance(m, nn.PHNN):
            rec["learned_N"] = float(m.damping()[0, 0])
        if isinstance(m, nn.NoisyPHNN):
            rec["learned_N"] = float(m.phnn.damping()[0, 0])
            rec["learned_sigma"] = np.asarray(jnp.abs(m.s)).tolist()
        if isinstance(m, nn.StochasticPHNN):
            rec["learned_R"] = np.asarray(m.R_matrix()).tolist()
            rec["learned_sigma"] = np.abs(np.diag(np.asarray(m.diffusion(0.0, x0[0])))).tolist()
        per_model[k] = rec
    truth_drift = energy_drift(H_truth, window)

    # E[H(X_t)] of the SDEs from x_show: the truth grows at σ²/2 per unit time
    sde_dt = dt / substeps
    true_paths = simulate(sde_sys, jnp.broadcast_to(x_show[0], (sde_paths, 2)), t_long, sde_dt,
                          key=ctx.key(9), scheme=scheme, save_every=substeps,
                          keep_increments=False).x
    sde_H = {"true SDE": np.asarray(H(true_paths))}
    stochastic = [k for k, m in models.items() if m.is_stochastic]
    for i, k in enumerate(stochastic):
        xs = nn.rollout(models[k], x_show, t, key=ctx.key(10 + i), paths_per_state=sde_paths,
                        sde_substeps=substeps, scheme=scheme)
        sde_H[k] = np.asarray(H(xs))
    H0 = float(det_sys.hamiltonian(x_show[0]))
    exact_EH = H0 + sigma**2 * t / 2
    sde_growth = {k: float((v.mean(0)[-1] - H0) / t_long) for k, v in sde_H.items()}

    # ---------------------------------------------------------------- figures
    colors = {"truth": "k", "MLPField (L_qp)": "tab:red", "PHNN, free N (L_qp)": "tab:orange",
              "HNN (L_qp)": "tab:blue", "pHNN-SDE, free N (L_DD)": "tab:purple",
              "StochasticPHNN, R = 0 (L_DD)": "tab:green",
              "StochasticPHNN, R = LLᵀ (L_DD)": "tab:brown", "true SDE": "k"}
    styles = {k: {"color": c, "lw": 2.0 if k in ("truth", "true SDE") else 1.0,
                  "ls": {True: "-", False: "--", None: "-."}[structured.get(k, True)]}
              for k, c in colors.items()}
    figs = []
    figs.append(plots.loss_curves(
        {k: r.history for k, r in fits.items()}, ctx.figures / "training_curves.png",
        styles=styles, floors={f"σ² = {sigma**2:g} (noise floor of L_DD)": sigma**2},
        title="training curves (dashed: validation)"))
    show = {"truth": ev.x[0], **{k: v[0] for k, v in flows.items()}}
    figs.append(plots.states_vs_time(
        t, show, ctx.figures / "q_p_vs_time.png", styles=styles,
        title=f"undamped spring from (1, 0): noise-free flows to t = {t_long:g}"))
    ratio = lambda v: (v / v[:, :1]).mean(0)  # H(x(t))/H(x(0)), mean over the initial states
    figs.append(plots.curves_vs_time(
        t, {"truth": ratio(H_truth), **{k: ratio(v) for k, v in H_flow.items()}},
        ctx.figures / "energy_vs_time.png", ylabel="true energy H(x(t)) / H(x(0))",
        styles=styles, hline=1.0,
        title=f"energy along the flows, mean over {n_eval} initial states\n"
              "(dashed: unstructured models)"))
    kept = {k: ratio(v) for k, v in H_flow.items() if per_model[k]["rel_drift"] < 0.5}
    figs.append(plots.curves_vs_time(
        t, {"truth": ratio(H_truth), **kept}, ctx.figures / "energy_vs_time_zoom.png",
        ylabel="true energy H(x(t)) / H(x(0))", styles=styles, hline=1.0,
        title="the same, zoomed: models whose energy drifts by under 50 %"))
    figs.append(plots.phase_curves(
        show, ctx.figures / "phase_portrait.png", styles=styles,
        title=f"phase portrait, t ∈ [0, {t_long:g}]"))
    se = lambda v: 2 * v.std(0) / np.sqrt(v.shape[0])
    figs.append(plots.curves_vs_time(
        t, {"exact E[H] = H₀ + σ²t/2": exact_EH, **{k: v.mean(0) for k, v in sde_H.items()}},
        ctx.figures / "energy_sde.png",
        bands={k: (v.mean(0) - se(v), v.mean(0) + se(v)) for k, v in sde_H.items()},
        ylabel="E[H(X_t)]", styles={**styles, "exact E[H] = H₀ + σ²t/2": {
            "color": "0.5", "ls": ":", "lw": 2.0}},
        title=f"E[H] of {sde_paths} SDE paths from (1, 0) (±2 s.e.)"))

    # ----------------------------------------------------------------- claims
    uns = {k: per_model[k]["rel_drift"] for k in models if structured[k] is False}
    st = {k: per_model[k]["rel_drift"] for k in models if structured[k] is True}
    fmt = lambda d: ", ".join(f"{k} {v:.2%}" for k, v in d.items())
    det_paper = per_model["PHNN, free N (L_qp)"]
    sto_paper = per_model["pHNN-SDE, free N (L_DD)"]
    word = lambda v: "above" if v > 0 else "below"
    claims = [
        Claim("unstructured models drift in energy, structured ones do not",
              "once they deviate from the constant-energy orbit nothing forces them back; "
              "embedding the port-Hamiltonian structure remedies this",
              f"relative energy drift over t ∈ [0, {t_long:g}]: unstructured {fmt(uns)}; "
              f"structured {fmt(st)} (truth {truth_drift['rel_drift']:.1e})",
              max(st.values()) < min(uns.values()) and max(st.values()) < 0.01,
              "|⟨H⟩_last period − ⟨H⟩_first period| / ⟨H⟩_first period of the true H along "
              f"each noise-free flow from {n_eval} unseen states; holds if every structured "
              "model drifts less than every unstructured one, and by under 1 %"),
        Claim("the stochastic model drifts above, the deterministic one below",
              "amplitudes drift above (stochastic model) or below (deterministic model)",
              f"signed drift: free-N pHNN (L_qp) {det_paper['signed_drift']:+.2%} "
              f"({word(det_paper['signed_drift'])}, learned N = {det_paper['learned_N']:+.2e}); "
              f"free-N pHNN-SDE (L_DD) {sto_paper['signed_drift']:+.2%} "
              f"({word(sto_paper['signed_drift'])}, learned N = {sto_paper['learned_N']:+.2e})",
              det_paper["signed_drift"] < 0 < sto_paper["signed_drift"],
              "the sign of a free-N model's drift is the sign of its learned N, which the data "
              "do not fix for the qp fit; an increment fit is pulled towards N < 0 because "
              "E[ΔX]/Δt = (e^{JΔt} − I)/Δt·x ≈ (J − (Δt/2)I)x is numerically damped"),
    ]
    metrics = {
        "models": per_model, "truth": truth_drift, "window_steps": window,
        "sde_energy_growth_rate": sde_growth, "sde_energy_growth_rate_exact": sigma**2 / 2,
        "n_train": d_train.n_traj, "n_val": d_val.n_traj,
    }
    config = {
        "system": {"name": "mass_spring", "m": 1.0, "k": 1.0, "c": 0.0, "sigma": sigma},
        "n_traj": n_traj, "t1": t1, "dt": dt, "substeps": substeps, "scheme": scheme,
        "x0": "uniform[-1, 1]^2", "split": [0.8, 0.1, 0.1], "t_long": t_long, "steps": steps,
        "width": width, "depth": depth, "activation": "tanh", "batch_size": batch_size, "lr": lr,
        "schedule": "cosine", "eval_every": eval_every, "lam": lam, "alpha": alpha,
        "centred": centred, "n_eval": n_eval, "x_show": [1.0, 0.0], "sde_paths": sde_paths,
        "damped_variant": damped_variant,
        "models": {k: {"class": type(m).__name__, "loss": specs[k][1].name,
                       "structured": structured[k],
                       **(m.config() if hasattr(m, "config") else
                          {"phnn": m.phnn.config(), "noise": "constant diagonal"})}
                   for k, m in models.items()},
        "data": {"qp": "noise-free undamped spring, exact derivatives",
                 "dd": f"{scheme} paths (σ = {sigma:g} on p, {substeps} substeps per Δt), "
                       "increments only"},
    }
    summary = (
        f"Undamped spring, {n_traj} trajectories on t ∈ [0, {t1:g}] (Δt = {dt:g}); "
        f"{len(models)} models, {steps} Adam steps each (width {width}); noise-free flows "
        f"from {n_eval} unseen states rolled out to t = {t_long:g}. Relative energy drift: "
        + "; ".join(f"{k} {v['rel_drift']:.2%}" for k, v in per_model.items())
        + f". E[H] growth rate of the SDEs (exact σ²/2 = {sigma**2 / 2:g}): "
        + ", ".join(f"{k} {v:.2g}" for k, v in sde_growth.items()) + ".")
    return Result(config, metrics, claims, [f"figures/{f.name}" for f in figs], summary)
