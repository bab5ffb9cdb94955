"""Performance of issue 14: structured networks and scalable implicit schemes.

Three parts, each run as interleaved rounds in this one process (the machine is
shared: every compared pair runs in the same round; best wall time and best
process CPU time are both reported, with the load average at start and end):

* **schemes**: per-step cost of the implicit schemes against a Heun step on the
  2-D Duffing oscillator (``duffing()``, 256 paths, t ∈ [0, 10], h = 0.0125,
  float64), each with its default stage solver (``iteration="auto"``: the
  simplified Newton) and with the former full Newton (``iteration="newton"``),
  plus the largest balance residual of :func:`sphnn.energy_ledger` over the run;
* **ring**: Euler–Maruyama on ``agents_ring(N)`` (a
  :class:`sphnn.structured.SeparablePHS`) and on the same ring assembled by
  ``sphnn.interconnect`` from N springs, N agents and N dampers, against the
  hand-written ``(P, N)`` scan of ``bench_simulate.py`` (same increments);
* **ring midpoint**: the implicit midpoint rule (Picard iteration with the
  contraction bound, and matrix-free Newton–Krylov) on the noise-free undamped
  ``agents_ring(10⁴)`` against Euler–Maruyama on the same system, and the
  largest ``|ΔH|`` per step; both also hand-written on ``(P, N)`` arrays
  (:func:`hand_ring`, the same iteration and tolerance) as the peers.

Results: ``benchmarks/results/performance.json`` and the section
"## Performance: structured networks and implicit schemes" of
``docs/benchmarks.md``.

    .venv/bin/python benchmarks/bench_performance.py
    .venv/bin/python benchmarks/bench_performance.py --quick          # smoke test
    .venv/bin/python benchmarks/bench_performance.py --replot         # docs from the JSON
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import sphnn  # noqa: E402
from benchmark_doc import cpu_name, write_section  # noqa: E402
from sphnn.schemes import DiscreteGradient, Gauss2, Midpoint  # noqa: E402
from sphnn.systems import agents_ring, agents_ring_initial, duffing  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
SECTION = "## Performance: structured networks and implicit schemes"


def timed(fns: dict, rounds: int) -> dict:
    """Interleaved rounds (rotated order) of each ``fn()``; best wall and CPU time."""
    for f in fns.values():
        jax.block_until_ready(f())
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    keys = list(fns)
    for r in range(rounds):
        for k in keys[r % len(keys):] + keys[: r % len(keys)]:
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(fns[k]())
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    return {k: {"wall_s": min(wall[k]), "cpu_s": min(cpu[k]), "walls": wall[k], "cpus": cpu[k]}
            for k in fns}


# ------------------------------------------------------------------ schemes
def bench_schemes(args) -> dict:
    P, T, h = args.paths, args.T, args.h
    sys_ = duffing()
    x0 = jax.random.uniform(jax.random.key(0), (P, 2), minval=-1.5, maxval=1.5)
    schemes = {"heun": "heun",
               "midpoint": Midpoint(), "gauss2": Gauss2(), "discrete_gradient": DiscreteGradient(),
               "midpoint (newton)": Midpoint(iteration="newton"),
               "gauss2 (newton)": Gauss2(iteration="newton"),
               "discrete_gradient (newton)": DiscreteGradient(iteration="newton")}
    save = max(1, round(0.2 / h))
    fns = {k: (lambda s=s: sphnn.solve(sys_, x0, T, h, scheme=s, save_every=save).x)
           for k, s in schemes.items()}
    times = timed(fns, args.rounds)
    ref = fns["midpoint (newton)"]()
    rows = {}
    for k, s in schemes.items():
        full = sphnn.simulate(sys_, x0, T, h, scheme=s, save_every=1)
        res = float(np.max(np.abs(np.asarray(sphnn.energy_ledger(sys_, full).residual))))
        rows[k] = dict(times[k], balance_residual=res)
        if k.startswith("midpoint"):
            rows[k]["max_dx_vs_newton"] = float(jnp.max(jnp.abs(fns[k]() - ref)))
        print(f"schemes: {k:>27} wall {times[k]['wall_s'] * 1e3:7.1f} ms  cpu "
              f"{times[k]['cpu_s'] * 1e3:7.1f} ms  balance residual {res:.2e}", flush=True)
    return {"config": dict(paths=P, T=T, h=h, rounds=args.rounds), "rows": rows}


# --------------------------------------------------------------------- ring
def bench_ring(args) -> dict:
    from bench_interconnect import ring as interconnect_ring
    from simulate_runners import ring_scan_runner

    P, n, dt = args.ring_paths, args.ring_steps, 0.01
    key = jax.random.key(7)
    out = {}
    for N in args.ring_sizes:
        s, ic = agents_ring(N), interconnect_ring(N)
        x0 = agents_ring_initial(N)
        fns = {
            "agents_ring": lambda s=s, x0=x0: sphnn.solve(
                s, x0, n * dt, dt, key=key, n_paths=P, save_every=n,
                keep_increments=False).x[:, -1],
            "interconnect": lambda ic=ic, x0=x0: sphnn.solve(
                ic, x0, n * dt, dt, key=key, n_paths=P, save_every=n,
                keep_increments=False).x[:, -1],
            "scan": ring_scan_runner(N, P, n, dt, key),
        }
        finals = {k: np.asarray(f()) for k, f in fns.items()}
        times = timed(fns, args.rounds)
        row = {k: dict(v) for k, v in times.items()}
        for k in ("agents_ring", "interconnect"):
            row[k]["max_dx_vs_scan"] = float(np.max(np.abs(finals[k] - finals["scan"])))
            for m in ("wall_s", "cpu_s"):
                row[k][f"throughput_vs_scan_{m[:-2]}"] = times["scan"][m] / times[k][m]
            row[k]["paired_median_vs_scan"] = float(np.median(
                np.array(times["scan"]["walls"]) / np.array(times[k]["walls"])))
            row[k]["ns_per_agent_step_cpu"] = times[k]["cpu_s"] / (P * n * N) * 1e9
        row["scan"]["ns_per_agent_step_cpu"] = times["scan"]["cpu_s"] / (P * n * N) * 1e9
        out[str(N)] = row
        print(f"ring N={N}: " + ", ".join(
            f"{k} {v['cpu_s']:.3f} s cpu" for k, v in times.items()), flush=True)
    return {"config": dict(paths=P, steps=n, dt=dt, rounds=args.rounds, sizes=args.ring_sizes),
            "rows": out}


# ------------------------------------------------------------ ring midpoint
def _shift(v, d):
    """``v_{n+d}`` along the last axis (indices mod N, d = ±1): one pad and a select."""
    N = v.shape[-1]
    pad = [(0, 0, 0)] * (v.ndim - 1) + [(-d, d, 0)]
    wrap = v[..., :1] if d > 0 else v[..., -1:]
    edge = N - 1 if d > 0 else 0
    return jnp.where(jnp.arange(N) == edge, wrap, jax.lax.pad(v, jnp.zeros((), v.dtype), pad))


def hand_ring(q, p, n, dt, alpha=1.0, tol=1e-12, max_steps=40):
    """The noise-free undamped ring written directly on ``(P, N)`` arrays: Euler–Maruyama
    and the implicit midpoint rule by the same Gauss–Seidel Picard iteration on the
    momentum increments with the same contraction bound and tolerance (the hand-written
    peers of the library's steps)."""
    a2, h2 = alpha**2, dt / 2
    D = lambda v: _shift(v, 1) - v
    DT = lambda v: _shift(v, -1) - v
    g = lambda p, Zp: h2 * D(p + Zp)
    phi = lambda q, Zq: -h2 * a2 * DT(q + Zq)
    size = lambda a, b: jnp.max(jnp.abs(a - b), axis=-1)

    def em(c, _):
        q, p = c
        return (q + dt * D(p), p - dt * a2 * DT(q)), None

    def midpoint(c, _):
        q, p = c
        P = q.shape[0]

        first = phi(q, g(p, 0.0))
        s1 = jnp.max(jnp.abs(first), axis=-1)  # the first correction and the tolerance scale

        def cond(c):
            _, k, s, prev = c
            r = s / prev
            bound = jnp.where(jnp.isfinite(prev) & (r < 1), r / (1 - r) * s, jnp.inf)
            return (k <= max_steps) & jnp.any(bound > tol + tol * s1)

        def body(c):
            Zp, k, s, _ = c
            new = phi(q, g(p, Zp))
            return new, k + 1, size(new, Zp), s

        Zp = jax.lax.while_loop(cond, body, (first, 1, s1, jnp.full((P,), jnp.inf)))[0]
        return (q + 2 * g(p, Zp), p + 2 * Zp), None

    run = lambda step: jax.lax.scan(step, (q, p), None, length=n)[0]
    return jax.jit(lambda: run(em)), jax.jit(lambda: run(midpoint))


def hand_ring_floor(q, p, n, dt, sweeps, alpha=1.0):
    """The leanest implicit midpoint of the noise-free undamped ring: its linearity used
    (``H`` quadratic, ``J`` constant: the midpoint momenta solve ``(I + εL) p̄ = b`` with
    ``L = DᵀD`` the ring Laplacian, ``ε = (αh/2)²``, ``b = p − (h/2)α² DᵀQ``) and a fixed
    number of Richardson sweeps ``p̄ ← b − εLp̄`` from ``p̄ = b`` with no convergence test;
    then ``Q' = Q + h D p̄``, ``p' = 2p̄ − p``. No general midpoint can do less: it needs
    the same sweeps and must also test them. Returns the run of ``n`` steps and one step."""
    a2, eps = alpha**2, (alpha * dt / 2) ** 2
    D = lambda v: _shift(v, 1) - v
    DT = lambda v: _shift(v, -1) - v

    def step(c, _=None):
        q, p = c
        b = p - dt / 2 * a2 * DT(q)
        pb = jax.lax.fori_loop(
            0, sweeps, lambda _, v: b - eps * (2 * v - _shift(v, 1) - _shift(v, -1)), b)
        return (q + dt * D(pb), 2 * pb - p), None

    return jax.jit(lambda: jax.lax.scan(step, (q, p), None, length=n)[0]), jax.jit(step)


FLOOR = "midpoint floor (hand-written: linear solve, 3 sweeps, no test)"


def bench_ring_midpoint(args) -> dict:
    N, P, n, dt = args.mid_N, args.mid_paths, args.mid_steps, 0.01
    s = agents_ring(N, beta=0.0, sigma=0.0)
    x0 = agents_ring_initial(N) + 0.1 * jax.random.normal(jax.random.key(3), (P, 2 * N))
    schemes = {"euler_maruyama": "euler_maruyama",
               "midpoint (picard)": Midpoint(iteration="picard"),
               "midpoint (krylov)": Midpoint(iteration="krylov")}
    if args.skip_krylov:
        schemes.pop("midpoint (krylov)")
    fns = {k: (lambda sc=sc: sphnn.solve(s, x0, n * dt, dt, scheme=sc, save_every=n).x)
           for k, sc in schemes.items()}
    hand_em, hand_mid = hand_ring(x0[:, :N], x0[:, N:], n, dt)
    fns["euler_maruyama (hand-written scan)"] = hand_em
    fns["midpoint (hand-written scan)"] = hand_mid
    floors = {k: hand_ring_floor(x0[:, :N], x0[:, N:], n, dt, k) for k in (2, 3)}
    fns[FLOOR] = floors[3][0]
    times = timed(fns, args.mid_rounds)
    rows = {k: dict(v) for k, v in times.items()}
    for k, (_, one) in floors.items():
        c, E = (x0[:, :N], x0[:, N:]), []
        for _ in range(11):
            E.append(0.5 * jnp.sum(c[0] ** 2, axis=1) + 0.5 * jnp.sum(c[1] ** 2, axis=1))
            c = one(c)[0]
        rows[FLOOR][f"max_dH_per_step_{k}_sweeps"] = float(
            jnp.max(jnp.abs(jnp.diff(jnp.stack(E), axis=0))))
    rows[FLOOR]["H_scale"] = float(jnp.max(E[0]))
    end = jnp.concatenate(hand_mid(), axis=1)
    rows["midpoint (hand-written scan)"]["max_dx_vs_library"] = float(
        jnp.max(jnp.abs(end - fns["midpoint (picard)"]()[:, -1])))
    for k in ("euler_maruyama (hand-written scan)", "midpoint (hand-written scan)", FLOOR):
        for m in ("wall_s", "cpu_s"):
            rows[k][f"vs_em_{m[:-2]}"] = times[k][m] / times["euler_maruyama"][m]
    for k, sc in schemes.items():
        if k == "euler_maruyama":
            continue
        sol = sphnn.solve(s, x0, 10 * dt, dt, scheme=sc, save_every=1)
        E = jax.vmap(jax.vmap(s.hamiltonian))(sol.x)
        rows[k]["max_dH_per_step"] = float(jnp.max(jnp.abs(jnp.diff(E, axis=1))))
        rows[k]["H_scale"] = float(jnp.max(E))
        rows[k]["ok"] = bool(sol.ok.all())
        for m in ("wall_s", "cpu_s"):
            rows[k][f"vs_em_{m[:-2]}"] = times[k][m] / times["euler_maruyama"][m]
        print(f"ring midpoint {k}: cpu ×{rows[k]['vs_em_cpu']:.2f} of Euler–Maruyama, "
              f"max |ΔH| per step {rows[k]['max_dH_per_step']:.2e} (H ≈ "
              f"{rows[k]['H_scale']:.3g})", flush=True)
    return {"config": dict(N=N, paths=P, steps=n, dt=dt, rounds=args.mid_rounds), "rows": rows}


# ---------------------------------------------------------- shared Jacobian
def bench_shared_jacobian(args) -> dict:
    """Simplified Newton with one matrix per path against one matrix for all paths
    (``shared_jacobian=True``) on a linear system with additive noise, where the
    Newton matrix is the same for every path: ``agents_ring(N)`` (quadratic H,
    constant J, R, G, Σ), Heun as the explicit reference of the same run."""
    N, P, n, dt = args.sj_N, args.sj_paths, args.sj_steps, 0.01
    s = agents_ring(N)
    x0 = agents_ring_initial(N)[None] + 0.1 * jax.random.normal(jax.random.key(4), (P, 2 * N))
    key = jax.random.key(5)
    schemes = {"heun": "heun",
               "midpoint": Midpoint(), "midpoint (shared)": Midpoint(shared_jacobian=True),
               "gauss2": Gauss2(), "gauss2 (shared)": Gauss2(shared_jacobian=True),
               "discrete_gradient": DiscreteGradient(),
               "discrete_gradient (shared)": DiscreteGradient(shared_jacobian=True)}
    fns = {k: (lambda sc=sc: sphnn.solve(s, x0, n * dt, dt, key=key, scheme=sc,
                                         save_every=n, keep_increments=False).x)
           for k, sc in schemes.items()}
    finals = {k: np.asarray(f()) for k, f in fns.items()}
    times = timed(fns, args.rounds)
    rows = {k: dict(v) for k, v in times.items()}
    for k, r in rows.items():
        for m in ("wall_s", "cpu_s"):
            r[f"vs_heun_{m[:-2]}"] = times[k][m] / times["heun"][m]
        if "(shared)" in k:
            base = k.replace(" (shared)", "")
            r["max_dx_vs_per_path"] = float(np.max(np.abs(finals[k] - finals[base])))
            r["speedup_cpu"] = times[base]["cpu_s"] / times[k]["cpu_s"]
            r["speedup_wall"] = times[base]["wall_s"] / times[k]["wall_s"]
        print(f"shared jacobian: {k:>27} cpu {r['cpu_s']:.3f} s  ×Heun {r['vs_heun_cpu']:.1f}",
              flush=True)
    return {"config": dict(N=N, n=2 * N, paths=P, steps=n, dt=dt, rounds=args.rounds),
            "rows": rows}


# ----------------------------------------------------------------- adaptive
def _reach(pts, target):
    """Time to an error ≤ target along (error, time) points (log-log interpolation)."""
    pts = sorted(pts, key=lambda p: -p[0])
    for (e0, w0), (e1, w1) in zip(pts, pts[1:], strict=False):
        if e1 <= target <= e0 and e0 > e1:
            a = (np.log(target) - np.log(e0)) / (np.log(e1) - np.log(e0))
            return float(np.exp(np.log(w0) + a * (np.log(w1) - np.log(w0))))
    return next((w for e, w in sorted(pts, key=lambda p: p[1]) if e <= target), None)


def bench_adaptive(args) -> dict:
    from sphnn.adaptive import adaptive_solve
    from sphnn.systems import van_der_pol

    s = van_der_pol(mu=args.vdp_mu)
    P, T = args.ad_paths, args.ad_T
    x0 = jnp.array([2.0, 0.0]) + 0.1 * jax.random.normal(jax.random.key(5), (P, 2))
    ts = jnp.linspace(0.0, T, 11)
    ref = np.asarray(sphnn.solve_adaptive(s, x0, ts, rtol=1e-12, atol=1e-12))
    mid = Midpoint()
    fns, meta = {}, {}
    for h in args.ad_hs:
        save = round((T / 10) / h)
        fns[f"fixed h={h:g}"] = (lambda h=h, save=save: sphnn.solve(
            s, x0, T, h, scheme=mid, save_every=save).x)
        meta[f"fixed h={h:g}"] = dict(kind="fixed", h=h, attempts=T / h, scheme_steps=T / h)
    sols = {}
    for tol in args.ad_tols:
        k = f"adaptive tol={tol:g}"
        fns[k] = (lambda tol=tol: adaptive_solve(s, x0, ts, scheme=mid, rtol=tol, atol=tol).x)
        sol = adaptive_solve(s, x0, ts, scheme=mid, rtol=tol, atol=tol)
        sols[k] = sol
        att = float(jnp.mean(sol.accepted + sol.rejected))
        meta[k] = dict(kind="adaptive", tol=tol, attempts=att, scheme_steps=3 * att,
                       accepted=float(jnp.mean(sol.accepted)),
                       rejected=float(jnp.mean(sol.rejected)), ok=bool(jnp.all(sol.status == 0)))
    times = timed(fns, args.rounds)
    rows = {}
    for k, f in fns.items():
        err = float(np.max(np.abs(np.asarray(f()) - ref)))
        rows[k] = dict(times[k], error=err, **meta[k])
        if k in sols:
            H = jax.vmap(jax.vmap(s.hamiltonian))(sols[k].x)
            rows[k]["balance_residual"] = float(jnp.max(jnp.abs(
                jnp.diff(H, axis=1) - sum(sols[k].balance.values()))))
        print(f"adaptive: {k:>22} error {err:.2e}  steps {meta[k]['scheme_steps']:8.0f}  cpu "
              f"{times[k]['cpu_s'] * 1e3:8.1f} ms", flush=True)
    reach = {}
    for target in args.ad_targets:
        for kind in ("fixed", "adaptive"):
            pts = [(r["error"], r["cpu_s"]) for r in rows.values() if r["kind"] == kind]
            steps = [(r["error"], r["scheme_steps"]) for r in rows.values() if r["kind"] == kind]
            reach[f"{kind} {target:g}"] = dict(cpu_s=_reach(pts, target),
                                               scheme_steps=_reach(steps, target))
    return {"config": dict(mu=args.vdp_mu, paths=P, T=T, rounds=args.rounds, hs=args.ad_hs,
                           tols=args.ad_tols, targets=args.ad_targets), "rows": rows,
            "reach": reach}


# ------------------------------------------------------------------ markdown
def _load(part: dict) -> str:
    """The load average of the run that measured ``part`` (older results lack it)."""
    ld = part.get("load")
    return f" Load average {ld['start']:.1f} → {ld['end']:.1f} during this part." if ld else ""


def markdown(res: dict) -> str:
    m = res["meta"]
    lines = [SECTION, "",
             f"`benchmarks/bench_performance.py`; float64, {m['cores']} CPU cores ({m['cpu']}), "
             f"shared with other jobs: load average {m['load_start']:.1f} at the start, "
             f"{m['load_end']:.1f} at the end. Every compared run is in the same interleaved "
             "rounds; *CPU* is the best process CPU time (load-robust), *wall* the best "
             "wall time.", ""]
    sc = res.get("schemes")
    if sc:
        c, rows = sc["config"], sc["rows"]
        heun = rows["heun"]
        lines += [f"**Implicit schemes, Duffing** ({c['paths']} paths, t ∈ [0, {c['T']:g}], "
                  f"h = {c['h']:g}, best of {c['rounds']} rounds)." + _load(sc), "",
                  "| scheme (stage solver) | wall (ms) | CPU (ms) | × Heun, wall | × Heun, CPU "
                  "| balance residual |", "|---|---:|---:|---:|---:|---:|"]
        for k, r in rows.items():
            lines.append(f"| {k} | {r['wall_s'] * 1e3:.1f} | {r['cpu_s'] * 1e3:.1f} | "
                         f"{r['wall_s'] / heun['wall_s']:.1f} | {r['cpu_s'] / heun['cpu_s']:.1f} "
                         f"| {r['balance_residual']:.2e} |")
        lines += ["", "Default schemes use the simplified Newton (`iteration=\"auto\"`): "
                  "one n × n Jacobian per step, the Newton matrix I − A ⊗ ∂k/∂x inverted once "
                  "(for Gauss-2 through its commuting blocks, one n × n inverse) and reused by "
                  "every iteration; the former full Newton (Optimistix, a dense Jacobian and "
                  "LU per iteration) for comparison. Same tolerance (1e-12): the midpoint "
                  "paths agree with the full Newton's to "
                  f"{rows['midpoint']['max_dx_vs_newton']:.1e}, the balance residuals are "
                  "the scheme's own. On a 2-D system the step has no matrix-product kernel "
                  "(products with at most four inner columns, the Newton matrix and the "
                  "balance's inner products are fused sums: XLA:CPU runs a tiny batched "
                  "product as a multi-threaded kernel of its own), and the Newton loop "
                  "carries each path's last correction, no per-path flags.", ""]
    rg = res.get("ring")
    if rg:
        c = rg["config"]
        lines += [f"**Networks, Euler–Maruyama** ({c['paths']} paths × {c['steps']} steps, "
                  f"dt = {c['dt']:g}, best of {c['rounds']} rounds): `agents_ring(N)` (a "
                  "`SeparablePHS`), the ring assembled by `interconnect` and the hand-written "
                  "(P, N) scan (same increments; sphnn draws those of several steps in one "
                  "call up to 2²⁰ numbers, N = 100 and 1000 here, the scan one step at a "
                  "time).", "",
                  "| N | implementation | wall (s) | CPU (s) | ns/(agent·step), CPU | "
                  "throughput vs scan, wall | CPU | paired median | max Δx vs scan |",
                  "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
        for N, row in rg["rows"].items():
            for k, r in row.items():
                extra = ("| 1 | 1 | 1 | – |" if k == "scan" else
                         f"| {r['throughput_vs_scan_wall']:.2f} | "
                         f"{r['throughput_vs_scan_cpu']:.2f} | {r['paired_median_vs_scan']:.2f} | "
                         f"{r['max_dx_vs_scan']:.1e} |")
                lines.append(f"| {N} | {k} | {r['wall_s']:.3f} | {r['cpu_s']:.3f} | "
                             f"{r['ns_per_agent_step_cpu']:.2f} " + extra)
        sizes = list(rg["rows"])
        growth = []
        for a, b in zip(sizes, sizes[1:], strict=False):
            ra, rb = rg["rows"][a]["agents_ring"], rg["rows"][b]["agents_ring"]
            growth.append(f"{a}→{b}: ×{rb['cpu_s'] / ra['cpu_s']:.2f} (N ×{int(b) // int(a)})")
        lines += ["", "Growth of agents_ring's CPU time: " + "; ".join(growth) + ".", ""]
    rm = res.get("ring_midpoint")
    if rm:
        c, rows = rm["config"], rm["rows"]
        lines += [f"**Implicit midpoint on a network**: noise-free undamped `agents_ring"
                  f"({c['N']})` (n = {2 * c['N']}), {c['paths']} paths × {c['steps']} steps, "
                  f"dt = {c['dt']:g}, best of {c['rounds']} rounds; |ΔH| over 10 saved steps."
                  + _load(rm), "",
                  "| scheme | wall (s) | CPU (s) | × EM, wall | × EM, CPU | max |ΔH| per step "
                  "| H |", "|---|---:|---:|---:|---:|---:|---:|"]
        for k, r in rows.items():
            if k == "euler_maruyama":
                lines.append(f"| {k} | {r['wall_s']:.2f} | {r['cpu_s']:.2f} | 1 | 1 | – | – |")
            else:
                d = r.get("max_dH_per_step", r.get("max_dH_per_step_3_sweeps"))
                dH = f"{d:.1e} | {r['H_scale']:.3g}" if d is not None else "– | –"
                lines.append(f"| {k} | {r['wall_s']:.2f} | {r['cpu_s']:.2f} | "
                             f"{r['vs_em_wall']:.1f} | {r['vs_em_cpu']:.1f} | {dH} |")
        hand = rows.get("midpoint (hand-written scan)")
        if hand:
            lib = rows["midpoint (picard)"]
            lines += ["", "The library's midpoint costs "
                      f"{lib['wall_s'] / hand['wall_s']:.2f}× (wall) and "
                      f"{lib['cpu_s'] / hand['cpu_s']:.2f}× (CPU) the hand-written one, "
                      "whose end states it matches to "
                      f"{hand['max_dx_vs_library']:.1e}; the hand-written midpoint costs "
                      f"{hand['vs_em_wall']:.1f}× the library's Euler–Maruyama (wall), and "
                      "the hand-written Euler–Maruyama "
                      f"{rows['euler_maruyama (hand-written scan)']['vs_em_wall']:.2f}×."]
        fl = rows.get(FLOOR)
        if fl:
            lib = rows["midpoint (picard)"]
            lines += ["", "*The floor row* is the leanest midpoint of this ring there is: "
                      "written knowing that the system is linear (the midpoint momenta solve "
                      "(I + εL) p̄ = b with L the ring Laplacian, b from one stencil of the "
                      "state), three Richardson sweeps p̄ ← b − εLp̄ and no convergence test. "
                      "Three sweeps are the fewest that keep |ΔH| at round-off: with two, "
                      f"|ΔH| per step is {fl['max_dH_per_step_2_sweeps']:.1e} (three: "
                      f"{fl['max_dH_per_step_3_sweeps']:.1e}). A midpoint for a general "
                      "(nonlinear) system cannot precompute b, and it must test its sweeps "
                      "(a reduction and a kept copy of the last iterate). Target ≤ 5× "
                      f"Euler–Maruyama: the library's midpoint {lib['vs_em_wall']:.1f}× (wall), "
                      f"{lib['vs_em_cpu']:.1f}× (CPU), "
                      f"{'met' if lib['vs_em_wall'] <= 5 else 'not met'}; the floor "
                      f"{fl['vs_em_wall']:.1f}× (wall), {fl['vs_em_cpu']:.1f}× (CPU)."]
        lines += ["", f"A dense Newton matrix of this system would hold {(2 * c['N']) ** 2:.1e} "
                  "numbers per path; Picard needs none (it stops on the contraction bound "
                  "q/(1 − q)|Δ| ≤ tol, tolerance 1e-12, and reports a step whose iteration "
                  "does not contract), Newton–Krylov uses Jacobian-vector products only. On "
                  "this separable system Picard sweeps the halves Gauss–Seidel fashion from "
                  "Z = 0 (contraction ≈ (h‖∂f‖/2)², ~1e-4 here), iterated on the momentum "
                  "increments alone (the position increments are explicit in them): three "
                  "sweeps and one position evaluation, 3.5 residuals a step (the stage "
                  "increments are K = A⁻¹Z, no field evaluation after the solve), and three "
                  "reductions over the momenta: the size of the first iterate (its "
                  "correction from 0 and the tolerance scale) and the corrections of the "
                  "other two sweeps; all paths iterate in one loop that carries two "
                  "correction sizes per path (no per-path flags or selects); without an "
                  "input the supplied power is not evaluated. Euler–Maruyama computes one "
                  "residual and no balance. The hand-written midpoint row is this iteration "
                  "without the library around it: seven stencil passes, three reductions and "
                  "the loop's copy of the carried increments against one fused pass "
                  "(XLA:CPU fuses neither a reduction nor a second stencil into a sweep's "
                  "kernel).", ""]
    sj = res.get("shared_jacobian")
    if sj:
        c, rows = sj["config"], sj["rows"]
        lines += [f"**One Newton matrix for all paths** (`shared_jacobian=True`): `agents_ring"
                  f"({c['N']})` (n = {c['n']}, linear drift, additive noise σ = 0.1, damped), "
                  f"{c['paths']} paths × {c['steps']} steps, dt = {c['dt']:g}, best of "
                  f"{c['rounds']} rounds." + _load(sj), "",
                  "| scheme | wall (s) | CPU (s) | × Heun, CPU | speed-up of sharing, CPU "
                  "| wall | max Δx vs per-path |", "|---|---:|---:|---:|---:|---:|---:|"]
        for k, r in rows.items():
            tail = (f"| {r['speedup_cpu']:.1f} | {r['speedup_wall']:.1f} | "
                    f"{r['max_dx_vs_per_path']:.1e} |" if "speedup_cpu" in r else "| – | – | – |")
            lines.append(f"| {k} | {r['wall_s']:.3f} | {r['cpu_s']:.3f} | "
                         f"{r['vs_heun_cpu']:.1f} " + tail)
        lines += ["", "Per path, the simplified Newton builds ∂k/∂x by n Jacobian-vector "
                  "products and inverts its n × n (Gauss-2: one n × n through the commuting "
                  "blocks) matrix every step; shared, that happens once per step and every "
                  "iteration is one (paths × n) · (n × n) product. For a linear drift with "
                  "additive noise the matrix is the same for every path, so the iterates are "
                  "the same to the tolerance (last column).", ""]
    ad = res.get("adaptive")
    if ad:
        c, rows = ad["config"], ad["rows"]
        lines += [f"**Adaptive steps** (`sphnn.adaptive.adaptive_solve`, step doubling + PI "
                  f"controller around the implicit midpoint rule) on the Van der Pol oscillator "
                  f"(μ = {c['mu']:g}, relaxation oscillations), {c['paths']} paths, t ∈ [0, "
                  f"{c['T']:g}], deterministic; error: max over paths and 11 save times against "
                  "Tsit5 at 1e-12; *scheme steps*: midpoint steps per path (an adaptive attempt "
                  f"is three); CPU time best of {c['rounds']} rounds.", "",
                  "| run | error | scheme steps | accepted / rejected | CPU (ms) | balance "
                  "residual |", "|---|---:|---:|---:|---:|---:|"]
        for k, r in rows.items():
            acc = (f"{r['accepted']:.0f} / {r['rejected']:.0f}" if r["kind"] == "adaptive"
                   else "–")
            bal = f"{r['balance_residual']:.1e}" if "balance_residual" in r else "–"
            lines.append(f"| {k} | {r['error']:.2e} | {r['scheme_steps']:.0f} | {acc} | "
                         f"{r['cpu_s'] * 1e3:.1f} | {bal} |")
        lines.append("")
        for t in c["targets"]:
            f, a = ad["reach"][f"fixed {t:g}"], ad["reach"][f"adaptive {t:g}"]

            def fmt(v, unit):
                scale = 1e3 if unit == "ms" else 1
                return "not reached" if v is None else f"{v * scale:.0f} {unit}"
            gain = (f": adaptive ×{f['cpu_s'] / a['cpu_s']:.1f} faster, ×"
                    f"{f['scheme_steps'] / a['scheme_steps']:.1f} fewer steps"
                    if f["cpu_s"] and a["cpu_s"] else "")
            lines.append(f"- error {t:g}: fixed steps {fmt(f['cpu_s'], 'ms')} "
                         f"({fmt(f['scheme_steps'], 'steps')}), adaptive {fmt(a['cpu_s'], 'ms')} "
                         f"({fmt(a['scheme_steps'], 'steps')}){gain}.")
        lines += ["", "The balance residual is the largest |ΔH − Σ balance terms| over the save "
                  "intervals of the adaptive runs (H quadratic: the midpoint's balance is exact "
                  "per step, so per accepted step).", ""]
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--replot", action="store_true")
    ap.add_argument("--only", nargs="*", default=["schemes", "ring", "ring_midpoint",
                                                   "shared_jacobian", "adaptive"])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--paths", type=int, default=256)
    ap.add_argument("--T", type=float, default=10.0)
    ap.add_argument("--h", type=float, default=0.0125)
    ap.add_argument("--ring-paths", type=int, default=64)
    ap.add_argument("--ring-steps", type=int, default=200)
    ap.add_argument("--ring-sizes", type=int, nargs="*", default=[100, 1000, 10000])
    ap.add_argument("--mid-N", type=int, default=10000)
    ap.add_argument("--mid-paths", type=int, default=64)
    ap.add_argument("--mid-steps", type=int, default=1000)
    ap.add_argument("--mid-rounds", type=int, default=2)
    ap.add_argument("--skip-krylov", action="store_true")
    ap.add_argument("--sj-N", type=int, default=32)
    ap.add_argument("--sj-paths", type=int, default=256)
    ap.add_argument("--sj-steps", type=int, default=500)
    ap.add_argument("--vdp-mu", type=float, default=5.0)
    ap.add_argument("--ad-paths", type=int, default=16)
    ap.add_argument("--ad-T", type=float, default=20.0)
    ap.add_argument("--ad-hs", type=float, nargs="*",
                    default=[0.05, 0.025, 0.0125, 0.00625, 0.003125, 0.0015625])
    ap.add_argument("--ad-tols", type=float, nargs="*", default=[1e-3, 1e-4, 1e-5, 1e-6, 1e-7])
    ap.add_argument("--ad-targets", type=float, nargs="*", default=[1e-2, 1e-3, 1e-4])
    args = ap.parse_args()
    out = ROOT / "benchmarks" / "results" / "performance.json"
    if args.replot:
        write_section(SECTION, markdown(json.loads(out.read_text())))
        return
    if args.quick:
        args.rounds, args.paths, args.T = 1, 16, 1.0
        args.ring_sizes, args.ring_steps, args.ring_paths = [100, 1000], 20, 8
        args.mid_N, args.mid_steps, args.mid_paths, args.mid_rounds = 1000, 10, 4, 1
        args.ad_paths, args.ad_T, args.ad_hs, args.ad_tols = 2, 4.0, [0.05, 0.0125], [1e-3, 1e-5]
        args.sj_N, args.sj_paths, args.sj_steps = 8, 16, 20
    res = json.loads(out.read_text()) if out.exists() and not args.quick else {}
    meta = dict(cores=os.cpu_count(), cpu=cpu_name(), load_start=os.getloadavg()[0],
                jax=jax.__version__, quick=args.quick)
    parts = {"schemes": bench_schemes, "ring": bench_ring, "ring_midpoint": bench_ring_midpoint,
             "shared_jacobian": bench_shared_jacobian, "adaptive": bench_adaptive}
    for name in args.only:
        load0 = os.getloadavg()[0]
        res[name] = parts[name](args)
        res[name]["load"] = dict(start=load0, end=os.getloadavg()[0])
    meta["load_end"] = os.getloadavg()[0]
    res["meta"] = meta
    if args.quick:
        print(markdown(res))
        return
    out.write_text(json.dumps(res, indent=2))
    write_section(SECTION, markdown(res))
    print(f"wrote {out} and docs/benchmarks.md")


if __name__ == "__main__":
    main()
