"""The "## Simulation throughput" section of ``docs/benchmarks.md``, written
from ``benchmarks/results/simulate.json`` (every number read from the JSON).

    .venv/bin/python benchmarks/simulate_report.py            # rewrite the section
    .venv/bin/python benchmarks/simulate_report.py --print    # only print it
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from benchmark_doc import write_section

HERE = Path(__file__).resolve().parent
SECTION = "## Simulation throughput"
TORCH_ROWS = ("torchsde", "torchsde_plainbm", "torchsde_manualgrad", "torch_loop")

NOTES = [
    "Notes.",
    "",
    "- *Rows.* The hand-written scan draws exactly sphnn's increments "
    "(`normal(fold_in(key, k))`), so it measures the cost of `simulate`'s driver (the "
    "nested save-interval scan, the per-path NaN check, the increment sums, the Python "
    "around it) and nothing else. sphnn draws the same numbers, but for a small system "
    "those of several steps in one call (a draw is ~120 XLA kernels whatever its size); "
    "the scan, as written, draws one step at a time: that is sphnn's lead on the small "
    "rings (a scan drawing in blocks would gain the same). Diffrax runs forward-only "
    "(`ForwardMode`; its default `RecursiveCheckpointAdjoint` refuses "
    "`UnsafeBrownianPath`). `UnsafeBrownianPath` draws "
    "a fresh increment per step like sphnn; `VirtualBrownianTree` is the Brownian motion "
    "Diffrax recommends (queries at any time, the same path at every step size), at "
    "~log₂(T/tol) tree levels per step. torchsde's idiomatic configuration is the "
    "`torchsde` row (autograd ∇H, its `BrownianInterval`); the other PyTorch rows remove "
    "one cost at a time.",
    "- *Wall vs CPU time.* When other jobs share the cores, wall times vary between rounds; "
    "the per-round ratio (both runs of a pair in the same round) and the process CPU time "
    "(summed over threads: work, not latency) are then the load-robust measures, and the "
    "verdicts use them. Each part records the machine and load it ran under; `--skip-mlp` / "
    "`--skip-ring` rerun one part and keep the other from the JSON.",
    "- *Diffrax.* `UnsafeBrownianPath` works only with `ForwardMode`/`DirectAdjoint` (no "
    "`RecursiveCheckpointAdjoint`), and Diffrax does not return the increments it drew "
    "(needed for `traj.dW` and the energy ledger) nor a per-path NaN/convergence report.",
    "- *PyTorch threads.* With its default `OMP_WAIT_POLICY`, PyTorch's OpenMP workers spin at "
    "every barrier, which on a shared machine slows them by a large factor; the benchmark "
    "runs torch with `OMP_WAIT_POLICY=PASSIVE`, its best setting here.",
    "- *`keep_increments=True`.* `simulate` sums the increments (and implicit schemes' balance "
    "terms) of a save interval in the scan carry, O(P·M) memory, instead of stacking "
    "`(save_every, P, M)` floats.",
    "- *Networks.* `agents_ring` is a `sphnn.structured.SeparablePHS` (the state split into "
    "(Q, p), the analytic gradients, the ring differences as shifted slices of the state, one "
    "join per step); the ring built by `interconnect` is a "
    "`sphnn.structured_network.NetworkPHS` (the parts' stacked states, the coupling K + D "
    "split into cyclic bands between the groups, each band a shifted slice of a part's state "
    "with scalar weights, the outputs recomputed on the shifted state). XLA:CPU vectorises a "
    "fused step whose shifts read the state directly; a shift of a computed value (e.g. "
    "Dᵀ(D p)) it runs as a scalar loop that also drags the step's noise generation, which "
    "is what cost the flat-state formulation its factor of about two.",
]


def fmt_rate(x):
    return f"{x / 1e6:.2f} M"


LABELS = {
    "sphnn": "`sphnn.simulate` (save_every=1000, keep_increments=False)",
    "sphnn_keep_increments": "`sphnn.simulate` (save_every=1000, keep_increments=True)",
    "sphnn_save_all": "`sphnn.simulate` defaults (every state and ΔW kept)",
    "scan": "hand-written `lax.scan`",
    "scan_save_all": "hand-written `lax.scan`, every state kept",
    "diffrax_vmap_unsafe": "Diffrax, vmap over paths, UnsafeBrownianPath",
    "diffrax_vmap_vbt": "Diffrax, vmap over paths, VirtualBrownianTree",
    "diffrax_batched_unsafe": "Diffrax, one (2P,) solve, UnsafeBrownianPath",
    "diffrax_batched_vbt": "Diffrax, one (2P,) solve, VirtualBrownianTree",
    "torchsde": "torchsde euler, autograd ∇H, BrownianInterval",
    "torchsde_plainbm": "torchsde euler, autograd ∇H, plain randn BM",
    "torchsde_manualgrad": "torchsde euler, hand-written ∇H, plain randn BM",
    "torch_loop": "PyTorch hand-written loop (no torchsde), hand-written ∇H",
}


def _mlp_markdown(mlp: dict) -> list[str]:
    c, rows, t = mlp["config"], mlp["rows"], mlp["torch"]
    rw, rp, rc = mlp["ratios"], mlp["ratios_paired"], mlp["ratios_cpu"]
    lines = ["### Euler–Maruyama, 2-D system with H = MLP (2-64-64-1, tanh)", "",
             f"{c['paths']} paths × {c['steps']} steps, dt = {c['dt']}, J canonical, "
             f"R = diag{tuple(c['R'])}, σ = {c['sigma']} I₂ (additive, diagonal noise), "
             f"x₀ = {tuple(c['x0'])}; only the final state is kept unless noted. "
             f"{c['rounds']} interleaved rounds (VirtualBrownianTree rows: "
             f"{c.get('slow_rounds', c['rounds'])}"
             + (f"; PyTorch rows: {t.get('rounds')}, one subprocess per round" if
                t.get("status") == "ok" else "") + ").", "",
             "| implementation | best wall (s) | path-steps/s | vs scan: best wall "
             "| per-round median | best CPU | compile (s) |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for k, r in rows.items():
        key = f"{k}/scan"
        vs = "1" if k == "scan" else f"{rw[key]:.2f}×"
        vp = "1" if k == "scan" else f"{rp[key]:.2f}×"
        vc = "1" if k == "scan" else f"{rc[key]:.2f}×"
        comp = "–" if k in TORCH_ROWS else f"{r['compile_s']:.2f}"
        lines.append(f"| {LABELS.get(k, k)} | {r['best_s']:.3f} | "
                     f"{fmt_rate(r['path_steps_per_s'])} | {vs} | {vp} | {vc} | {comp} |")
    if t.get("status") != "ok":
        lines.append(f"| torchsde | {t['status']} | | | | | |")
    lines += ["", "Ratios of path-steps per second: best wall time · median over rounds of "
              "the ratio within a round · best CPU time:", ""]
    for k in ("sphnn/scan", "sphnn_keep_increments/scan", "sphnn_save_all/scan_save_all",
              "sphnn/torchsde", "sphnn/torchsde_plainbm", "sphnn/torchsde_manualgrad",
              "sphnn/torch_loop", "diffrax_batched_unsafe/scan", "diffrax_vmap_unsafe/scan",
              "diffrax_batched_vbt/scan", "diffrax_vmap_vbt/scan"):
        if k in rw:
            lines.append(f"- {k}: {rw[k]:.2f}× · {rp[k]:.2f}× · {rc[k]:.2f}×")
    lines += [""]

    def est(k):
        return min(rp[k], rc[k]), max(rp[k], rc[k])

    def span(lo, hi, fmt):
        a, b = format(lo, fmt), format(hi, fmt)
        return f"{a}×" if a == b else f"{a}–{b}×"

    verdict = []
    if "sphnn/scan" in rp:
        lo, hi = est("sphnn/scan")
        verdict.append(f"sphnn/scan = {span(lo, hi, '.2f')} (per-round median and CPU time; "
                       f"target ≥ 0.9×: {'met' if lo >= 0.9 else 'not met'})")
    if "sphnn/torchsde" in rp:
        lo, hi = est("sphnn/torchsde")
        fast = max((k for k in rows if k in TORCH_ROWS),
                   key=lambda k: rows[k]["path_steps_per_s"])
        flo, fhi = est(f"sphnn/{fast}")
        verdict.append(f"sphnn/torchsde = {span(lo, hi, '.1f')} (target ≥ 2×: "
                       f"{'met' if lo >= 2 else 'not met'}); against the fastest PyTorch row "
                       f"({LABELS.get(fast, fast)}) {span(flo, fhi, '.1f')}")
    dfx = [k for k in rows if k.startswith("diffrax")]
    if dfx:
        best = max(dfx, key=lambda k: min(est(f"{k}/scan")))
        lo, hi = est(f"{best}/scan")
        over_lo, over_hi = 100 * (1 / hi - 1), 100 * (1 / lo - 1)
        verdict.append(
            f"the fastest Diffrax configuration ({LABELS[best]}) reaches {span(lo, hi, '.2f')} "
            f"of the scan, i.e. {round(over_lo) + 0:+d} to {round(over_hi) + 0:+d} % time per "
            "step"
            + (" (more than the 10 % docs/conventions.md allows)" if over_lo > 10 else
               " (within the 10 % our design allows)" if over_hi <= 10 else
               " (around the 10 % docs/conventions.md allows)"))
    if verdict:
        lines += ["Verdict: " + "; ".join(verdict) + ".", ""]
    checks = []
    if "max_abs_diff_vs_scan" in rows.get("sphnn", {}):
        checks.append("sphnn and the scan draw the same increments and their final states "
                      f"agree to {rows['sphnn']['max_abs_diff_vs_scan']:.1e}")
    if t.get("status") == "ok":
        checks.append("the PyTorch network's drift matches JAX's to "
                      f"{t['drift_max_abs_diff_vs_jax']:.1e} (same weights)")
        if "torchsde" in rows:
            checks.append(f"torchsde takes {rows['torchsde']['num_steps']} steps (float32 time "
                          "accumulation adds a ~1e-5-long last step; its rate counts them all)")
    means = {k: r["final_mean"] for k, r in rows.items() if "final_mean" in r}
    if means:
        spread = np.ptp(np.asarray(list(means.values())), axis=0)
        mc = max(rows["scan"]["final_std"]) / np.sqrt(c["paths"])
        checks.append(f"the final-state means of all rows agree to {spread.max():.3f} "
                      f"(Monte Carlo standard error {mc:.3f})")
    if checks:
        lines += ["Checks: " + "; ".join(checks) + ".", ""]
    return lines


def _ring_markdown(ring: dict) -> list[str]:
    c, rows, growth = ring["config"], ring["rows"], ring["growth"]
    P = c["paths"]
    lines = ["### agents_ring(N), Euler–Maruyama", "",
             f"{P} paths × {c['steps']} steps, dt = {c['dt']}, save_every={c['save_every']}, "
             f"keep_increments=False, {c['params']}; best of {c['rounds']} interleaved rounds. "
             "References: *hand-written scan*, the same SDE written directly on (P, N) arrays "
             "with `jnp.roll`; *scan of the PHS step*, a plain `lax.scan` over "
             "`vmap(x + sys.drift(x)·h + sys.noise_increment(x, ΔW))` of the same "
             f"`agents_ring` object ({c['ref_steps']} steps: the cost per path-step does not "
             "depend on the number of steps).", "",
             "| N | paths | implementation | best wall (s) | µs / path-step | "
             "ns / (path-step · agent) | same, CPU time | compile (s) |",
             "|---:|---:|---|---:|---:|---:|---:|---:|"]
    names = {"sphnn": "`sphnn.simulate`, `agents_ring`",
             "interconnect": "`sphnn.simulate`, ring built by `interconnect`",
             "scan": "hand-written scan",
             "scan_phs": "scan of the PHS step"}
    order = {"sphnn": 0, "interconnect": 1, "scan_phs": 2, "scan": 3}
    for r in sorted(rows, key=lambda r: (r["N"], -r["paths"], order[r["impl"]])):
        lines.append(f"| {r['N']} | {r['paths']} | {names[r['impl']]} | {r['best_s']:.2f} | "
                     f"{r['us_per_path_step']:.2f} | {r['ns_per_path_step_per_agent']:.1f} | "
                     f"{r['ns_per_path_step_per_agent_cpu']:.1f} | {r['compile_s']:.2f} |")
    lines += ["", "Growth of the time per path-step, wall (CPU), and throughput ratios:", ""]
    lines += [f"- {k}: {v[0]:.2f} ({v[1]:.2f})" + (f", per-round median {v[2]:.2f}"
                                                    if len(v) > 2 else "")
              for k, v in growth.items()]
    target = []
    for impl in ("sphnn", "interconnect"):
        got = {k: v for k, v in growth.items() if k.startswith(f"{impl}/scan throughput")}
        if got:
            lo = min(min(v[1], v[2]) if len(v) > 2 else v[1] for v in got.values())
            hi = max(max(v[1], v[2]) if len(v) > 2 else v[1] for v in got.values())
            target.append(f"{names[impl]} {lo:.2f}–{hi:.2f}× the hand-written scan's "
                          f"throughput over N = {', '.join(k.split('=')[-1] for k in got)} "
                          f"(CPU time and per-round median; target ≥ 0.9×: "
                          f"{'met' if lo >= 0.9 else 'not met'})")
    if target:
        lines += ["", "Verdict: " + "; ".join(target) + "."]
    sph = sorted((r for r in rows if r["impl"] == "sphnn" and r["paths"] == P),
                 key=lambda r: r["N"])
    if len(sph) > 1:
        pairs = list(zip(sph[:-1], sph[1:], strict=True))
        worst = max(b["us_per_path_step"] / a["us_per_path_step"] / (b["N"] / a["N"])
                    for a, b in pairs)
        worst_cpu = max(b["us_per_path_step_cpu"] / a["us_per_path_step_cpu"] / (b["N"] / a["N"])
                        for a, b in pairs)
        m = ring.get("machine", {})
        loads = [*m.get("loadavg_start", [])[:1], *m.get("loadavg_end", [])[:1]]
        quiet = bool(loads) and max(loads) < m.get("cores", 1)
        judged, by = (worst, "wall time") if quiet else (worst_cpu, "CPU time")
        lines += ["", f"Verdict: sphnn's time per path-step grows at most {worst:.2f}× "
                  f"({worst_cpu:.2f}× in CPU time) as fast as N; target at most linear (≤ 1, "
                  f"5 % tolerance), judged in {by}: {'met' if judged <= 1.05 else 'not met'}."
                  + (f" The ring rounds ran on a quiet machine (load average "
                     f"{min(loads):.1f}–{max(loads):.1f} on {m['cores']} cores), so wall time is "
                     "the time per path-step; CPU time adds the spinning of XLA's second worker "
                     "thread, whose share changes with the array sizes." if quiet else
                     " Other jobs shared the cores during these rounds, so CPU time (work) "
                     "is the load-robust measure.")]
        scan = sorted((r for r in rows if r["impl"] == "scan" and r["paths"] == P),
                      key=lambda r: r["N"])
        if len(scan) == len(sph):
            rel = max((b["us_per_path_step_cpu"] / a["us_per_path_step_cpu"])
                      / (d["us_per_path_step_cpu"] / c_["us_per_path_step_cpu"])
                      for (a, b), (c_, d) in zip(pairs, zip(scan[:-1], scan[1:], strict=True),
                                                 strict=True))
            lines[-1] += (f" Against the hand-written scan's own growth (same machine, same "
                          f"rounds) sphnn's CPU time per path-step grows at most {rel:.2f}× as "
                          + ("fast: linear like the scan" if rel <= 1.05 else
                             "fast: faster than the scan")
                          + " (a rise above ×10 per ×10 in N that both share is the working set "
                          "leaving the cache).")
    small = [r for r in rows if r["paths"] != P and r["impl"] == "sphnn"]
    if small and len(sph) > 1:
        sm = small[0]
        same = next((r for r in sph if r["N"] == sm["N"]), None)
        prev = [r for r in sph if r["N"] < sm["N"]]
        if same and prev:
            x, y, z = (sm["ns_per_path_step_per_agent_cpu"],
                       same["ns_per_path_step_per_agent_cpu"],
                       prev[-1]["ns_per_path_step_per_agent_cpu"])
            mb = lambda q: f"{q * 2 * sm['N'] * 4 / 1e6:.2g} MB"
            text = (f"With {sm['paths']} paths at N = {sm['N']} (state arrays of "
                    f"{mb(sm['paths'])} instead of {mb(P)}) sphnn costs {x:.1f} ns per "
                    f"path-step and agent (CPU time), against {y:.1f} with {P} paths at the "
                    f"same N and {z:.1f} at N = {prev[-1]['N']}")
            if x <= 1.1 * z < y:
                text += (f": the rise at N = {sm['N']} with {P} paths is the working set "
                         "leaving the cache, not extra work per agent")
            lines += ["", text + "."]
    return lines


def markdown(res: dict) -> str:
    m = res["machine"]
    t = res.get("mlp", {}).get("torch", {})
    lines = [SECTION, "",
             "Written by `benchmarks/bench_simulate.py` (raw numbers: "
             "`benchmarks/results/simulate.json`; setup: `benchmarks/README.md`).", "",
             f"Machine: {m['cpu']}, {m['cores']} cores, shared with other jobs (load average "
             f"{m['loadavg_start'][0]:.1f} at the start, {m['loadavg_end'][0]:.1f} at the end), "
             "so wall times are noisy: every implementation runs in the same interleaved "
             "rounds and the best round counts; process CPU time is shown as a second, "
             f"load-robust measure. JAX {m['jax']} ({m['jax_backend']}, all cores), Diffrax "
             f"{m['diffrax']}"
             + (f", PyTorch {t.get('torch_version')} and torchsde {t.get('torchsde_version')} "
                f"({t.get('threads')} threads, OMP_WAIT_POLICY={t.get('omp_wait_policy')})"
                if t.get("status") == "ok" else "")
             + ". float32 everywhere. Compile time = tracing + lowering + XLA compilation of the "
             "first call (JAX's `/jax/core/compile/*` monitoring events; PyTorch is eager).",
             ""]
    if "mlp" in res:
        lines += _mlp_markdown(res["mlp"])
    if "ring" in res:
        lines += _ring_markdown(res["ring"])
    lines += ["", *NOTES]
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description="write the simulation-throughput section")
    p.add_argument("results", nargs="?", type=Path, default=HERE / "results" / "simulate.json")
    p.add_argument("--print", action="store_true", help="print only, leave the docs alone")
    args = p.parse_args(argv)
    md = markdown(json.loads(args.results.read_text()))
    print(md)
    if not args.print:
        write_section(SECTION, md)
    return md


if __name__ == "__main__":
    main()
