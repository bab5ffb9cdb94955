"""Schemes: energy error vs work (issue 3).

The forced, damped Duffing oscillator (``sphnn.systems.duffing()``: α = −1,
β = 1, δ = 0.3, γ = 0.2, ω = 1.2), deterministic and with additive noise
σ = 0.1 on p, 256 paths from initial states drawn uniformly in [−1.5, 1.5]²,
t ∈ [0, 10], float64. Schemes: ``euler_maruyama``, ``heun``, ``midpoint``,
``gauss2``, ``discrete_gradient`` at h = 0.2 … 0.0125 (a run that blows up,
Euler–Maruyama at h = 0.2, is left out and reported).

Two energy errors per run, both on the common grid of saved times (every 0.2):

* **energy error**: mean over paths of ``max_t |H(X_t^h) − H(X_t^ref)|``, the
  reference being ``gauss3`` at h = 0.0125/8 driven by the *same* Brownian
  path (the fine increments, summed onto each coarse grid; with additive
  noise Itô and Stratonovich solutions coincide, so every scheme converges to
  the reference);
* **balance residual**: mean over paths of ``max_t |residual_t|`` of
  :func:`sphnn.energy_ledger` with every step saved: the scheme's exact
  discrete balance defect for the implicit schemes, the left-point
  (continuous-time) ledger's residual for the explicit ones.

Work is the wall time of ``sphnn.simulate`` after compilation, best of
``--rounds`` (interleaved rounds), with the process CPU time of the same runs
beside it (robust to other jobs on a shared machine). Results go to
``benchmarks/results/schemes.json``, the figure
``docs/figures/bench_schemes.png`` and the section
"## Schemes: energy error vs work" of ``docs/benchmarks.md``.

    .venv/bin/python benchmarks/bench_schemes.py            # full run (a few minutes)
    .venv/bin/python benchmarks/bench_schemes.py --quick    # smoke test
    .venv/bin/python benchmarks/bench_schemes.py --cases deterministic   # one case only
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import sphnn  # noqa: E402
from benchmark_doc import cpu_name, write_section  # noqa: E402
from sphnn.systems import duffing  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCHEMES = ("euler_maruyama", "heun", "midpoint", "gauss2", "discrete_gradient")
SECTION = "## Schemes: energy error vs work"
#: ``--cases``: name -> (σ, label in the JSON and the docs)
CASES = {"deterministic": (0.0, "deterministic"), "noisy": (0.1, "σ = 0.1")}
#: issue 14's per-step cost targets against a Heun step at equal h
TARGETS = {"midpoint": 4.0, "gauss2": 8.0}


def energies(sys, x):
    return jax.jit(jax.vmap(jax.vmap(sys.hamiltonian)))(x)


def run_case(sigma, hs, P, T, rounds, save_dt, log):
    sys = duffing(sigma=sigma)
    x0 = jax.random.uniform(jax.random.key(0), (P, 2), minval=-1.5, maxval=1.5)
    h_ref = hs[-1] / 8
    n_ref = round(T / h_ref)
    M = sys.noise_dim
    dW = jax.random.normal(jax.random.key(1), (P, n_ref, M)) * jnp.sqrt(h_ref) if M else None

    def increments(h):
        if dW is None:
            return None
        m = round(T / h)
        return dW.reshape(P, m, n_ref // m, M).sum(2)

    def simulate(scheme, h, save_every):
        return sphnn.simulate(sys, x0, T, h, scheme=scheme, increments=increments(h),
                              save_every=save_every, key=jax.random.key(2))

    ref = simulate("gauss3", h_ref, round(save_dt / h_ref))
    H_ref = energies(sys, ref.x)
    rows = []
    timings = {}
    jobs = [(s, h) for h in hs for s in SCHEMES]
    for s, h in list(jobs):  # compile, errors
        try:
            traj = simulate(s, h, round(save_dt / h))
        except sphnn.SimulationError as err:  # an explicit scheme blowing up at large h
            log(f"σ={sigma}: {s:>18} h={h:<7g} diverged ({err})")
            jobs.remove((s, h))
            continue
        err = float(jnp.mean(jnp.max(jnp.abs(energies(sys, traj.x) - H_ref), axis=1)))
        full = simulate(s, h, 1)
        L = sphnn.energy_ledger(sys, full)
        res = float(jnp.mean(jnp.max(jnp.abs(L.residual), axis=1)))
        rows.append(dict(scheme=s, h=h, energy_error=err, balance_residual=res,
                         ledger=L.method))
        timings[(s, h)] = []
    cpu = {job: [] for job in timings}
    for r in range(rounds):  # interleaved, rotated order
        order = jobs[r % len(jobs):] + jobs[: r % len(jobs)]
        for s, h in order:
            t0, c0 = time.perf_counter(), time.process_time()
            simulate(s, h, round(save_dt / h)).x.block_until_ready()
            timings[(s, h)].append(time.perf_counter() - t0)
            cpu[(s, h)].append(time.process_time() - c0)
    for row in rows:
        row["wall_s"] = min(timings[(row["scheme"], row["h"])])
        row["cpu_s"] = min(cpu[(row["scheme"], row["h"])])
        log(f"σ={sigma}: {row['scheme']:>18} h={row['h']:<7g} energy error "
            f"{row['energy_error']:.3e}  balance residual {row['balance_residual']:.3e}  "
            f"{row['wall_s'] * 1e3:.1f} ms wall, {row['cpu_s'] * 1e3:.1f} ms cpu")
    return rows


def work_to_reach(rows, scheme, target):
    """Wall time to reach ``energy_error ≤ target`` (log-log interpolation)."""
    pts = sorted((r["energy_error"], r["wall_s"]) for r in rows if r["scheme"] == scheme)
    errs = np.array([p[0] for p in pts])
    walls = np.array([p[1] for p in pts])
    if errs.min() > target:
        return None
    if errs.max() <= target:
        return float(walls.min())
    return float(np.exp(np.interp(np.log(target), np.log(errs), np.log(walls))))


def plot(results, path, paths=256):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), constrained_layout=True)
    markers = dict(zip(SCHEMES, "osD^v", strict=True))
    for col, (label, rows) in enumerate(results.items()):
        for row_i, key in enumerate(("energy_error", "balance_residual")):
            ax = axes[row_i, col]
            for s in SCHEMES:
                pts = [r for r in rows if r["scheme"] == s]
                ax.loglog([r["wall_s"] for r in pts],
                          [max(r[key], 1e-17) for r in pts], marker=markers[s], label=s)
            ax.set_xlabel(f"wall time of simulate, {paths} paths, t ∈ [0, 10] (s)")
            ax.set_ylabel("mean over paths of max_t |H(X_t) − H_ref(t)|" if key == "energy_error"
                          else "mean max_t |ledger residual|")
            kind = "energy error vs reference" if key == "energy_error" else \
                "energy-balance residual"
            ax.set_title(f"Duffing, {label}: {kind}")
            ax.grid(True, which="both", alpha=0.3)
            ax.xaxis.set_minor_formatter(NullFormatter())  # minor labels overlap
            ax.legend(fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def markdown(results, meta):
    lines = [SECTION, "",
             "Forced damped Duffing oscillator (`duffing()`: α = −1, β = 1, δ = 0.3, γ = 0.2, "
             f"ω = 1.2), {meta['paths']} paths from x₀ ~ U[−1.5, 1.5]², t ∈ [0, 10], float64, "
             f"{meta['cores']} CPU cores ({meta['cpu']}), shared with other jobs: load "
             f"average {meta['load']:.1f} at the start, {meta.get('load_end', meta['load']):.1f}"
             " at the end; `benchmarks/bench_schemes.py`. *Energy error*: mean over "
             "paths of max_t |H(X_t) − H(X_t^ref)| on a 0.2 grid, reference `gauss3` at "
             f"h = {meta['h_ref']:g} on the same Brownian path; *balance residual*: mean max_t "
             "|residual| of `energy_ledger` with every step saved (exact discrete balance "
             "for the implicit schemes, left-point ledger for the explicit ones). Work: wall "
             f"time of `simulate` after compilation, best of {meta['rounds']} interleaved "
             "rounds, and the process CPU time of the same runs (load-robust).", "",
             "![energy error vs work](figures/bench_schemes.png)", ""]
    for label, rows in results.items():
        ld = meta.get("case_load", {}).get(label)
        lines += [f"**{label}**" + (f" (load average {ld[0]:.1f} → {ld[1]:.1f})" if ld else
                                    " (timings of an earlier run: wall time only)"), "",
                  "| scheme | h | energy error | balance residual | wall (ms) | CPU (ms) "
                  "| × Heun, wall | × Heun, CPU |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|"]
        heun = {r["h"]: r for r in rows if r["scheme"] == "heun"}
        for r in rows:
            cpu = r.get("cpu_s")
            hr = heun.get(r["h"])
            ratio_w = f"{r['wall_s'] / hr['wall_s']:.1f}" if hr else "–"
            ratio_c = (f"{cpu / hr['cpu_s']:.1f}" if hr and cpu is not None
                       and hr.get("cpu_s") else "–")
            lines.append(f"| {r['scheme']} | {r['h']:g} | {r['energy_error']:.2e} | "
                         f"{r['balance_residual']:.2e} | {r['wall_s'] * 1e3:.1f} | "
                         + (f"{cpu * 1e3:.1f}" if cpu is not None else "–")
                         + f" | {ratio_w} | {ratio_c} |")
        lines.append("")
        for target in meta["targets"]:
            cells = []
            for s in SCHEMES:
                w = work_to_reach(rows, s, target)
                cells.append(f"{s} {'not reached' if w is None else f'{w * 1e3:.1f} ms'}")
            lines += [f"Wall time to reach an energy error of {target:g}: " + "; ".join(cells)
                      + ".", ""]
    lines += meta["summary"]
    lines += ["", reading(results)]
    return "\n".join(lines) + "\n"


def reading(results) -> str:
    """The verdict paragraph, every number and ranking read from ``results``."""
    det = results["deterministic"]
    h_min = min(r["h"] for r in det)
    wall = {r["scheme"]: r["wall_s"] for r in det if r["h"] == h_min}
    cpu = {r["scheme"]: r.get("cpu_s") for r in det if r["h"] == h_min}
    per_step = ", ".join(f"{wall[s] / wall['heun']:.1f}× ({s})" for s in
                         ("midpoint", "gauss2", "discrete_gradient"))
    if cpu["heun"]:
        per_step = ("CPU time " + ", ".join(f"{cpu[s] / cpu['heun']:.1f}× ({s})" for s in
                                            ("midpoint", "gauss2", "discrete_gradient"))
                    + "; wall time " + per_step)
    loose, tight = 1e-2, 1e-5
    reach = {t: {s: work_to_reach(det, s, t) for s in SCHEMES} for t in (loose, tight)}
    cheap = min((v, s) for s, v in reach[loose].items() if v is not None)[1]
    tight_ok = [s for s, v in reach[tight].items() if v is not None]
    bal = {s: max(r["balance_residual"] for r in det if r["scheme"] == s) for s in SCHEMES}
    exact = [s for s, v in bal.items() if v < 1e-12]
    noisy = results.get("σ = 0.1")
    text = ("Reading: per step (h = " f"{h_min:g}, deterministic) the implicit schemes cost "
            + per_step
            + " of a Heun step: their stage equations are solved by the default "
            "`iteration=\"auto\"`, a simplified Newton method (one n × n Jacobian per step, "
            "factored once, tolerance 1e-12). "
            f"For an energy error of {loose:g} the cheapest scheme is {cheap}; "
            + (f"{', '.join(tight_ok)} reach{'es' if len(tight_ok) == 1 else ''} {tight:g} "
               "at these steps" if tight_ok else f"no scheme reaches {tight:g} at these steps")
            + "; the balance residual is at round-off (< 1e-12) for "
            + (", ".join(exact) if exact else "no scheme")
            + " (Gauss collocation's defect falls as h^{2s+1} for the quartic H).")
    ref = cpu if cpu["heun"] else wall
    text += (" Against the per-step targets (× Heun, " + ("CPU" if cpu["heun"] else "wall")
             + "): " + ", ".join(
                 f"{s} {ref[s] / ref['heun']:.1f}× ≤ {v:g}×: "
                 + ("met" if ref[s] / ref["heun"] <= v else "not met")
                 for s, v in TARGETS.items()) + ".")
    if noisy:
        errs = {s: min(r["energy_error"] for r in noisy if r["scheme"] == s) for s in SCHEMES}
        strat = [s for s in SCHEMES if s != "euler_maruyama"]
        lo, hi = min(errs[s] for s in strat), max(errs[s] for s in strat)
        text += (f" With σ = 0.1 the smallest energy errors of the Stratonovich schemes lie "
                 f"within {lo:.2e}–{hi:.2e} (set by the noise discretisation); "
                 f"Euler–Maruyama's is {errs['euler_maruyama']:.2e}.")
    return text


def summarise(results, targets):
    out = []
    for (label, rows), target in ((lr, t) for lr in results.items() for t in targets):
        w = {s: work_to_reach(rows, s, target) for s in SCHEMES}
        reached = sorted((v, s) for s, v in w.items() if v is not None)
        if not reached:
            out.append(f"- {label}: no scheme reaches an energy error of {target:g} at these "
                       f"steps.")
            continue
        best_w, best = reached[0]
        ratios = ", ".join(f"{s} ×{v / best_w:.1f}" for v, s in reached[1:])
        missing = [s for s, v in w.items() if v is None]
        out.append(
            f"- {label}, energy error {target:g}: fastest {best} ({best_w * 1e3:.1f} ms)"
            + (f"; the others take {ratios} as long" if ratios else "")
            + (f"; not reached by {', '.join(missing)}" if missing else "") + ".")
    for label, rows in results.items():
        res = {s: max(r["balance_residual"] for r in rows if r["scheme"] == s) for s in SCHEMES}
        out.append(f"- {label}, largest balance residual over the steps: "
                   + ", ".join(f"{s} {v:.1e}" for s, v in res.items()) + ".")
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--replot", action="store_true",
                    help="rewrite the figure and the docs section from the saved JSON")
    ap.add_argument("--cases", nargs="*", choices=list(CASES), default=list(CASES),
                    help="rerun only these cases; the others are kept from the saved JSON")
    args = ap.parse_args()
    hs = [0.2, 0.1, 0.05, 0.025] if args.quick else [0.2, 0.1, 0.05, 0.025, 0.0125]
    P, T = (16, 4.0) if args.quick else (256, 10.0)
    rounds = 1 if args.quick else args.rounds
    if args.replot:
        saved = json.loads((ROOT / "benchmarks" / "results" / "schemes.json").read_text())
        plot(saved["results"], ROOT / "docs" / "figures" / "bench_schemes.png",
             saved["meta"]["paths"])
        write_section(SECTION, markdown(saved["results"], saved["meta"]))
        return
    load = os.getloadavg()[0]
    raw = ROOT / "benchmarks" / "results" / ("schemes_quick.json" if args.quick else
                                              "schemes.json")
    saved = json.loads(raw.read_text()) if raw.exists() and not args.quick else {}
    results = {label: rows for label, rows in saved.get("results", {}).items()
               if label not in [CASES[c][1] for c in args.cases]}
    case_load = dict(saved.get("meta", {}).get("case_load", {}))
    for case in args.cases:
        sigma, label = CASES[case]
        load0 = os.getloadavg()[0]
        results[label] = run_case(sigma, hs, P, T, rounds, 0.2, print)
        case_load[label] = [load0, os.getloadavg()[0]]
    results = {CASES[c][1]: results[CASES[c][1]] for c in CASES if CASES[c][1] in results}
    if not args.quick:  # keep the measurements even if the summary fails
        raw.with_suffix(".partial.json").write_text(json.dumps({"results": results}, indent=2))
    targets = (1e-2, 1e-3, 1e-5)
    meta = dict(cores=os.cpu_count(), cpu=cpu_name(),
                load=load, rounds=rounds, h_ref=hs[-1] / 8, targets=targets, paths=P, T=T,
                quick=args.quick, jax=jax.__version__, sphnn=sphnn.__version__,
                load_end=os.getloadavg()[0], cases_run=args.cases, case_load=case_load)
    meta["summary"] = summarise(results, targets)
    print("\n".join(meta["summary"]))
    if args.quick:
        return
    out = raw
    out.write_text(json.dumps({"meta": meta, "results": results}, indent=2))
    raw.with_suffix(".partial.json").unlink(missing_ok=True)
    plot(results, ROOT / "docs" / "figures" / "bench_schemes.png", P)
    write_section(SECTION, markdown(results, meta))
    print(f"wrote {out}, docs/figures/bench_schemes.png, docs/benchmarks.md")


if __name__ == "__main__":
    main()
