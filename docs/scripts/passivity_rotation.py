"""The paper's MSP claim, done right, on ``stochastic_rotation``.

``dX = J X dt + c J X ∘dW`` (Stratonovich) or ``+ c J X dW`` (Itô), H = |X|²/2,
c = 0.8: the noise ``Σ(x) = cJx`` is coisotropic (∇HᵀΣ = 0) and R = 0 in both
readings. Simulates both readings with the implicit midpoint rule (and
Euler–Maruyama for comparison), runs every :func:`sphnn.check_passivity` kind,
draws ``docs/figures/passivity_rotation.png`` and writes the numbers into
``docs/passivity.md`` (between the ``numbers`` markers) and
``docs/figures/passivity_rotation.json``.

    .venv/bin/python docs/scripts/passivity_rotation.py
"""

from __future__ import annotations

import json
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402
import numpy as np  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import sphnn  # noqa: E402
from sphnn.systems import stochastic_rotation  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
C, T, DT, P = 0.8, 5.0, 0.01, 1000
X0 = jnp.array([1.0, 0.0])
KINDS = ("strong", "weak", "msp", "discrete")
START, END = "<!-- numbers:start -->", "<!-- numbers:end -->"


def main():
    runs = {}
    for convention in ("stratonovich", "ito"):
        sys = stochastic_rotation(c=C, convention=convention)
        for scheme in ("midpoint", "euler_maruyama"):
            traj = sphnn.simulate(sys, X0, T, DT, key=jax.random.key(0), n_paths=P,
                                  scheme=scheme)
            ledger = sphnn.energy_ledger(sys, traj)
            reports = {k: sphnn.check_passivity(sys, traj, k, confidence=0.99, ledger=ledger)
                       for k in KINDS}
            H = np.asarray(jax.vmap(jax.vmap(sys.hamiltonian))(traj.x))
            runs[(convention, scheme)] = dict(sys=sys, traj=traj, ledger=ledger,
                                              reports=reports, H=H)
            print(f"{convention:>12} {scheme:>15}: " + ", ".join(
                f"{k} {r.holds}" for k, r in reports.items()))
    numbers = collect(runs)
    figure(runs, ROOT / "docs" / "figures" / "passivity_rotation.png")
    (ROOT / "docs" / "figures" / "passivity_rotation.json").write_text(
        json.dumps(numbers, indent=2, ensure_ascii=False))
    write_numbers(ROOT / "docs" / "passivity.md", numbers)
    print("wrote docs/figures/passivity_rotation.{png,json} and docs/passivity.md")


def collect(runs):
    H0 = 0.5 * float(X0 @ X0)
    out = {"setup": dict(c=C, T=T, dt=DT, paths=P, x0=[1.0, 0.0], H0=H0,
                         exact_EH_T_ito=H0 * float(np.exp(C**2 * T)))}
    for (conv, scheme), r in runs.items():
        H = r["H"]
        rep = r["reports"]
        key = f"{conv}/{scheme}"
        out[key] = dict(
            EH_T=float(H[:, -1].mean()), EH_T_se=float(H[:, -1].std(ddof=1) / np.sqrt(P)),
            max_abs_dH_pathwise=float(np.abs(H - H[:, :1]).max()),
            ledger_T=r["ledger"].summary(-1), ledger_method=r["ledger"].method,
            verdicts={k: rep[k].holds for k in KINDS},
            strong_fraction_violating=rep["strong"].details["fraction_violating"],
            weak_margin=rep["weak"].margin, weak_ci=list(rep["weak"].ci),
            msp=dict((k, rep["msp"].details[k]) for k in (
                "r_min_eigenvalue", "coisotropy_residual_max", "ito_trace_term_max",
                "ito_correction_term_max", "energy_injection_max", "drift_of_V_max")),
            msp_conditions=rep["msp"].conditions,
            msp_verdict=rep["msp"].verdict, weak_verdict=rep["weak"].verdict,
            strong_verdict=rep["strong"].verdict,
        )
    return out


def figure(runs, path):
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    t = np.asarray(runs[("ito", "midpoint")]["traj"].t)
    H0 = 0.5 * float(X0 @ X0)
    ax = axes[0]
    styles = {("ito", "midpoint"): ("C3", "-"), ("ito", "euler_maruyama"): ("C1", "--"),
              ("stratonovich", "midpoint"): ("C0", "-"),
              ("stratonovich", "euler_maruyama"): ("C2", "--")}
    for (conv, scheme), r in runs.items():
        s = r["reports"]["weak"].series
        color, ls = styles[(conv, scheme)]
        label = f"{'Itô' if conv == 'ito' else 'Stratonovich'} reading, {scheme}"
        ax.plot(s["t"], s["mean"], color=color, ls=ls, label=label)
        ax.fill_between(s["t"], s["lo"], s["hi"], color=color, alpha=0.2)
    ax.plot(t, H0 * (np.exp(C**2 * t) - 1), "k:", label=r"Itô exact: $H_0(e^{c^2 t} - 1)$")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_xlabel("t")
    ax.set_ylabel("E[H(X_t)] − H(X_0) − E[supply]  (99 % band)")
    ax.set_title("weak passivity: expected energy excess (≤ 0: passive)")
    ax.legend(fontsize=7.5, loc="upper left")
    ax.grid(alpha=0.3)

    ax = axes[1]
    for conv, scheme, color in (("stratonovich", "midpoint", "C0"),
                                ("stratonovich", "euler_maruyama", "C2")):
        H = runs[(conv, scheme)]["H"]
        dH = np.maximum(np.abs(H[:8, 1:] - H[:8, :1]), 1e-18)
        for i, row in enumerate(dH):
            ax.plot(t[1:], row, color=color, lw=0.8,
                    label=f"Stratonovich reading, {scheme}" if i == 0 else None)
    ax.set_yscale("log")
    ax.set_ylim(1e-18, 10)
    ax.set_xlabel("t")
    ax.set_ylabel("|H(X_t) − H(X_0)| on 8 paths")
    ax.set_title("strong passivity: pathwise energy (Stratonovich reading)")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)

    ax = axes[2]
    for conv, color in (("ito", "C3"), ("stratonovich", "C0")):
        r = runs[(conv, "midpoint")]
        sys, x = r["sys"], np.asarray(r["traj"].x).reshape(-1, 2)[::50]
        xs = jnp.asarray(x)
        H = np.asarray(jax.vmap(sys.hamiltonian)(xs))
        trace_and_corr = np.asarray(jax.vmap(
            lambda z, s=sys: sphnn.calculus.energy_injection(s, 0.0, z))(xs))
        L = np.asarray(jax.vmap(lambda z, s=sys: sphnn.generator(s)(0.0, z))(xs))
        name = "Itô" if conv == "ito" else "Stratonovich"
        big = 4 if conv == "ito" else 60
        ax.scatter(H, trace_and_corr, s=big, color=color,
                   label=f"{name}: ∇Hᵀc + ½tr(ΣΣᵀ∇²H)")
        ax.scatter(H, L, s=big * 3, marker="x", color="k" if conv != "ito" else color,
                   alpha=0.5, label=f"{name}: LH − yᵀu")
    ax.annotate("Stratonovich: every visited state has H = H₀;\n"
                "trace term c²H cancelled by ∇Hᵀc = −c²H", xy=(0.5, 0.0), xytext=(4.5, 0.6),
                arrowprops=dict(arrowstyle="->"), fontsize=8)
    hh = np.linspace(0, ax.get_xlim()[1], 50)
    ax.plot(hh, C**2 * hh, "k:", label="c² H = c²|x|²/2 (trace term)")
    ax.set_xlabel("H(x) at visited states")
    ax.set_ylabel("energy injection rate")
    ax.set_title("MSP: both coisotropic, only Itô injects")
    ax.legend(fontsize=7.5)
    ax.grid(alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_numbers(md, numbers):
    s = numbers["setup"]
    word = {True: "holds", False: "**violated**", None: "inconclusive"}
    lines = [START, "",
             f"c = {s['c']}, x₀ = (1, 0), H₀ = {s['H0']}, t ∈ [0, {s['T']:g}], dt = {s['dt']}, "
             f"{s['paths']} paths, 99 % bands (`docs/scripts/passivity_rotation.py`).", "",
             "| reading | scheme | E H(X_T) (± s.e.) | max pathwise \\|ΔH\\| | strong | weak | "
             "msp | discrete |",
             "|---|---|---:|---:|---|---|---|---|"]
    for key in ("stratonovich/midpoint", "stratonovich/euler_maruyama", "ito/midpoint",
                "ito/euler_maruyama"):
        r = numbers[key]
        conv, scheme = key.split("/")
        v = r["verdicts"]
        lines.append(
            f"| {'Itô' if conv == 'ito' else 'Stratonovich'} | {scheme} | {r['EH_T']:.5f} "
            f"(± {r['EH_T_se']:.1e}) | {r['max_abs_dH_pathwise']:.1e} | {word[v['strong']]} | "
            f"{word[v['weak']]} | {word[v['msp']]} | {word[v['discrete']]} |")
    lines += ["", f"Exact E H(X_T) of the Itô reading: H₀ e^{{c²T}} = "
              f"{s['exact_EH_T_ito']:.5f}; of the Stratonovich reading: H₀ = {s['H0']}.", "",
              "MSP diagnostics over the visited states (midpoint runs):", "",
              "| reading | min eig R | max \\|∇HᵀΣ\\| | max ½tr(ΣΣᵀ∇²H) | max ∇Hᵀc | "
              "max injection | max drift LH − yᵀu |",
              "|---|---:|---:|---:|---:|---:|---:|"]
    for conv in ("stratonovich", "ito"):
        m = numbers[f"{conv}/midpoint"]["msp"]
        lines.append(
            f"| {'Itô' if conv == 'ito' else 'Stratonovich'} | {m['r_min_eigenvalue']:.2g} | "
            f"{m['coisotropy_residual_max']:.1e} | {m['ito_trace_term_max']:.4f} | "
            f"{m['ito_correction_term_max']:.4f} | {m['energy_injection_max']:.2e} | "
            f"{m['drift_of_V_max']:.2e} |")
    lines += ["", "Verdicts, as `check_passivity` words them (midpoint runs):", ""]
    for conv in ("stratonovich", "ito"):
        r = numbers[f"{conv}/midpoint"]
        name = "Itô" if conv == "ito" else "Stratonovich"
        lines += [f"- *{name}, msp*: {r['msp_verdict']}",
                  f"- *{name}, weak*: {r['weak_verdict']}", ""]
    lines += [END]
    text = md.read_text()
    a, b = text.index(START), text.index(END) + len(END)
    md.write_text(text[:a] + "\n".join(lines) + text[b:])


if __name__ == "__main__":
    main()
