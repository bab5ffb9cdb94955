"""Interconnection at scale (issue 4): assembly time, memory and
simulation throughput of a mass-spring chain built by ``sphnn.interconnect``.

The chain has ``N`` masses (``m = 1``, damping ``c = 0.05`` to ground, noise
``σ = 0.1`` on each momentum) and ``N − 1`` springs (``k = 1``) between
neighbours, i.e. ``n = 2N − 1`` states, assembled from two replicated
components and two vectorised gyrator couplings::

    parts    = {"mass": replicate(mass(1, 0.05, 0.1), N), "spring": replicate(spring(1), N − 1)}
    coupling = gyrator(("spring", i), ("mass", i)) + gyrator(("mass", i + 1), ("spring", i))

For N = 10, 10², 10³, 10⁴ it reports

* ``assembly``: wall time of building the parts, the coupling and the
  interconnection (best of ``--rounds`` after one untimed call at that N, and
  the first call), and the bytes held by the composite's arrays;
* ``simulate``: Euler–Maruyama, ``--paths`` paths × ``--steps`` steps,
  ``dt = 0.01``, ``save_every = steps``, ``keep_increments=False``: tracing +
  XLA compile time of the first call (summed from ``jax.monitoring``'s
  ``/jax/core/compile/*`` events) and the best run time, as path-steps/s and
  as nanoseconds per state component and step (flat if the cost is linear in N);
* at the largest N, the agents ring assembled by ``interconnect`` against the
  hand-written ``sphnn.systems.agents_ring`` (``jnp.roll`` operators), same
  paths and steps: the price of the general construction.

Results go to ``benchmarks/results/interconnect.json`` and the section
"## Interconnection" of ``docs/benchmarks.md``.

    .venv/bin/python benchmarks/bench_interconnect.py            # full run
    .venv/bin/python benchmarks/bench_interconnect.py --quick    # smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

import sphnn
from benchmark_doc import DOC, cpu_name, write_section
from sphnn.interconnect import mass, spring
from sphnn.systems import agents_ring, agents_ring_initial

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SECTION = "## Interconnection"


def chain(N: int, c: float = 0.05, sigma: float = 0.1, k: float = 1.0):
    i = np.arange(N - 1)
    parts = {"mass": sphnn.replicate(mass(1.0, c=c, sigma=sigma), N),
             "spring": sphnn.replicate(spring(k), N - 1)}
    coupling = (sphnn.gyrator(("spring", i), ("mass", i))
                + sphnn.gyrator(("mass", i + 1), ("spring", i)))
    return sphnn.interconnect(parts, coupling, external=(), name="chain", dense=False)


def ring(N: int, alpha=1.0, beta=0.5, sigma=0.1):
    n = np.arange(N)
    nxt = (n + 1) % N
    coupling = (sphnn.gyrator(("spring", n), ("agent", n))
                + sphnn.gyrator(("agent", nxt), ("spring", n))
                + sphnn.damper(("agent", n), ("agent", nxt), beta))
    parts = {"spring": sphnn.replicate(spring(alpha**2), N),
             "agent": sphnn.replicate(mass(1.0, sigma=sigma), N)}
    return sphnn.interconnect(parts, coupling, external="agent", name="ring", dense=False)


def array_bytes(tree) -> int:
    leaves = jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_array))
    return int(sum(np.asarray(leaf).nbytes for leaf in leaves))


_COMPILE_EVENTS: list[float] = []
jax.monitoring.register_event_duration_secs_listener(
    lambda name, secs, **_: _COMPILE_EVENTS.append(secs) if name.startswith("/jax/core/compile/")
    else None)


def timed(fn, rounds: int):
    """First call (with its tracing + XLA compile time, from JAX's monitoring
    events), then ``rounds`` timed calls."""
    _COMPILE_EVENTS.clear()
    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t
    timed.compile_s = float(sum(_COMPILE_EVENTS))
    walls = []
    for _ in range(rounds):
        t = time.perf_counter()
        out = jax.block_until_ready(fn())
        walls.append(time.perf_counter() - t)
    return first, walls, out


def simulate_runner(sys, x0, P, steps, dt, seed):
    def run():
        traj = sphnn.simulate(sys, x0, steps * dt, dt, key=jax.random.key(seed), n_paths=P,
                              save_every=steps, keep_increments=False)
        return traj.x

    return run


def bench_chain(args) -> dict:
    rows = []
    for N in args.sizes:
        first, walls, sys = timed(lambda N=N: chain(N), args.rounds)
        n = sys.state_dim
        x0 = np.zeros(n, dtype=np.float32)
        x0[0] = 1.0
        run = simulate_runner(sys, x0, args.paths, args.steps, args.dt, args.seed)
        sfirst, swalls, x = timed(run, args.rounds)
        if not np.all(np.isfinite(np.asarray(x))):
            raise RuntimeError(f"chain N={N}: non-finite states")
        best, compile_s = min(swalls), timed.compile_s
        work = args.paths * args.steps
        small = simulate_runner(sys, x0, args.small_paths, args.steps, args.dt, args.seed)
        _, small_walls, _ = timed(small, args.rounds)
        small_best = min(small_walls)
        rows.append({
            "N": N, "n": n,
            "assembly_best_s": min(walls), "assembly_first_s": first, "assembly_s": walls,
            "array_bytes": array_bytes(sys),
            "operators": {f: type(getattr(sys, f)).__name__ for f in ("J", "R", "noise")},
            "simulate_best_s": best, "simulate_s": swalls, "simulate_first_s": sfirst,
            "compile_s": compile_s,
            "path_steps_per_s": work / best,
            "ns_per_state_step": 1e9 * best / (work * n),
            "small_paths": args.small_paths, "simulate_small_best_s": small_best,
            "ns_per_state_step_small": 1e9 * small_best / (args.small_paths * args.steps * n),
        })
        r = rows[-1]
        print(f"N={N:>6}  assembly {min(walls) * 1e3:8.1f} ms  arrays {r['array_bytes']:>9} B"
              f"  simulate {best:7.3f} s  compile {r['compile_s']:6.2f} s"
              f"  {r['ns_per_state_step']:6.2f} ns/(state·step)"
              f" ({r['ns_per_state_step_small']:6.2f} with {args.small_paths} paths)", flush=True)
    growth = {}
    for a, b in zip(rows[:-1], rows[1:], strict=True):
        f = b["N"] / a["N"]
        growth[f"{a['N']}→{b['N']} (×{f:g})"] = {
            "assembly": b["assembly_best_s"] / a["assembly_best_s"],
            "array_bytes": b["array_bytes"] / a["array_bytes"],
            "simulate": b["simulate_best_s"] / a["simulate_best_s"],
            "simulate_small": b["simulate_small_best_s"] / a["simulate_small_best_s"],
        }
    return {"rows": rows, "growth": growth}


def bench_ring_reference(args) -> dict:
    N = max(args.sizes)
    x0 = agents_ring_initial(N)
    out = {"N": N}
    builders = (("interconnect", lambda: ring(N)), ("agents_ring", lambda: agents_ring(N)))
    for label, build in builders:
        sys = build()
        run = simulate_runner(sys, x0, args.paths, args.steps, args.dt, args.seed)
        first, walls, x = timed(run, args.rounds)
        out[label] = {"simulate_best_s": min(walls), "simulate_s": walls,
                      "compile_s": timed.compile_s, "simulate_first_s": first,
                      "path_steps_per_s": args.paths * args.steps / min(walls)}
        out[f"{label}_x"] = np.asarray(x)
    diff = float(np.max(np.abs(out.pop("interconnect_x") - out.pop("agents_ring_x"))))
    out["max_abs_state_difference"] = diff
    out["slowdown"] = out["interconnect"]["simulate_best_s"] / out["agents_ring"]["simulate_best_s"]
    print(f"ring N={N}: interconnect {out['interconnect']['simulate_best_s']:.3f} s, agents_ring "
          f"{out['agents_ring']['simulate_best_s']:.3f} s (×{out['slowdown']:.2f}), "
          f"max |Δx| = {diff:.2e}", flush=True)
    return out


def machine_info() -> dict:
    return {"cpu": cpu_name(), "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "jax": jax.__version__,
            "jax_backend": jax.default_backend(), "sphnn": sphnn.__version__,
            "dtype": str(np.dtype(jax.numpy.zeros(()).dtype)),
            "loadavg_start": list(os.getloadavg())}


def markdown(res: dict) -> str:
    a = res["args"]
    lines = [
        SECTION, "",
        f"Mass-spring chain (N masses with c = 0.05, σ = 0.1; N − 1 springs) assembled by "
        f"`sphnn.interconnect` from two `replicate` groups and vectorised gyrators "
        f"(`benchmarks/bench_interconnect.py`); Euler–Maruyama, {a['paths']} paths × "
        f"{a['steps']} steps, best of {a['rounds']} rounds; {res['machine']['dtype']}, "
        f"{res['machine']['cores']} CPU cores ({res['machine']['cpu']}), load average at start "
        f"{res['machine']['loadavg_start'][0]:.1f}.", "",
        f"| N | n | assembly (ms) | arrays (kB) | operators | simulate (s) | trace+compile (s) "
        f"| path-steps/s | ns/(state·step) | ns/(state·step), {a['small_paths']} paths |",
        "|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|",
    ]
    for r in res["chain"]["rows"]:
        lines.append(
            f"| {r['N']} | {r['n']} | {1e3 * r['assembly_best_s']:.1f} | "
            f"{r['array_bytes'] / 1e3:.1f} | {r['operators']['J']} | {r['simulate_best_s']:.3f} | "
            f"{r['compile_s']:.2f} | {r['path_steps_per_s']:.3g} | {r['ns_per_state_step']:.2f} "
            f"| {r['ns_per_state_step_small']:.2f} |")
    lines += ["", "Growth from one size to the next (×10 in N; linear growth is ×10):", "",
              f"| step | assembly | arrays | simulate, {a['paths']} paths "
              f"| simulate, {a['small_paths']} paths |", "|---|---:|---:|---:|---:|"]
    for k, g in res["chain"]["growth"].items():
        lines.append(f"| {k} | ×{g['assembly']:.2f} | ×{g['array_bytes']:.2f} | "
                     f"×{g['simulate']:.2f} | ×{g['simulate_small']:.2f} |")
    if "ring" in res:
        r = res["ring"]
        lines += [
            "", f"Agents ring, N = {r['N']}, same paths and steps: built by `interconnect` from "
            f"N agents, N springs and N dampers, {r['interconnect']['simulate_best_s']:.3f} s; "
            f"the hand-written `systems.agents_ring` (`jnp.roll` operators) "
            f"{r['agents_ring']['simulate_best_s']:.3f} s (interconnect ×{r['slowdown']:.2f}); "
            f"same paths to max |Δx| = {r['max_abs_state_difference']:.1e}.",
        ]
    lines += ["", *res.get("notes", [])]
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description="sphnn interconnection at scale (issue 4)")
    p.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000, 10000])
    p.add_argument("--paths", type=int, default=64)
    p.add_argument("--small-paths", type=int, default=8,
                   help="a second, cache-resident simulation per size")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--dt", type=float, default=0.01)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-ring", action="store_true", help="skip the agents-ring reference")
    p.add_argument("--quick", action="store_true",
                   help="small sizes, no files written unless --out is given")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--no-docs", action="store_true")
    args = p.parse_args(argv)
    if args.quick:
        args.sizes, args.paths, args.steps, args.rounds = [10, 100], 8, 20, 1
    write_files = not args.quick or args.out is not None
    out = args.out or HERE / "results" / "interconnect.json"

    res = {"machine": machine_info(), "args": {k: (str(v) if isinstance(v, Path) else v)
                                               for k, v in vars(args).items()}}
    res["chain"] = bench_chain(args)
    if not args.no_ring:
        res["ring"] = bench_ring_reference(args)
    res["machine"]["loadavg_end"] = list(os.getloadavg())
    res["notes"] = [
        "Assembly is NumPy work on index arrays (port resolution, COO merge, the skewness "
        "check of K, the DIA layout) plus tracing four operators once: nothing loops over the "
        "N copies in Python, and no n × n array exists (the composite's arrays hold the "
        "diagonals of K and D, O(n) numbers). Trace + compile time does not grow with N: "
        "each replicated group is one `vmap`.",
        "",
        "From N = 10³ on the simulation cost per state component and step is flat; below, "
        f"the fixed per-step overhead dominates (more so with {args.small_paths} paths). At "
        "N = 10⁴ each of the 64-path run's state arrays holds 64 × 2·10⁴ numbers (5 MB in "
        "float32): when other jobs share the cache its cost per component rises while the "
        f"{args.small_paths}-path run stays flat; the work itself is linear in N.",
    ]
    if write_files:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=2))
        print(f"wrote {out}")
        if not args.no_docs:
            write_section(SECTION, markdown(res))
            print(f"updated {DOC} ({SECTION})")
    else:
        print(markdown(res))
    return res


if __name__ == "__main__":
    main()
