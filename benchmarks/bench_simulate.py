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
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jax import lax

import sphnn
from benchmark_doc import cpu_name, write_section
from sphnn.systems import agents_ring, agents_ring_initial

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PEERS_PYTHON = HERE / ".peers-venv" / "bin" / "python"
PEER_SCRIPT = HERE / "peers" / "torchsde_simulate.py"
SECTION = "## Simulation throughput"

SIGMA = 0.1
SLOW_ROWS = ("diffrax_vmap_vbt", "diffrax_batched_vbt")
TORCH_ROWS = ("torchsde", "torchsde_plainbm", "torchsde_manualgrad", "torch_loop")
R_DIAG = (0.0, 0.1)
X0 = (1.0, 0.0)


# ------------------------------------------------------------------ helpers
_COMPILE_EVENTS: list[float] = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, secs, **_: _COMPILE_EVENTS.append(secs)
    if name.startswith("/jax/core/compile/") else None)


def sync(tree):
    return jax.block_until_ready(tree)


class Timer:
    """Wall and process-CPU time of one call (the result synchronised)."""

    def __init__(self, fn):
        self.fn = fn
        self.walls: list[float] = []
        self.cpus: list[float] = []
        self.first: float | None = None
        self.result = None

    def warmup(self):
        _COMPILE_EVENTS.clear()
        t = time.perf_counter()
        self.result = sync(self.fn())
        self.first = time.perf_counter() - t
        self.compile = float(sum(_COMPILE_EVENTS))  # tracing + lowering + XLA compile

    def __call__(self):
        c, t = time.process_time(), time.perf_counter()
        self.result = sync(self.fn())
        self.walls.append(time.perf_counter() - t)
        self.cpus.append(time.process_time() - c)

    def summary(self, work: float) -> dict:
        best = min(self.walls)
        return {
            "best_s": best,
            "median_s": float(np.median(self.walls)),
            "times_s": self.walls,
            "cpu_s": self.cpus,
            "best_cpu_s": min(self.cpus),
            "first_call_s": self.first,
            "compile_s": self.compile,
            "path_steps_per_s": work / best,
        }


def machine_info() -> dict:
    return {
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "diffrax": diffrax.__version__,
        "equinox": eqx.__version__,
        "sphnn": sphnn.__version__,
        "dtype": "float32",
        "loadavg_start": list(os.getloadavg()),
    }


# --------------------------------------------------------- 2-D MLP system
def make_mlp(seed: int = 0):
    return eqx.nn.MLP(2, "scalar", 64, 2, activation=jnp.tanh, key=jax.random.key(seed))


def mlp_system(mlp):
    return sphnn.PHS(mlp, sphnn.canonical_J(1), R=jnp.diag(jnp.asarray(R_DIAG)),
                     noise=SIGMA * jnp.eye(2), name="mlp_2d", params={"sigma": SIGMA})


def export_weights(mlp, path: Path, JR, probe) -> None:
    arrays = {}
    for i, lin in enumerate(mlp.layers):
        arrays[f"w{i}"] = np.asarray(lin.weight, np.float32)
        arrays[f"b{i}"] = np.asarray(lin.bias, np.float32).reshape(-1)
    np.savez(path, **arrays, JR=np.asarray(JR, np.float32),
             sigma=np.full(2, SIGMA, np.float32), x0=np.asarray(X0, np.float32),
             probe=np.asarray(probe, np.float32))


def sphnn_runner(sys_, x0, P, n, dt, key, save_every, keep):
    def run():
        tr = sphnn.simulate(sys_, x0, t1=n * dt, dt=dt, key=key, n_paths=P,
                            save_every=save_every, keep_increments=keep, progress=False)
        return tr.x[:, -1], tr.dW

    return run


def scan_runner(mlp, JRt, x0s, n, dt, key, save_all):
    @eqx.filter_jit
    def run(mlp, x0s, key):
        grad_H = jax.vmap(jax.grad(mlp))
        sq = jnp.sqrt(jnp.asarray(dt, x0s.dtype))

        def step(x, k):
            dW = sq * jax.random.normal(jax.random.fold_in(key, k), x.shape, x.dtype)
            x = x + (grad_H(x) @ JRt) * dt + SIGMA * dW
            return x, (x if save_all else None)

        x, xs = lax.scan(step, x0s, jnp.arange(n))
        return x, xs

    return lambda: run(mlp, x0s, key)


def diffrax_runner(mlp, JRt, x0s, n, dt, key, batched, brownian):
    P = x0s.shape[0]
    t1 = n * dt

    def bm_for(shape, k):
        if brownian == "vbt":
            return diffrax.VirtualBrownianTree(0.0, t1, tol=dt / 10, shape=shape, key=k)
        return diffrax.UnsafeBrownianPath(shape=shape, key=k)

    def diffusion(t, y, args):
        return lx.DiagonalLinearOperator(jnp.full_like(y, SIGMA))

    def solve(mlp, y0, k, drift):
        terms = diffrax.MultiTerm(diffrax.ODETerm(drift),
                                  diffrax.ControlTerm(diffusion, bm_for(y0.shape, k)))
        sol = diffrax.diffeqsolve(
            terms, diffrax.Euler(), 0.0, t1, dt, y0, args=mlp,
            saveat=diffrax.SaveAt(t1=True), stepsize_controller=diffrax.ConstantStepSize(),
            adjoint=diffrax.ForwardMode(), max_steps=n,
        )
        return sol.ys[0], sol.stats["num_steps"]

    if batched:
        def drift(t, y, mlp):
            return (jax.vmap(jax.grad(mlp))(y.reshape(P, 2)) @ JRt).reshape(-1)

        @eqx.filter_jit
        def run(mlp, x0s, key):
            y, steps = solve(mlp, x0s.reshape(-1), key, drift)
            return y.reshape(P, 2), steps
    else:
        def drift(t, y, mlp):
            return jax.grad(mlp)(y) @ JRt

        @eqx.filter_jit
        def run(mlp, x0s, key):
            keys = jax.random.split(key, P)
            return jax.vmap(lambda y0, k: solve(mlp, y0, k, drift))(x0s, keys)

    return lambda: run(mlp, x0s, key)


def run_torch(weights: Path, P, n, dt, threads, timeout, omp_wait) -> dict:
    if not PEERS_PYTHON.exists():
        return {"status": "not run (peers venv missing)"}
    cmd = [str(PEERS_PYTHON), str(PEER_SCRIPT), "--weights", str(weights), "--paths", str(P),
           "--steps", str(n), "--dt", str(dt), "--repeats", "1", "--threads", str(threads)]
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    if omp_wait:
        env["OMP_WAIT_POLICY"] = omp_wait
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"status": f"not run (timed out after {timeout} s)"}
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or ["?"]
        return {"status": f"failed: {tail[0]}"}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["status"] = "ok"
    return out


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


# ---------------------------------------------------------------- agents ring
def ring_scan_runner(N, P, n, dt, key, alpha=1.0, beta=0.5, sigma=0.1):
    """The agents-ring SDE written directly on ``(P, N)`` arrays."""
    x0 = jnp.broadcast_to(agents_ring_initial(N), (P, 2 * N))

    @eqx.filter_jit
    def run(x, key):
        sq = jnp.sqrt(jnp.asarray(dt, x.dtype))

        def step(x, k):
            Q, p = x[:, :N], x[:, N:]
            dW = sq * jax.random.normal(jax.random.fold_in(key, k), (P, N), x.dtype)
            p_next, p_prev = jnp.roll(p, -1, 1), jnp.roll(p, 1, 1)
            dQ = (p_next - p) * dt
            dp = (alpha**2 * (Q - jnp.roll(Q, 1, 1)) + beta * (p_next - 2 * p + p_prev)) * dt
            return jnp.concatenate([Q + dQ, p + dp + sigma * dW], 1), None

        return lax.scan(step, x, jnp.arange(n))[0]

    return lambda: run(x0, key)


def ring_phs_scan_runner(sys_, N, P, n, dt, key):
    """A hand-written ``lax.scan`` over sphnn's own Euler–Maruyama step of the
    ``agents_ring`` PHS (``vmap`` of ``sys.drift`` and ``sys.noise_increment``,
    no NaN check): separates the cost of the driver loop from the cost of the
    system's operator formulation."""
    x0 = jnp.broadcast_to(agents_ring_initial(N), (P, 2 * N))

    @eqx.filter_jit
    def run(sys_, x, key):
        sq = jnp.sqrt(jnp.asarray(dt, x.dtype))
        em = jax.vmap(lambda xi, dwi: xi + sys_.drift(0.0, xi) * dt
                      + sys_.noise_increment(0.0, xi, dwi))

        def step(x, k):
            dW = sq * jax.random.normal(jax.random.fold_in(key, k), (P, N), x.dtype)
            return em(x, dW), None

        return lax.scan(step, x, jnp.arange(n))[0]

    return lambda: run(sys_, x0, key)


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
    for impl in ("sphnn", "scan", "scan_phs"):
        rs = sorted((r for r in main if r["impl"] == impl), key=lambda r: r["N"])
        for a_, b_ in zip(rs[:-1], rs[1:], strict=True):
            growth[f"{impl}: t({b_['N']})/t({a_['N']}) (×{b_['N'] // a_['N']} in N)"] = (
                b_["us_per_path_step"] / a_["us_per_path_step"],
                b_["us_per_path_step_cpu"] / a_["us_per_path_step_cpu"])
    by = {(r["impl"], r["N"], r["paths"]): r for r in rows}
    for N in args.ring_sizes:
        sp = by.get(("sphnn", N, P))
        for ref in ("scan", "scan_phs"):
            rf = by.get((ref, N, P))
            if sp and rf:
                growth[f"sphnn/{ref} throughput at N={N}"] = (
                    rf["us_per_path_step"] / sp["us_per_path_step"],
                    rf["us_per_path_step_cpu"] / sp["us_per_path_step_cpu"])
    return {"config": {"paths": P, "steps": n, "ref_steps": n_ref, "dt": dt, "save_every": n,
                       "keep_increments": False, "rounds": args.ring_rounds,
                       "small_paths": args.ring_small_paths,
                       "dtype": "float32", "params": "alpha=1, beta=0.5, sigma=0.1"},
            "rows": rows, "growth": growth}


# -------------------------------------------------------------------- report
NOTES = [
    "Notes.",
    "",
    "- *Rows.* The hand-written scan draws exactly sphnn's increments "
    "(`normal(fold_in(key, k))`), so it measures the cost of `simulate`'s driver (the "
    "nested save-interval scan, the per-path NaN check, the increment sums, the Python "
    "around it) and nothing else. Diffrax runs forward-only (`ForwardMode`; its default "
    "`RecursiveCheckpointAdjoint` refuses `UnsafeBrownianPath`). `UnsafeBrownianPath` draws "
    "a fresh increment per step like sphnn; `VirtualBrownianTree` is the Brownian motion "
    "Diffrax recommends (queries at any time, the same path at every step size), at "
    "~log₂(T/tol) tree levels per step. torchsde's idiomatic configuration is the "
    "`torchsde` row (autograd ∇H, its `BrownianInterval`); the other PyTorch rows remove "
    "one cost at a time.",
    "- *Wall vs CPU time.* When other jobs share the 2 cores, wall times vary by up to 2× "
    "between rounds; the per-round ratio (both runs of a pair in the same round) and the "
    "process CPU time (summed over threads: work, not latency) are then the load-robust "
    "measures, and the verdicts use them. Each part records the machine and load it ran "
    "under; `--skip-mlp` / `--skip-ring` rerun one part and keep the other from the JSON.",
    "- *Diffrax.* One Diffrax solve of the stacked (2P,) state with `UnsafeBrownianPath` is as "
    "fast as the scan here, within the 10 % our design allows; the usual idiom, `vmap` of "
    "`diffeqsolve` "
    "over paths, costs ~40 % more time per step, and `VirtualBrownianTree` 4–10×. "
    "`UnsafeBrownianPath` works only with `ForwardMode`/`DirectAdjoint` (no "
    "`RecursiveCheckpointAdjoint`), and Diffrax does not return the increments it drew "
    "(needed for `traj.dW` and the energy ledger) nor a per-path NaN/convergence report.",
    "- *PyTorch threads.* With its default `OMP_WAIT_POLICY`, PyTorch's OpenMP workers spin at "
    "every barrier; on the loaded machine that made the same runs 10–50× slower (26–157 s "
    "instead of ~2 s). The benchmark runs torch with `OMP_WAIT_POLICY=PASSIVE`, its best "
    "setting here.",
    "- *`keep_increments=True`.* `simulate` used to stack every increment of a save interval "
    "(`(save_every, P, M)` floats) and sum afterwards: 1 GB of temporaries for "
    "agents_ring(10³) with 256 paths and save_every=1000, 10 GB at N = 10⁴. It now sums "
    "increments (and implicit schemes' balance terms) in the scan carry, O(P·M) memory; the "
    "results are the same up to the order of the float additions.",
    "- *agents_ring.* `simulate` runs agents_ring at the speed of a plain scan over the same "
    "PHS step; the hand-written scan is ~2× faster: it keeps Q and p as separate "
    "(P, N) arrays and writes the whole step as one expression, while a PHS works on the "
    "flat state z = (Q, p): the autodiff gradient of H, then J, R and Σ as operators that "
    "slice z and reassemble a 2N vector, each a pass over memory. That is the system's "
    "formulation, not the driver loop. Writing the zero blocks of `Σw = [0; σw]` and "
    "`R` with `jnp.pad` or `.at[N:].set` instead of `concatenate` changed nothing "
    "measurable (measured separately, N = 10³: 23.8 / 24.6 / 23.9 ns per path-step and "
    "agent).",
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
    names = {"sphnn": "`sphnn.simulate`", "scan": "hand-written scan",
             "scan_phs": "scan of the PHS step"}
    order = {"sphnn": 0, "scan_phs": 1, "scan": 2}
    for r in sorted(rows, key=lambda r: (r["N"], -r["paths"], order[r["impl"]])):
        lines.append(f"| {r['N']} | {r['paths']} | {names[r['impl']]} | {r['best_s']:.2f} | "
                     f"{r['us_per_path_step']:.2f} | {r['ns_per_path_step_per_agent']:.1f} | "
                     f"{r['ns_per_path_step_per_agent_cpu']:.1f} | {r['compile_s']:.2f} |")
    lines += ["", "Growth of the time per path-step, wall (CPU), and throughput ratios:", ""]
    lines += [f"- {k}: {v[0]:.2f} ({v[1]:.2f})" for k, v in growth.items()]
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
    if res.get("notes"):
        lines += ["", *res["notes"]]
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description="sphnn simulation throughput (issue 2)")
    p.add_argument("--paths", type=int, default=4096)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--dt", type=float, default=0.01)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--slow-rounds", type=int, default=3,
                   help="rounds for the slow VirtualBrownianTree rows")
    p.add_argument("--ring-sizes", type=int, nargs="+", default=[100, 1000, 10000])
    p.add_argument("--ring-paths", type=int, default=256)
    p.add_argument("--ring-steps", type=int, default=1000)
    p.add_argument("--ring-rounds", type=int, default=3)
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
        res["notes"] = NOTES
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
    res = {"machine": machine, "notes": []}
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
    res["notes"] = NOTES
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
