"""Simulation throughput (issue 2): ``sphnn.simulate`` against a
hand-written ``lax.scan`` loop, Diffrax and torchsde.

Part 1, a 2-D system with a neural Hamiltonian::

    dx = (J − R) ∇H(x) dt + σ dW,   H = MLP(x) (2 → 64 → 64 → 1, tanh),
    J = [[0, 1], [−1, 0]],  R = diag(0, 0.1),  σ = 0.1 I₂ (additive, diagonal),

Euler–Maruyama, 4096 paths × 1000 steps, dt = 0.01, float32 everywhere, only
the final state kept. Rows:

* ``sphnn``: ``sphnn.simulate(..., save_every=1000, keep_increments=False)``
  (the pure loop), plus ``keep_increments=True`` and the defaults
  (``save_every=1``: every state and increment kept);
* ``scan``: a hand-written ``jax.jit`` + ``lax.scan`` loop drawing the same
  increments as sphnn (``normal(fold_in(key, k))``), so its final states equal
  sphnn's to rounding (checked); ``scan_save_all`` also stacks every state;
* ``diffrax_*``: ``diffrax.diffeqsolve`` with ``Euler()``, ``ConstantStepSize``,
  ``SaveAt(t1=True)``, ``ForwardMode`` (forward-only), noise as
  ``ControlTerm`` with a ``lineax.DiagonalLinearOperator``; ``vmap`` over paths
  (``diffrax_vmap_*``, one Brownian path per path) or one solve of the stacked
  ``(2P,)`` state (``diffrax_batched_*``); Brownian motion
  ``UnsafeBrownianPath`` or ``VirtualBrownianTree(tol=dt/10)``;
* ``torchsde*`` / ``torch_loop``: ``benchmarks/peers/torchsde_simulate.py``,
  run by ``benchmarks/.peers-venv/bin/python`` in a subprocess with the same
  weights (exported to ``.npz``), ``torch.set_num_threads`` = JAX's cores.

Part 2, ``agents_ring(N)`` for N = 10², 10³, 10⁴ (256 paths × 1000 steps,
``save_every=1000``, ``keep_increments=False``), with a hand-written
vectorised ``lax.scan`` of the same SDE as reference.

Every implementation runs once untimed (its tracing + XLA compile time, from
JAX's monitoring events, is reported as compile time), then ``--rounds`` times, interleaved
(round-robin, rotated order) so that all see the same machine load; the best
round is reported. Results go to ``benchmarks/results/simulate.json`` and the
section "## Simulation throughput" of ``docs/benchmarks.md``.

    .venv/bin/python benchmarks/bench_simulate.py            # full run
    .venv/bin/python benchmarks/bench_simulate.py --quick    # smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import sphnn
from benchmark_doc import write_section
from simulate_report import SECTION, TORCH_ROWS, markdown
from simulate_runners import (
    R_DIAG,
    SIGMA,
    X0,
    Timer,
    diffrax_runner,
    export_weights,
    machine_info,
    make_mlp,
    mlp_system,
    ring_interconnect,
    ring_phs_scan_runner,
    ring_scan_runner,
    run_torch,
    scan_runner,
    sphnn_runner,
)
from sphnn.systems import agents_ring, agents_ring_initial

HERE = Path(__file__).resolve().parent
SLOW_ROWS = ("diffrax_vmap_vbt", "diffrax_batched_vbt")


def bench_mlp(args, info) -> dict:
    P, n, dt = args.paths, args.steps, args.dt
    work = float(P * n)
    mlp = make_mlp(args.seed)
    sys_ = mlp_system(mlp)
    J, R = sphnn.canonical_J(1), jnp.diag(jnp.asarray(R_DIAG))
    JRt = (J - R).T
    x0 = jnp.asarray(X0)
    x0s = jnp.broadcast_to(x0, (P, 2))
    key = jax.random.key(args.seed + 1)
    probe = np.random.default_rng(2).standard_normal((5, 2)).astype(np.float32)

    impls = {
        "sphnn": sphnn_runner(sys_, x0, P, n, dt, key, n, False),
        "sphnn_keep_increments": sphnn_runner(sys_, x0, P, n, dt, key, n, True),
        "sphnn_save_all": sphnn_runner(sys_, x0, P, n, dt, key, 1, True),
        "scan": scan_runner(mlp, JRt, x0s, n, dt, key, False),
        "scan_save_all": scan_runner(mlp, JRt, x0s, n, dt, key, True),
        "diffrax_vmap_unsafe": diffrax_runner(mlp, JRt, x0s, n, dt, key, False, "unsafe"),
        "diffrax_vmap_vbt": diffrax_runner(mlp, JRt, x0s, n, dt, key, False, "vbt"),
        "diffrax_batched_unsafe": diffrax_runner(mlp, JRt, x0s, n, dt, key, True, "unsafe"),
        "diffrax_batched_vbt": diffrax_runner(mlp, JRt, x0s, n, dt, key, True, "vbt"),
    }
    if args.only:
        impls = {k: v for k, v in impls.items() if k in args.only or k == "scan"}
    timers = {k: Timer(v) for k, v in impls.items()}
    for name, tm in timers.items():
        tm.warmup()
        print(f"  warm-up {name}: {tm.first:.2f} s", file=sys.stderr, flush=True)

    torch_rounds, weights = [], None
    use_torch = not args.no_torch
    tmp = tempfile.TemporaryDirectory()
    if use_torch:
        weights = Path(tmp.name) / "mlp_weights.npz"
        export_weights(mlp, weights, J - R, probe)
    names = list(timers)
    for r in range(args.rounds):
        order = names[r % len(names):] + names[: r % len(names)]
        for name in order:
            if r < args.slow_rounds or name not in SLOW_ROWS:
                timers[name]()
        if use_torch:
            res = run_torch(weights, P, n, dt, args.threads, args.torch_timeout,
                            args.omp_wait_policy)
            torch_rounds.append(res)
            if res["status"] != "ok":
                use_torch = False
        best = {k: min(t.walls) for k, t in timers.items() if t.walls}
        print(f"  round {r + 1}/{args.rounds}: "
              + ", ".join(f"{k} {v:.2f}s" for k, v in best.items()), file=sys.stderr, flush=True)
    tmp.cleanup()

    rows = {k: t.summary(work) for k, t in timers.items()}
    # correctness: final states (sphnn and scan use the same increments)
    finals = {}
    for k, t in timers.items():
        xT = t.result[0]
        xT = xT.reshape(P, 2) if xT.ndim != 2 else xT
        finals[k] = np.asarray(xT)
        rows[k]["final_mean"] = finals[k].mean(0).tolist()
        rows[k]["final_std"] = finals[k].std(0).tolist()
        if k.startswith("diffrax"):
            rows[k]["num_steps"] = int(np.max(np.asarray(t.result[1])))
    if "sphnn" in finals:
        rows["sphnn"]["max_abs_diff_vs_scan"] = float(np.max(np.abs(finals["sphnn"]
                                                                    - finals["scan"])))

    torch_info = {"status": "not run (--no-torch)"} if args.no_torch else (
        torch_rounds[-1] if torch_rounds else {"status": "not run"})
    if torch_rounds and torch_rounds[0]["status"] == "ok":
        ok = [r for r in torch_rounds if r["status"] == "ok"]
        drift_jax = np.asarray(jax.vmap(lambda x: sys_.drift(0.0, x))(jnp.asarray(probe)))
        torch_info = {
            "status": "ok", "torch_version": ok[0]["torch_version"],
            "torchsde_version": ok[0]["torchsde_version"], "threads": ok[0]["threads"],
            "omp_wait_policy": ok[0].get("omp_wait_policy"), "rounds": len(ok),
            "drift_max_abs_diff_vs_jax": float(np.max(np.abs(np.asarray(ok[0]["drift_probe"])
                                                             - drift_jax))),
        }
        for name in ok[0]["variants"]:
            walls = [w for r in ok for w in r["variants"][name]["times"]]
            cpus = [c for r in ok for c in r["variants"][name]["cpu"]]
            v = ok[-1]["variants"][name]
            best = min(walls)
            rows[name] = {
                "best_s": best, "median_s": float(np.median(walls)), "times_s": walls,
                "cpu_s": cpus, "best_cpu_s": min(cpus),
                "first_call_s": None, "compile_s": 0.0,
                "warmup_s_20_steps": ok[0]["variants"][name]["warmup_s"],
                "path_steps_per_s": P * v["steps"] / best, "num_steps": v["steps"],
                "final_mean": v["final_mean"], "final_std": v["final_std"],
            }
    pairs = [(k, "scan") for k in rows if k != "scan"]
    if "sphnn_save_all" in rows and "scan_save_all" in rows:
        pairs.append(("sphnn_save_all", "scan_save_all"))
    pairs += [("sphnn", peer) for peer in TORCH_ROWS if peer in rows and "sphnn" in rows]
    ratios, ratios_cpu, ratios_paired = {}, {}, {}
    for a, b in pairs:
        ra, rb = rows[a], rows[b]
        sa, sb = ra.get("num_steps", n), rb.get("num_steps", n)
        ratios[f"{a}/{b}"] = ra["path_steps_per_s"] / rb["path_steps_per_s"]
        # CPU time is less sensitive to other jobs' load than wall time
        ratios_cpu[f"{a}/{b}"] = (sa / ra["best_cpu_s"]) / (sb / rb["best_cpu_s"])
        # per round: the two runs of one round saw (nearly) the same load
        m = min(len(ra["times_s"]), len(rb["times_s"]))
        ratios_paired[f"{a}/{b}"] = float(np.median(
            [(sa / ra["times_s"][i]) / (sb / rb["times_s"][i]) for i in range(m)]))
    return {
        "config": {"paths": P, "steps": n, "dt": dt, "rounds": args.rounds,
                   "slow_rounds": min(args.slow_rounds, args.rounds), "sigma": SIGMA,
                   "R": list(R_DIAG), "x0": list(X0), "mlp": "2-64-64-1 tanh",
                   "dtype": "float32", "scheme": "euler_maruyama (Itô)"},
        "rows": rows, "ratios": ratios, "ratios_paired": ratios_paired, "ratios_cpu": ratios_cpu,
        "torch": torch_info,
    }


def bench_ring(args) -> dict:
    P, n, dt = args.ring_paths, args.ring_steps, args.dt
    n_ref = min(args.ring_ref_steps, n)
    key = jax.random.key(args.seed + 2)
    timers, work = {}, {}
    Nmax = max(args.ring_sizes)

    def sphnn_run(s, x0, paths):
        def run():
            tr = sphnn.simulate(s, x0, t1=n * dt, dt=dt, key=key, n_paths=paths, save_every=n,
                                keep_increments=False, progress=False)
            return tr.x[:, -1]
        return run

    for N in args.ring_sizes:
        s, x0 = agents_ring(N), agents_ring_initial(N)
        timers[("sphnn", N, P)] = Timer(sphnn_run(s, x0, P))
        work[("sphnn", N, P)] = P * n
        timers[("interconnect", N, P)] = Timer(sphnn_run(ring_interconnect(N), x0, P))
        work[("interconnect", N, P)] = P * n
        if not args.no_ring_reference:
            timers[("scan", N, P)] = Timer(ring_scan_runner(N, P, n, dt, key))
            work[("scan", N, P)] = P * n
            timers[("scan_phs", N, P)] = Timer(ring_phs_scan_runner(s, N, P, n_ref, dt, key))
            work[("scan_phs", N, P)] = P * n_ref
        if N == Nmax and args.ring_small_paths:
            q = args.ring_small_paths
            timers[("sphnn", N, q)] = Timer(sphnn_run(s, x0, q))
            work[("sphnn", N, q)] = q * n
            if not args.no_ring_reference:
                timers[("scan", N, q)] = Timer(ring_scan_runner(N, q, n, dt, key))
                work[("scan", N, q)] = q * n
    for k, tm in timers.items():
        tm.warmup()
        print(f"  warm-up ring {k}: {tm.first:.2f} s", file=sys.stderr, flush=True)
    names = list(timers)
    for r in range(args.ring_rounds):
        for k in names[r % len(names):] + names[: r % len(names)]:
            timers[k]()
        print(f"  ring round {r + 1}/{args.ring_rounds}: "
              + ", ".join(f"{k[0]}@{k[1]}x{k[2]} {min(t.walls):.2f}s" for k, t in timers.items()),
              file=sys.stderr, flush=True)
    rows = []
    for (impl, N, paths), tm in timers.items():
        w = work[(impl, N, paths)]
        row = {"impl": impl, "N": N, "paths": paths, "steps": w // paths, "state_dim": 2 * N,
               **tm.summary(float(w))}
        row["us_per_path_step"] = 1e6 * row["best_s"] / w
        row["us_per_path_step_cpu"] = 1e6 * row["best_cpu_s"] / w
        row["ns_per_path_step_per_agent"] = 1e3 * row["us_per_path_step"] / N
        row["ns_per_path_step_per_agent_cpu"] = 1e3 * row["us_per_path_step_cpu"] / N
        rows.append(row)
    growth = {}
    main = [r for r in rows if r["paths"] == P]
    for impl in ("sphnn", "interconnect", "scan", "scan_phs"):
        rs = sorted((r for r in main if r["impl"] == impl), key=lambda r: r["N"])
        for a_, b_ in zip(rs[:-1], rs[1:], strict=True):
            growth[f"{impl}: t({b_['N']})/t({a_['N']}) (×{b_['N'] // a_['N']} in N)"] = (
                b_["us_per_path_step"] / a_["us_per_path_step"],
                b_["us_per_path_step_cpu"] / a_["us_per_path_step_cpu"])
    by = {(r["impl"], r["N"], r["paths"]): r for r in rows}
    for N in args.ring_sizes:
        for impl, ref in (("sphnn", "scan"), ("interconnect", "scan"), ("sphnn", "scan_phs")):
            sp, rf = by.get((impl, N, P)), by.get((ref, N, P))
            if sp and rf:
                # per round: both runs of a pair saw (nearly) the same load
                m = min(len(sp["times_s"]), len(rf["times_s"]))
                paired = float(np.median([(rf["times_s"][i] / rf["steps"])
                                          / (sp["times_s"][i] / sp["steps"]) for i in range(m)]))
                growth[f"{impl}/{ref} throughput at N={N}"] = (
                    rf["us_per_path_step"] / sp["us_per_path_step"],
                    rf["us_per_path_step_cpu"] / sp["us_per_path_step_cpu"], paired)
    return {"config": {"paths": P, "steps": n, "ref_steps": n_ref, "dt": dt, "save_every": n,
                       "keep_increments": False, "rounds": args.ring_rounds,
                       "small_paths": args.ring_small_paths,
                       "dtype": "float32", "params": "alpha=1, beta=0.5, sigma=0.1"},
            "rows": rows, "growth": growth}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description="sphnn simulation throughput (issue 2)")
    p.add_argument("--paths", type=int, default=4096)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--dt", type=float, default=0.01)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--slow-rounds", type=int, default=3,
                   help="rounds for the slow VirtualBrownianTree rows")
    p.add_argument("--ring-sizes", type=int, nargs="+", default=[100, 1000, 10000])
    p.add_argument("--ring-paths", type=int, default=64)
    p.add_argument("--ring-steps", type=int, default=500)
    p.add_argument("--ring-rounds", type=int, default=5)
    p.add_argument("--no-ring-reference", action="store_true",
                   help="skip the hand-written agents-ring scans")
    p.add_argument("--ring-ref-steps", type=int, default=100,
                   help="steps of the 'scan of the PHS step' reference")
    p.add_argument("--ring-small-paths", type=int, default=16,
                   help="also run the largest N with this many paths (0: skip)")
    p.add_argument("--skip-mlp", action="store_true")
    p.add_argument("--skip-ring", action="store_true")
    p.add_argument("--no-torch", action="store_true")
    p.add_argument("--only", nargs="*", help="MLP rows to run (scan always runs)")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1,
                   help="torch threads (JAX uses every core; default: the core count)")
    p.add_argument("--torch-timeout", type=float, default=1800)
    p.add_argument("--omp-wait-policy", default="PASSIVE",
                   help="OMP_WAIT_POLICY for the torch subprocess ('' = torch's default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true",
                   help="small sizes, no files written unless --out is given")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--no-docs", action="store_true")
    p.add_argument("--render", type=Path, default=None,
                   help="only re-render docs/benchmarks.md from this results JSON")
    args = p.parse_args(argv)
    if args.render is not None:
        res = json.loads(args.render.read_text())
        md = markdown(res)
        print(md)
        if not args.no_docs:
            write_section(SECTION, md)
        return res
    if args.quick:
        args.paths, args.steps, args.rounds, args.slow_rounds = 256, 100, 2, 1
        args.ring_sizes, args.ring_steps, args.ring_rounds = [100, 1000], 100, 2
        args.ring_paths, args.ring_small_paths, args.ring_ref_steps = 32, 4, 50
    write_files = not args.quick or args.out is not None
    out = args.out or HERE / "results" / "simulate.json"

    machine = machine_info()
    res = {"machine": machine}
    if not args.skip_mlp:
        print("MLP system:", file=sys.stderr)
        res["mlp"] = bench_mlp(args, machine)
    if not args.skip_ring:
        print("agents_ring:", file=sys.stderr)
        res["ring"] = {**bench_ring(args), "machine": machine}
    machine["loadavg_end"] = list(os.getloadavg())
    if write_files and out.exists() and (args.skip_mlp or args.skip_ring):
        # A rerun of one part keeps the other part, with the machine it ran on.
        old = json.loads(out.read_text())
        if args.skip_mlp and "mlp" in old:
            res["mlp"], res["machine"] = old["mlp"], old["machine"]
        if args.skip_ring and "ring" in old:
            res["ring"] = {"machine": old["machine"], **old["ring"]}
    md = markdown(res)
    print(md)
    if write_files:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=1) + "\n")
        if not args.no_docs:
            write_section(SECTION, md)
    return res


if __name__ == "__main__":
    main()
