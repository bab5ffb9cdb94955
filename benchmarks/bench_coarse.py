"""Learning an SDE at coarse sampling: estimator bias of every stochastic loss against Δt.

For each system (noisy damped oscillator, stochastic Duffing, stochastic Van der
Pol; σ = 0.1 on p) and sampling interval Δt ∈ {0.01, 0.05, 0.1, 0.2, 0.5}, one
data set is simulated finely (Heun, inner step ≤ 0.002) and a *parametric*
model of the right form (its physical constants and σ are the unknowns) is fitted
with each loss: the paper's L_DD (λ = 100), the centred L_DD (λ = 1), the
Euler–Maruyama NLL, training by simulation (``nn.rollout_loss``), the
local-linearisation (EKF) likelihood and the Strang-splitting likelihood. With
the network's approximation error taken out, what remains is the bias (and the
sampling error) of the estimator. Reported: the relative drift error
``‖f̂ − f‖/‖f‖`` at the data states and ``‖Σ̂Σ̂ᵀ − ΣΣᵀ‖_F/‖ΣΣᵀ‖_F``.

    .venv/bin/python benchmarks/bench_coarse.py            # full (≈ 1 h on 2 busy cores)
    .venv/bin/python benchmarks/bench_coarse.py --quick    # oscillator, Δt = 0.1, 0.5
    .venv/bin/python benchmarks/bench_coarse.py --tag more --jobs "duffing:0.05,0.2:*"
    .venv/bin/python benchmarks/bench_coarse.py --merge benchmarks/results/coarse_*.json
        # one row per (system, Δt, loss) into coarse.json, the figure and the table

Writes benchmarks/results/coarse.json (or coarse_quick.json) and the figure
docs/figures/coarse_sampling.png.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import sphnn  # noqa: E402
from sphnn import nn  # noqa: E402
from sphnn.nn.likelihood import ekf_likelihood  # noqa: E402
from sphnn.nn.splitting import splitting_likelihood  # noqa: E402
from sphnn.systems import duffing, mass_spring, van_der_pol  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIGMA = 0.1
DTS = (0.01, 0.05, 0.1, 0.2, 0.5)


class Parametric(eqx.Module):
    """A two-dimensional SDE of a known form with unknown constants ``theta``
    and noise ``exp(log_s)`` on p (the model class of one system)."""

    theta: jax.Array
    log_s: jax.Array
    form: str = eqx.field(static=True)

    @property
    def is_stochastic(self):
        return True

    @property
    def state_dim(self):
        return 2

    def as_system(self):
        th, s = self.theta, jnp.exp(self.log_s)
        noise = jnp.stack([0.0 * s, s])[:, None]
        J = sphnn.canonical_J(1)
        if self.form == "oscillator":      # θ = (k, c)
            H = lambda x: 0.5 * x[1] ** 2 + 0.5 * th[0] * x[0] ** 2
            return sphnn.PHS(H, J, R=jnp.diag(jnp.stack([0.0 * th[1], th[1]])), noise=noise,
                             validate=False)
        if self.form == "duffing":         # θ = (α, β, δ)
            H = lambda x: 0.5 * x[1] ** 2 + 0.5 * th[0] * x[0] ** 2 + 0.25 * th[1] * x[0] ** 4
            return sphnn.PHS(H, J, R=jnp.diag(jnp.stack([0.0 * th[2], th[2]])), noise=noise,
                             validate=False)
        # van der Pol, θ = (k, μ)
        H = lambda x: 0.5 * x[1] ** 2 + 0.5 * th[0] * x[0] ** 2
        extra = lambda x: jnp.stack([0.0 * x[0], th[1] * (1 - x[0] ** 2) * x[1]])
        return sphnn.PHS(H, J, noise=noise, extra_drift=extra, validate=False)

    def drift(self, t, x):
        return self.as_system().drift(t, x)

    def diffusion(self, t, x):
        return self.as_system().diffusion(t, x)

    def hamiltonian(self, x):
        return self.as_system().hamiltonian(x)


SYSTEMS = {  # the order of the full run
    "oscillator": (lambda: mass_spring(c=0.3, sigma=SIGMA), jnp.array([1.0, 0.3])),
    "duffing": (lambda: duffing(alpha=-1.0, beta=1.0, delta=0.3, gamma=0.0, sigma=SIGMA),
                jnp.array([-1.0, 1.0, 0.3])),
    "van_der_pol": (lambda: van_der_pol(mu=1.0, sigma=SIGMA), jnp.array([1.0, 1.0])),
}


def losses(dt: float) -> dict:
    return {
        "dd (paper, λ=100)": nn.drift_diffusion_loss(100.0),
        "dd centred (λ=1)": nn.drift_diffusion_loss(1.0, centred=True),
        "em-nll": nn.gaussian_nll_loss(),
        "rollout": nn.rollout_loss(period=max(1.0, 2 * dt), n_windows=8,
                                   substeps=max(1, round(dt / 0.025)), n_paths=32),
        "ekf": ekf_likelihood(substeps=max(2, round(dt / 0.05))),
        "splitting": splitting_likelihood(substeps=1),
    }


def run(systems, dts, *, n_traj: int, t1: float, steps: int, seed: int = 0, log=print,
        save=None, jobs=None):
    """Fit every loss for every (system, Δt); ``jobs`` (a list of
    ``(system, dts, loss names or None)``) restricts the grid to those cells."""
    rows = []
    if jobs is None:
        jobs = [(name, dts, None) for name in systems]
    for name, dts, only in jobs:
        build, theta = SYSTEMS[name]
        true = build()
        for dt in dts:
            sub = max(1, round(dt / 0.002))
            data = nn.generate(true, n_traj, t1, dt, key=jax.random.key(seed), substeps=sub,
                               scheme="heun", x0=nn.uniform(-1.5, 1.5) if name != "van_der_pol"
                               else nn.uniform(-2.5, 2.5))
            states = data.x.reshape(-1, 2)[::7]
            for lname, loss in losses(dt).items():
                if only is not None and lname not in only:
                    continue
                init = Parametric(0.6 * theta, jnp.log(jnp.asarray(2 * SIGMA)), name)
                t0 = time.perf_counter()
                res = nn.fit(init, data, loss, steps=steps, lr=0.05, batch_size=2048,
                             progress=False, seed=seed, divergence=1e8)
                wall = time.perf_counter() - t0
                m = res.model
                d_err = nn.drift_error(m, true, states)["rel_error"]
                s_err = nn.diffusion_error(m, true, states)["rel_error"]
                row = dict(system=name, dt=dt, loss=lname, drift_error=d_err,
                           noise_error=s_err, theta=np.asarray(m.theta).tolist(),
                           sigma=float(jnp.exp(m.log_s)), seconds=wall, stopped=res.stopped)
                rows.append(row)
                if save is not None:  # partial results survive an interrupted run
                    save(rows)
                log(f"{name:12s} Δt={dt:<5g} {lname:18s} drift {100 * d_err:7.2f} %  "
                    f"noise {100 * s_err:7.2f} %  σ̂={row['sigma']:.4f} θ̂={row['theta']} "
                    f"({wall:.0f} s)")
    return rows


def plot(rows, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    systems = list(dict.fromkeys(r["system"] for r in rows))
    names = list(dict.fromkeys(r["loss"] for r in rows))
    fig, axes = plt.subplots(2, len(systems), figsize=(4.2 * len(systems), 7), squeeze=False,
                             sharex=True)
    for j, s in enumerate(systems):
        for i, key in enumerate(("drift_error", "noise_error")):
            ax = axes[i, j]
            for k, ln in enumerate(names):
                sel = [r for r in rows if r["system"] == s and r["loss"] == ln]
                if sel:  # markers and dashes tell apart curves that coincide (ekf, splitting)
                    ax.loglog([r["dt"] for r in sel], [max(r[key], 1e-5) for r in sel],
                              marker="osv^Dx"[k % 6], ls=("-", "--", ":")[k % 3],
                              label=ln, ms=5 + (k % 2), mfc="none" if k % 2 else None)
            goal = [(0.1, 0.01 if i == 0 else 0.05), (0.5, 0.1)]
            ax.plot(*zip(*goal, strict=True), "k*", ms=10, label="goal" if j == 0 else None)
            ax.set_title(f"{s}: {'drift' if i == 0 else 'noise ΣΣᵀ'}")
            ax.set_xlabel("sampling interval Δt")
            ax.set_ylabel("relative error")
            ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(7, len(labels)),
               bbox_to_anchor=(0.5, -0.02))
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def table(rows) -> str:
    names = list(dict.fromkeys(r["loss"] for r in rows))
    out = ["| system | Δt | " + " | ".join(names) + " |",
           "|---|---|" + "---|" * len(names)]
    for s in dict.fromkeys(r["system"] for r in rows):
        for dt in dict.fromkeys(r["dt"] for r in rows if r["system"] == s):
            cells = []
            for ln in names:
                r = [r for r in rows if r["system"] == s and r["dt"] == dt and r["loss"] == ln]
                cells.append(f"{100 * r[0]['drift_error']:.2g} / {100 * r[0]['noise_error']:.2g}"
                             if r and math.isfinite(r[0]["drift_error"]) else "–")
            out.append(f"| {s} | {dt:g} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def parse_jobs(spec: str):
    """``"van_der_pol:0.01:ekf,splitting;duffing:0.05,0.2:*"`` → job list."""
    names = set(losses(0.1))
    out = []
    for part in filter(None, (p.strip() for p in spec.split(";"))):
        system, dts, which = part.split(":")
        if system not in SYSTEMS:
            raise SystemExit(f"--jobs: unknown system {system!r} (one of {sorted(SYSTEMS)})")
        only = None if which.strip() == "*" else [w.strip() for w in which.split(",")]
        bad = [w for w in only or [] if w not in names]
        if bad:
            raise SystemExit(f"--jobs: unknown losses {bad} (one of {sorted(names)})")
        out.append((system, tuple(float(v) for v in dts.split(",")), only))
    return out


def merge(paths, out: Path):
    """All rows of the result files ``paths`` in one file, one row per
    (system, Δt, loss) (a later file wins), ordered by system, Δt and loss."""
    cells, settings = {}, None
    for p in paths:
        d = json.loads(Path(p).read_text())
        settings = settings or d["settings"]
        for r in d["rows"]:
            cells[(r["system"], r["dt"], r["loss"])] = r
    sys_order, loss_order = list(SYSTEMS), list(losses(0.1))
    rows = sorted(cells.values(), key=lambda r: (sys_order.index(r["system"]), r["dt"],
                                                 loss_order.index(r["loss"])))
    settings = dict(settings, dts=sorted({r["dt"] for r in rows}), merged_from=[
        Path(p).name for p in paths])
    out.write_text(json.dumps(dict(settings=settings, rows=rows), indent=1))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--systems", default=",".join(SYSTEMS))
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--dts", default=None, help="comma-separated sampling intervals")
    ap.add_argument("--tag", default=None, help="results/coarse_TAG.json (parallel runs)")
    ap.add_argument("--jobs", default=None,
                    help="only these cells: 'system:dt,dt:loss,loss;…' ('*' = every loss)")
    ap.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                    help="merge these result files into results/coarse.json, plot, print the "
                         "table; nothing is fitted")
    a = ap.parse_args()
    if a.merge:
        res = ROOT / "benchmarks" / "results" / "coarse.json"
        rows = merge(a.merge, res)
        fig = ROOT / "docs" / "figures" / "coarse_sampling.png"
        plot(rows, fig)
        print(table(rows))
        print(f"wrote {res} and {fig}")
        return
    if a.quick:
        systems, dts, kw = ["oscillator"], (0.1, 0.5), dict(n_traj=32, t1=10.0, steps=100)
    else:
        systems, dts, kw = a.systems.split(","), DTS, dict(n_traj=64, t1=10.0, steps=150)
    if a.steps:
        kw["steps"] = a.steps
    if a.dts:
        dts = tuple(float(v) for v in a.dts.split(","))
    stem = "coarse_quick" if a.quick else ("coarse" if a.tag is None else f"coarse_{a.tag}")
    res = ROOT / "benchmarks" / "results" / f"{stem}.json"
    res.parent.mkdir(parents=True, exist_ok=True)

    def save(rows):
        res.write_text(json.dumps(dict(settings=dict(kw, sigma=SIGMA, dts=list(dts)),
                                       rows=rows), indent=1))

    rows = run(systems, dts, **kw, save=save,
               jobs=None if a.jobs is None else parse_jobs(a.jobs))
    fig = ROOT / "docs" / "figures" / f"{stem.replace('coarse', 'coarse_sampling')}.png"
    plot(rows, fig)
    print(table(rows))
    print(f"wrote {res} and {fig}")


if __name__ == "__main__":
    main()
