"""The README's main command: ``sphnn demo``.

One pass through what sphnn does, on the stochastic damped oscillator
``dq = p dt``, ``dp = (−q − c p) dt + σ dW``:

1. simulate many paths and compare the Monte Carlo ``E[H(X_t)]`` with its
   exact value (second-moment ODE, [`sphnn.moments`][sphnn.moments]);
2. keep the energy ledger (stored = dissipated + supplied + injected +
   martingale + residual) and test strong, weak and mean-square passivity;
3. learn a [`sphnn.nn.StochasticPHNN`][sphnn.nn.StochasticPHNN] (``R_θ = L Lᵀ``, diagonal ``Σ_θ``)
   from the paths with the drift–diffusion loss, compare its damping, noise and
   law with the truth, and test the learned model's passivity the same way;
4. write figures, ``metrics.json``, ``report.md`` and ``index.html``.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import plots
from .energy import check_passivity, energy_ledger
from .experiments.base import Claim, Result
from .experiments.report import write_experiment, write_index
from .moments import gaussian_moments, quadratic_expectation
from .nn import StochasticPHNN, drift_diffusion_loss, fit, generate
from .outputs import staged_output
from .simulate import simulate
from .systems import mass_spring

SETTINGS = {
    # name: (fast, default)
    "paths": (200, 1000),
    "n_traj": (16, 128),
    "steps": (150, 3000),
    "width": (16, 32),
}


@staged_output(out="out_dir", force="force", known=("demo", "index.html"), command="sphnn demo")
def run_demo(out_dir, *, fast: bool = False, force: bool = False, seed: int = 0,
             log=print) -> dict:
    """Run the demo into ``out_dir`` (refuses a non-empty folder unless ``force``).

    The run is built in a temporary sibling folder and swapped in only when it
    succeeded: a failing ``force`` run keeps the previous demo, and ``force``
    never replaces a folder holding files sphnn did not write."""
    out_dir = Path(out_dir)
    folder = out_dir / "demo"
    figures = folder / "figures"
    figures.mkdir(parents=True)
    cfg = {k: v[0] if fast else v[1] for k, v in SETTINGS.items()}
    c, sigma, T, dt = 0.3, 0.3, 10.0, 0.01
    key = jax.random.key(seed)
    start = time.perf_counter()

    # 1. simulate and compare E[H] with the exact second moments
    system = mass_spring(c=c, sigma=sigma)
    x0 = jnp.array([1.0, 0.0])
    traj = simulate(system, x0, T, dt, key=jax.random.fold_in(key, 0), n_paths=cfg["paths"])
    H = np.asarray(jax.vmap(jax.vmap(system.hamiltonian))(traj.x))
    ms, Ps = gaussian_moments(system, x0, traj.t)
    exact = np.asarray(quadratic_expectation(jnp.eye(2), ms, Ps))
    se = H.std(0, ddof=1) / np.sqrt(cfg["paths"])
    t = np.asarray(traj.t)
    rows = [{"t": float(t[k]), "mc": float(H[:, k].mean()), "se": float(se[k]),
             "exact": float(exact[k])} for k in np.searchsorted(t, [0, 1, 2.5, 5, 10])]
    z_max = max(abs(r["mc"] - r["exact"]) / r["se"] for r in rows if r["se"] > 0)

    # 2. energy ledger and passivity
    ledger = energy_ledger(system, traj)
    balance = ledger.summary(-1)
    verdicts = {k: check_passivity(system, traj, kind=k, ledger=ledger)
                for k in ("strong", "weak", "msp")}

    # 3. learn a StochasticPHNN from noisy paths, compare with the truth
    data = generate(system, cfg["n_traj"], T, 0.05, key=jax.random.fold_in(key, 1),
                    x0=lambda k, n, d: jax.random.uniform(k, (n, d), minval=-1.5, maxval=1.5))
    train, val = data.split((0.8, 0.2), seed=seed)
    model = StochasticPHNN(2, width=cfg["width"], damping="constant", diffusion="diagonal",
                           key=jax.random.fold_in(key, 2))
    result = fit(model, train, drift_diffusion_loss(lam=1.0, centred=True), val_data=val,
                 steps=cfg["steps"], batch_size=512, lr=3e-3, eval_every=max(1, cfg["steps"] // 10),
                 progress=None, seed=seed)
    learned = result.model
    R_hat = np.asarray(learned.R_matrix())
    sigma_hat = np.sqrt(np.clip(np.diag(np.asarray(learned.diffusion(0.0, x0) @
                                                   learned.diffusion(0.0, x0).T)), 0, None))
    states = np.asarray(traj.x).reshape(-1, 2)[::97]
    f_true = np.asarray(jax.vmap(lambda z: system.drift(0.0, z))(states))
    f_hat = np.asarray(jax.vmap(lambda z: learned.drift(0.0, z))(states))
    drift_error = float(np.sqrt(np.mean((f_hat - f_true) ** 2) / np.mean(f_true**2)))
    learned_sys = learned.as_system()
    learned_traj = simulate(learned_sys, x0, T, dt, key=jax.random.fold_in(key, 4),
                            n_paths=cfg["paths"])
    # The law from the same initial state: mean and variance over paths.
    x_true, x_model = np.asarray(traj.x), np.asarray(learned_traj.x)
    rms = lambda a, b: float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2)))
    law = {"mean_rel_error": rms(x_model.mean(0), x_true.mean(0)),
           "var_rel_error": rms(x_model.var(0), x_true.var(0))}
    learned_weak = check_passivity(learned_sys, learned_traj, kind="weak")

    # 4. figures and report
    figs = [
        plots.phase_portrait(traj, figures / "phase_portrait.png",
                             title=f"stochastic damped oscillator (c = {c}, σ = {sigma})"),
        plots.energy_vs_time(t, {"Monte Carlo E[H]": H.mean(0), "exact E[H]": exact},
                             figures / "energy.png",
                             bands={"Monte Carlo E[H]": (H.mean(0) - 2 * se, H.mean(0) + 2 * se)},
                             title="E[H(X_t)]: Monte Carlo (±2 s.e.) vs exact"),
        plots.energy_vs_time(
            t, {k: np.asarray(v).mean(0) for k, v in ledger.as_dict().items()
                if k in ("stored", "dissipated", "injected", "martingale", "residual")},
            figures / "energy_ledger.png", ylabel="cumulative energy (mean over paths)",
            zero_line=True,
            title="energy ledger: stored = dissipated + injected + martingale + residual"),
        plots.energy_vs_time(
            t, {"true E[q]": x_true[:, :, 0].mean(0), "learned E[q]": x_model[:, :, 0].mean(0),
                "true Var[p]": x_true[:, :, 1].var(0), "learned Var[p]": x_model[:, :, 1].var(0)},
            figures / "learned_law.png", ylabel="moment over paths",
            title=f"learned SDE vs truth from x₀ = (1, 0), {cfg['paths']} paths each"),
        plots.training_curves(result.history, figures / "training.png",
                              title="StochasticPHNN, drift–diffusion loss"),
    ]
    claims = [
        Claim("Monte Carlo E[H] matches its exact value", "E[H] from the second-moment ODE",
              f"max |z| = {z_max:.2f} at t ∈ {{1, 2.5, 5, 10}}", z_max < 4),
        Claim("the noise injects σ²/2 per unit time", f"∫σ²/2 dt = {sigma**2 / 2 * T:.3f}",
              f"ledger: injected {balance['injected']:.3f}",
              abs(balance["injected"] - sigma**2 / 2 * T) < 1e-9),
        # Only the drift (J − R)∇H is checked: beside a free H_θ the split into R_θ and H_θ
        # is not identifiable, so R_θ is recorded in metrics.json but not claimed.
        Claim("learned drift", "(J − R)∇H of the true system",
              f"relative RMS error {drift_error:.3f} on the visited states",
              drift_error < 0.2, "R_θ itself is not compared: beside a free H_θ it is not "
              "identifiable (impose R_mask or a Separable H to learn the physical one)"),
        Claim("learned noise", f"σ_p = {sigma}", f"σ_θ,p = {sigma_hat[1]:.3f}",
              abs(sigma_hat[1] - sigma) < 0.2 * sigma),
        Claim("learned law from x₀ = (1, 0)", "mean and variance over time of the true SDE",
              f"relative RMS error: mean {law['mean_rel_error']:.2f}, variance "
              f"{law['var_rel_error']:.2f}", law["mean_rel_error"] < 0.3),
    ]
    metrics = {
        "E_H": rows, "ledger_at_T": balance,
        "passivity": {k: {"holds": r.holds, "margin": r.margin} for k, r in verdicts.items()},
        "learned": {"R": R_hat.tolist(), "sigma": sigma_hat.tolist(),
                    "drift_rel_error": drift_error,
                    "law_mean_rel_error": law["mean_rel_error"],
                    "law_var_rel_error": law["var_rel_error"],
                    "weak_passivity": learned_weak.holds,
                    "train_time_s": result.train_time, "stopped": result.stopped},
        "wall_time_s": round(time.perf_counter() - start, 2),
    }
    verdict_lines = "\n".join(f"- *{k}*: {r.verdict}" for k, r in verdicts.items())
    summary = (
        f"Stochastic damped oscillator, c = {c}, σ = {sigma}: {cfg['paths']} Euler–Maruyama paths,"
        f" dt = {dt}, t ∈ [0, {T:g}].\n\nPassivity of the true system:\n\n{verdict_lines}\n\n"
        f"A StochasticPHNN trained for {result.steps_done} steps on {train.n_traj} noisy "
        f"trajectories learned the drift to {drift_error:.1%} (relative RMS) and σ_p = "
        f"{sigma_hat[1]:.3f} (true {sigma}); its own paths are weakly passive: "
        f"{learned_weak.holds}.")
    config = {"system": "mass_spring", "c": c, "sigma": sigma, "t1": T, "dt": dt, "seed": seed,
              "fast": fast, **cfg}
    write_experiment("demo", folder, Result(config, metrics, claims,
                                             [f"figures/{f.name}" for f in figs], summary))
    index = write_index(out_dir)
    return {"rows": rows, "ledger": balance, "verdicts": verdicts, "learned": metrics["learned"],
            "claims": claims, "index": index, "report": folder / "report.md",
            "wall_time_s": metrics["wall_time_s"]}
