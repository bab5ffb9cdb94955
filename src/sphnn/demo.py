"""The README's main command: ``sphnn demo``.

Simulates the damped stochastic mass-spring with many paths, compares the Monte
Carlo ``E[H(X_t)]`` with its exact value (second-moment ODE, :mod:`sphnn.moments`)
and writes a phase portrait.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import plots
from .moments import gaussian_moments, quadratic_expectation
from .simulate import simulate
from .systems import mass_spring


def run_demo(out_dir, *, n_paths: int = 1000, force: bool = False, seed: int = 0) -> dict:
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()) and not force:
        raise FileExistsError(f"{out_dir} exists and is not empty; pass --force to overwrite it")
    out_dir.mkdir(parents=True, exist_ok=True)
    sys = mass_spring(c=0.3, sigma=0.3)
    x0 = jnp.array([1.0, 0.0])
    traj = simulate(sys, x0, 10.0, 0.01, key=jax.random.key(seed), n_paths=n_paths,
                    save_every=10)
    H = np.asarray(jax.vmap(jax.vmap(sys.hamiltonian))(traj.x))
    ms, Ps = gaussian_moments(sys, x0, traj.t)
    exact = np.asarray(quadratic_expectation(jnp.eye(2), ms, Ps))
    rows = []
    for t in (0.0, 1.0, 2.5, 5.0, 10.0):
        k = int(np.argmin(np.abs(np.asarray(traj.t) - t)))
        se = float(H[:, k].std(ddof=1) / np.sqrt(n_paths))
        rows.append({"t": float(traj.t[k]), "mc": float(H[:, k].mean()), "se": se,
                     "exact": float(exact[k])})
    figure = plots.phase_portrait(traj, out_dir / "phase_portrait.png",
                                  title="damped stochastic mass-spring (c = 0.3, σ = 0.3)")
    plots.energy_vs_time(
        np.asarray(traj.t),
        {"Monte Carlo E[H]": H.mean(0), "exact E[H]": exact},
        out_dir / "energy.png",
        bands={"Monte Carlo E[H]": (H.mean(0) - 2 * H.std(0) / np.sqrt(n_paths),
                                    H.mean(0) + 2 * H.std(0) / np.sqrt(n_paths))},
        title="E[H(X_t)]: Monte Carlo (±2 s.e.) vs exact",
    )
    metrics = out_dir / "metrics.json"
    metrics.write_text(json.dumps({"rows": rows, "n_paths": n_paths, "seed": seed}, indent=2))
    return {"rows": rows, "figure": figure, "metrics": metrics}
