"""Cost per step of the constrained (DAE) collocation schemes against the same
scheme on the explicit reduction (issue 17).

Systems (float64, additive Johnson–Nyquist noise at ``k_B T = 0.2``):

* ``series_rlc``: netlist form, 2 states + 7 multipliers; reduction: the
  two-state SPHS;
* ``rc_ladder(N)``, N = 10 and 30: N states + 4N multipliers (capacitor
  currents, node potentials incl. the resistors' internal noise nodes, noise
  source currents); reduction: N states;
* ``cartesian_pendulum`` (index 2: no reduction exists; absolute cost only).

For each, ``--paths`` paths × ``--steps`` steps (``dt = 0.01``, every step's
balance summed, ``save_every = steps``) with ``constrained_midpoint`` /
``constrained_gauss2`` on the DAE and ``midpoint`` / ``gauss2`` on the
reduction, plus ``heun`` on the reduction (the cheapest Stratonovich scheme:
the best peer for speed when exact balances are not needed). Wall time of
``sphnn.simulate`` after one compiling call, best of ``--rounds`` interleaved
rounds; reported as µs per path-step and as the ratio to the reduction's same
scheme, with the maximum path difference between the two (solver tolerance).

Results go to ``benchmarks/results/constrained.json`` and the section
"## Constrained systems" of ``docs/benchmarks.md``.

    .venv/bin/python benchmarks/bench_constrained.py            # full run
    .venv/bin/python benchmarks/bench_constrained.py --quick    # smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp

import sphnn
from benchmark_doc import cpu_name, write_section
from sphnn.systems import cartesian_pendulum, cartesian_pendulum_initial, rc_ladder, series_rlc

jax.config.update("jax_enable_x64", True)

HERE = Path(__file__).resolve().parent
SECTION = "## Constrained systems"
PAIRS = (("constrained_midpoint", "midpoint"), ("constrained_gauss2", "gauss2"))


def cases():
    yield "series_rlc", series_rlc(R=0.5, L=2.0, C=0.3, temperature=0.2), jnp.array([0.3, -0.2])
    for N in (10, 30):
        yield f"rc_ladder({N})", rc_ladder(N, R=0.1, temperature=0.2), jnp.full((N,), 0.1)
    yield ("cartesian_pendulum", cartesian_pendulum(damping=0.1, sigma=0.3),
           cartesian_pendulum_initial(angle=1.0))


def timed(sys, x0, scheme, paths, steps, rounds, key):
    run = lambda: sphnn.simulate(sys, x0, steps * 0.01, 0.01, key=key, n_paths=paths,
                                 scheme=scheme, save_every=steps)
    t0 = time.perf_counter()
    traj = run()
    jax.block_until_ready(traj.x)
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        jax.block_until_ready(run().x)
        best = min(best, time.perf_counter() - t0)
    return traj, first, best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=64)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-doc", action="store_true", help="do not touch docs/benchmarks.md")
    args = ap.parse_args()
    if args.quick:
        args.paths, args.steps, args.rounds = 16, 20, 1
    key = jax.random.key(0)
    load = os.getloadavg()[0]
    rows = []
    for name, dae, x0 in cases():
        reduced = dae.reduce() if dae.index() == 1 else None
        entry = {"system": name, "n": dae.state_dim, "k": dae.multiplier_dim, "schemes": {}}
        for cons, plain in PAIRS:
            traj, first, best = timed(dae, x0, cons, args.paths, args.steps, args.rounds, key)
            rec = {"us_per_path_step": 1e6 * best / (args.paths * args.steps),
                   "compile_s": first - best}
            if reduced is not None:
                tr, f2, b2 = timed(reduced, x0, plain, args.paths, args.steps, args.rounds, key)
                rec.update(reduced_scheme=plain,
                           reduced_us_per_path_step=1e6 * b2 / (args.paths * args.steps),
                           ratio=best / b2,
                           max_path_difference=float(jnp.max(jnp.abs(traj.x - tr.x))))
            entry["schemes"][cons] = rec
            print(name, cons, {k: (round(v, 4) if isinstance(v, float) else v)
                               for k, v in rec.items()}, flush=True)
        if reduced is not None:
            _, _, bh = timed(reduced, x0, "heun", args.paths, args.steps, args.rounds, key)
            entry["heun_reduced_us_per_path_step"] = 1e6 * bh / (args.paths * args.steps)
        rows.append(entry)
    meta = {"paths": args.paths, "steps": args.steps, "rounds": args.rounds, "dt": 0.01,
            "cpu": cpu_name(), "cores": os.cpu_count(), "load_average_at_start": load,
            "machine": platform.machine(), "quick": args.quick, "jax": jax.__version__}
    out = HERE / "results" / ("constrained_quick.json" if args.quick else "constrained.json")
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"meta": meta, "results": rows}, indent=2) + "\n")
    print(f"wrote {out}")
    if not args.quick and not args.no_doc:
        write_section(SECTION, _section(meta, rows))


def _section(meta, rows) -> str:
    lines = [
        SECTION, "",
        f"Constrained (DAE) collocation against the same scheme on the explicit reduction "
        f"(`benchmarks/bench_constrained.py`): {meta['paths']} paths × {meta['steps']} steps, "
        f"dt = 0.01, float64, {meta['cores']} CPU cores ({meta['cpu']}), load average at start "
        f"{meta['load_average_at_start']:.1f}; wall time of `simulate` after compilation, best "
        f"of {meta['rounds']} rounds. µs per path-step; *ratio*: constrained / reduced, same "
        "scheme; *Δx*: max path difference between the two (same Brownian increments).", "",
        "| system | n + k | scheme | µs/path-step | reduced (same scheme) | ratio | Δx | "
        "heun on reduced |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for cons, rec in r["schemes"].items():
            red = rec.get("reduced_us_per_path_step")
            lines.append(
                f"| {r['system']} | {r['n']} + {r['k']} | {cons} | "
                f"{rec['us_per_path_step']:.2f} | "
                + (f"{red:.2f} | {rec['ratio']:.1f}× | {rec['max_path_difference']:.1e} | "
                   f"{r['heun_reduced_us_per_path_step']:.2f} |" if red is not None
                   else "— (index 2) | — | — | — |"))
    ratios = [rec["ratio"] for r in rows for rec in r["schemes"].values() if "ratio" in rec]
    lines += ["", f"Reading: the constrained form solves for the multipliers at every stage "
              f"(an s(n + k) Newton system instead of s·n), which costs {min(ratios):.1f}–"
              f"{max(ratios):.1f}× the same scheme on the reduced system here, for the same "
              "paths to solver tolerance. Where the DAE is index 1 and the reduction exists "
              "without feedthrough, simulate `.reduce()`; the constrained schemes are for what "
              "has no explicit form (index-2 constraints such as the Cartesian pendulum's rod, "
              "parallel storage, feedthrough) or when the multipliers (node potentials, "
              "tensions) are wanted."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
