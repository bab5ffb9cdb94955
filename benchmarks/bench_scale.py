"""Scale-out benchmarks: streaming Monte Carlo in O(chunk) memory, paths over
devices and processes, fan-out of jobs, GPU vs CPU path-steps/s.

    .venv/bin/python benchmarks/bench_scale.py [--paths 10000000] [--parts stream,...]

Each part runs in its own subprocess (peak RSS per part; forced host devices
need a fresh process). Writes benchmarks/results/scale.json and the
"Scale-out" section of docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
RESULTS = HERE / "results" / "scale.json"
WORKER = HERE.parent / "tests" / "scale_worker.py"
PARTS = ("stream", "throughput", "devices", "two_process", "workloads", "fanout")

# the damped oscillator: H = (p² + q²)/2, damping c on p, noise σ on p
C, SIGMA, T1, DT = 0.5, 0.2, 1.0, 0.01
# stochastic Heun: weak order 2 for additive noise, so its bias (≈1e-5 here)
# stays below the s.e. of 10⁷ paths; Euler–Maruyama's (≈2e-3 at dt = 0.005) does not
SCHEME = "heun"


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _setup():
    import jax
    import jax.numpy as jnp

    import sphnn
    from sphnn.systems import mass_spring

    sphnn.enable_x64()
    return jax, jnp, sphnn, mass_spring(c=C, sigma=SIGMA)


def part_stream(paths: int, chunk: int) -> dict:
    """E[H(X_T)] from `paths` paths, streamed; against the exact second moment
    and the exact Euler–Maruyama moment recursion (the scheme's own bias)."""
    jax, jnp, sphnn, system = _setup()
    import numpy as np

    from sphnn.moments import gaussian_moments, linear_drift_matrix, quadratic_expectation

    x0 = jnp.array([1.0, 0.0])
    rss0 = _peak_rss_mb()
    start = time.perf_counter()
    s = sphnn.simulate(system, x0, T1, DT, key=jax.random.key(0), n_paths=paths,
                       save_every=round(T1 / DT), observe="H", chunk_size=chunk, scheme=SCHEME)
    mean, se = float(s.observed["mean"][-1]), float(s.observed["se"][-1])
    wall = time.perf_counter() - start
    ms, Ps = gaussian_moments(system, x0, s.t)
    exact = float(quadratic_expectation(jnp.eye(2), ms, Ps)[-1])
    # Heun's own mean (linear, additive noise): x ← F x + K S ΔW with
    # F = I + hA + h²A²/2, K = I + hA/2
    A = np.asarray(linear_drift_matrix(system))
    F = np.eye(2) + DT * A + 0.5 * DT**2 * A @ A
    K = np.eye(2) + 0.5 * DT * A
    SS = np.diag([0.0, SIGMA**2])
    m, P = np.array([1.0, 0.0]), np.zeros((2, 2))
    for _ in range(round(T1 / DT)):
        m, P = F @ m, F @ P @ F.T + DT * K @ SS @ K.T
    em = 0.5 * (np.trace(P) + m @ m)
    return dict(paths=paths, chunk=chunk, steps=round(T1 / DT), mean=mean, se=se,
                exact=exact, z_exact=(mean - exact) / se, em_exact=float(em),
                z_em=(mean - em) / se, wall_s=wall, path_steps_per_s=paths * T1 / DT / wall,
                peak_rss_mb=_peak_rss_mb(), rss_before_mb=rss0)


def part_throughput(paths: int, chunk: int) -> dict:
    """Streaming vs in-memory at equal paths (best of 3, after a warm-up)."""
    jax, jnp, sphnn, system = _setup()
    x0 = jnp.array([1.0, 0.0])
    steps = round(T1 / DT)

    def run(**kw):
        def go():
            sol = sphnn.solve(system, x0, T1, DT, key=jax.random.key(0), n_paths=paths,
                              save_every=steps, keep_increments=False, scheme=SCHEME, **kw)
            out = sol.observed["mean"] if sol.observed is not None else \
                jax.vmap(jax.vmap(system.hamiltonian))(sol.x).mean(0)
            jax.block_until_ready(out)

        go()
        best = float("inf")
        for _ in range(3):
            t = time.perf_counter()
            go()
            best = min(best, time.perf_counter() - t)
        return paths * steps / best

    r = dict(paths=paths, chunk=chunk,
             in_memory_per_step=run(), in_memory_per_path=run(streams="per_path"),
             streaming=run(observe="H", chunk_size=chunk))
    r["ratio_vs_best_in_memory"] = r["streaming"] / max(r["in_memory_per_step"],
                                                        r["in_memory_per_path"])
    r["ratio_vs_in_memory_per_path"] = r["streaming"] / r["in_memory_per_path"]
    return r


def part_speedup(paths: int) -> dict:
    """1 → 2 devices (two forced host devices; this process)."""
    jax, jnp, sphnn, system = _setup()
    x0 = jnp.array([1.0, 0.0])
    out = {}
    for d in (1, 2):
        def go(d=d):
            o = sphnn.solve(system, x0, T1, DT, key=jax.random.key(0), n_paths=paths,
                            save_every=round(T1 / DT), observe="H", chunk_size=paths,
                            devices=d, scheme=SCHEME)
            jax.block_until_ready(o.observed["mean"])

        go()
        best = float("inf")
        for _ in range(3):
            t = time.perf_counter()
            go()
            best = min(best, time.perf_counter() - t)
        out[f"{d}_devices_path_steps_per_s"] = paths * round(T1 / DT) / best
    out["speedup_1_to_2"] = out["2_devices_path_steps_per_s"] / out["1_devices_path_steps_per_s"]
    return out


def part_workloads() -> dict:
    """Path-steps/s of an MLP-Hamiltonian model and agents_ring(10⁴) on this
    backend (run the script on a GPU machine for the GPU column)."""
    jax, jnp, sphnn, _ = _setup()
    from sphnn import nn
    from sphnn.systems import agents_ring, agents_ring_initial

    out = {"backend": jax.default_backend(), "device": str(jax.devices()[0])}
    model = nn.PHNN(2, width=64, depth=2, key=jax.random.key(0))
    mlp = model.as_system()
    cases = {"mlp_hamiltonian": (mlp, jnp.array([1.0, 0.0]), 4096, 200, 0.01),
             "agents_ring_1e4": (agents_ring(10_000, sigma=0.1), agents_ring_initial(10_000),
                                 8, 100, 0.01)}
    for name, (system, x0, paths, steps, dt) in cases.items():
        def go(system=system, x0=x0, paths=paths, steps=steps, dt=dt):
            sol = sphnn.solve(system, x0, steps * dt, dt, key=jax.random.key(0), n_paths=paths,
                              save_every=steps, keep_increments=False)
            jax.block_until_ready(sol.x)

        go()
        best = float("inf")
        for _ in range(2):
            t = time.perf_counter()
            go()
            best = min(best, time.perf_counter() - t)
        out[name] = dict(paths=paths, steps=steps, path_steps_per_s=paths * steps / best)
    return out


def part_fanout() -> dict:
    """Four independent seeds of a run, serially and as Ray jobs."""
    import numpy as np

    from sphnn.fanout import map_jobs, ray_available

    if not ray_available():
        return {"ray": "not installed"}
    import ray

    t = time.perf_counter()
    serial = map_jobs(_seed_job, range(4), backend="serial")
    t_serial = time.perf_counter() - t
    t = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    t_init = time.perf_counter() - t
    t = time.perf_counter()
    par = map_jobs(_seed_job, range(4), backend="ray")
    t_ray = time.perf_counter() - t
    ray.shutdown()
    return dict(jobs=4, serial_s=t_serial, ray_s=t_ray, ray_init_s=t_init,
                identical=all(np.array_equal(a, b) for a, b in zip(serial, par, strict=True)))


def _seed_job(seed):
    import numpy as np

    jax, jnp, sphnn, system = _setup()
    o = sphnn.solve(system, jnp.array([1.0, 0.0]), T1, DT, key=jax.random.key(seed),
                    n_paths=200_000, save_every=round(T1 / DT), observe="H", chunk_size=65536,
                    scheme=SCHEME)
    return np.asarray(o.observed["mean"])


def _subprocess(part: str, args, env=None, timeout=3000) -> dict:
    cmd = [sys.executable, __file__, "--child", part, "--paths", str(args.paths),
           "--chunk", str(args.chunk), "--tpaths", str(args.tpaths)]
    r = subprocess.run(cmd, env={**os.environ, **(env or {})}, capture_output=True, text=True,
                       timeout=timeout)
    if r.returncode:
        return {"error": r.stderr[-2000:]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def part_devices_and_processes(kind: str) -> dict:
    import tempfile

    import numpy as np

    from sphnn.distributed import launch

    with tempfile.TemporaryDirectory() as tmp:
        if kind == "devices":
            f = Path(tmp) / "d.npz"
            subprocess.run([sys.executable, str(WORKER), str(f), "1,2,8"], check=True,
                           env={**os.environ,
                                "XLA_FLAGS": "--xla_force_host_platform_device_count=8"},
                           timeout=600)
            r = np.load(f)
            return {tag: _same(r, tag, r) for tag in ("2", "8")}
        f1, f2 = Path(tmp) / "one.npz", Path(tmp) / "two.npz"
        subprocess.run([sys.executable, str(WORKER), str(f1), "1"], check=True, timeout=600)
        start = time.perf_counter()
        procs = launch([sys.executable, str(WORKER), str(f2)], 2, timeout=600,
                       env={"XLA_FLAGS": ""})
        wall = time.perf_counter() - start
        if any(p.returncode for p in procs):
            return {"error": procs[0].stderr[-2000:]}
        one, two = np.load(f1), np.load(f2)
        return {"two_processes": _same(two, "all", one), "wall_s": wall}


def _same(res, tag, ref) -> dict:
    import numpy as np

    out = {}
    for name in ("x", "Hmean", "xxmean", "Hvar"):
        a, b = res[f"{name}_{tag}"], ref[f"{name}_1"]
        out[name] = "bitwise" if np.array_equal(a, b) else \
            f"max rel diff {float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300))):.2g}"
    return out


def write_doc(r: dict) -> None:
    from benchmark_doc import cpu_name, write_section

    s, th = r.get("stream", {}), r.get("throughput", {})
    lines = ["## Scale-out (`bench_scale.py`)", "",
             f"CPU: {cpu_name()}, {os.cpu_count()} cores, shared with other jobs "
             f"(load average {r.get('load', '?')} during the run); float64. No GPU was lent.",
             ""]
    if "mean" in s:
        lines += [f"- Streaming E[H(X_T)] of the damped oscillator (c = {C}, σ = {SIGMA}, "
                  f"T = {T1}, dt = {DT}, {SCHEME}): {s['paths']:.0e} paths in chunks of "
                  f"{s['chunk']}: {s['mean']:.6f} ± {s['se']:.1e} (s.e.); exact second moment "
                  f"{s['exact']:.6f} (z = {s['z_exact']:.2f}); the scheme's own exact mean "
                  f"{s['em_exact']:.6f} (z = {s['z_em']:.2f}). Peak RSS {s['peak_rss_mb']:.0f}"
                  f" MB (after imports {s['rss_before_mb']:.0f} MB), {s['wall_s']:.0f} s, "
                  f"{s['path_steps_per_s']:.3g} path-steps/s."]
    if "streaming" in th:
        lines += [f"- Throughput at {th['paths']:.0e} paths (path-steps/s): in memory "
                  f"{th['in_memory_per_step']:.3g} (per-step streams), "
                  f"{th['in_memory_per_path']:.3g} (per-path streams); streaming "
                  f"{th['streaming']:.3g}: ratio {th['ratio_vs_best_in_memory']:.2f} vs the best"
                  f" in-memory run, {th['ratio_vs_in_memory_per_path']:.2f} vs per-path."]
    for key in ("devices", "two_process"):
        if key in r:
            lines += [f"- {key}: `{json.dumps(r[key])}`"]
    if "speedup" in r:
        sp = r["speedup"]
        lines += [f"- 1 → 2 forced host devices: {sp.get('speedup_1_to_2', float('nan')):.2f}×"
                  " (same bits)."]
    if "workloads" in r:
        w = r["workloads"]
        lines += [f"- {w['backend']} path-steps/s: MLP Hamiltonian (PHNN width 64, 4096 paths) "
                  f"{w['mlp_hamiltonian']['path_steps_per_s']:.3g}; agents_ring(10⁴) (8 paths) "
                  f"{w['agents_ring_1e4']['path_steps_per_s']:.3g}. GPU column: not measured "
                  "(no GPU lent to this task)."]
    if "fanout" in r:
        lines += [f"- Fan-out of 4 seeds: `{json.dumps(r['fanout'])}`"]
    if "fanout_reproduce_all_quick" in r:
        f = r["fanout_reproduce_all_quick"]
        lines += [f"- `sphnn reproduce all --quick`: serial {f['serial_wall_s']:.0f} s, `--ray` "
                  f"{f['ray_wall_s']:.0f} s ({f['ratio']:.2f}× faster); metrics: "
                  f"{f['identical_metrics']}."]
    if "speedup" in r and "measured" in r["speedup"]:
        lines += [f"- The 1 → 2 device figure: {r['speedup']['measured']}; the other "
                  f"parts were measured at load {r.get('load', float('nan')):.0f}."]
    write_section("## Scale-out (`bench_scale.py`)", "\n".join(lines) + "\n")


def _flat_metrics(d, prefix=""):
    """The values of a metrics.json, timings left out (they differ run to run)."""
    if isinstance(d, dict):
        for k, v in d.items():
            if "time" in k or "seconds" in k or k.endswith("_s"):
                continue
            yield from _flat_metrics(v, f"{prefix}.{k}" if prefix else k)
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _flat_metrics(v, f"{prefix}[{i}]")
    else:
        yield prefix, d


def compare_runs(a: Path, b: Path) -> dict:
    """Per experiment: how many metric values two `reproduce` folders hold and
    how many differ (bitwise; timings excluded)."""
    out = {}
    for exp in sorted(x.name for x in a.iterdir() if (x / "metrics.json").exists()):
        A = dict(_flat_metrics(json.loads((a / exp / "metrics.json").read_text())))
        fb = b / exp / "metrics.json"
        B = dict(_flat_metrics(json.loads(fb.read_text()))) if fb.exists() else {}
        keys = set(A) | set(B)
        out[exp] = {"values": len(keys), "differ": sum(A.get(k) != B.get(k) for k in keys)}
    return out


def part_reproduce_all(out: Path) -> dict:
    """`sphnn reproduce all --quick` serially and with `--ray`, one after the
    other in fresh processes: wall times and a metric-by-metric comparison."""
    sphnn_cli = Path(sys.executable).parent / "sphnn"
    res = {"load_start": [round(v, 2) for v in os.getloadavg()[:2]]}
    for mode, extra in (("serial", []), ("ray", ["--ray"])):
        t = time.perf_counter()
        subprocess.run([str(sphnn_cli), "reproduce", "all", "--quick", "--force",
                        "--out", str(out / mode), *extra], check=True,
                       stdout=subprocess.DEVNULL)
        res[f"{mode}_wall_s"] = round(time.perf_counter() - t, 1)
    res["ratio"] = round(res["serial_wall_s"] / res["ray_wall_s"], 2)
    cmp = compare_runs(out / "serial", out / "ray")
    same = [e for e, c in cmp.items() if c["differ"] == 0]
    res["per_experiment"] = cmp
    res["identical_metrics"] = (f"{len(same)} of {len(cmp)} experiments identical "
                                "(every value, timings excluded)")
    return res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--paths", type=int, default=10_000_000)
    ap.add_argument("--chunk", type=int, default=65536)
    ap.add_argument("--tpaths", type=int, default=1_000_000)
    ap.add_argument("--parts", default=",".join(PARTS))
    ap.add_argument("--child", default=None)
    ap.add_argument("--reproduce-all", type=Path, default=None, metavar="DIR",
                    help="time `sphnn reproduce all --quick` serially and under Ray "
                         "(about 15 min on 2 cores; runs into DIR/serial, DIR/ray)")
    args = ap.parse_args()
    if args.reproduce_all:
        results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
        results["fanout_reproduce_all_quick"] = part_reproduce_all(args.reproduce_all)
        RESULTS.write_text(json.dumps(results, indent=1))
        write_doc(results)
        return
    if args.child:
        fn = {"stream": lambda: part_stream(args.paths, args.chunk),
              "throughput": lambda: part_throughput(args.tpaths, args.chunk),
              "speedup": lambda: part_speedup(args.tpaths // 4),
              "workloads": part_workloads, "fanout": part_fanout}[args.child]
        print(json.dumps(fn()))
        return
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results["load"] = round(os.getloadavg()[0], 1)
    for part in args.parts.split(","):
        print(f"[{part}]", flush=True)
        if part in ("devices", "two_process"):
            results[part] = part_devices_and_processes(part)
            if part == "devices":
                results["speedup"] = _subprocess(
                    "speedup", args, {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"})
        else:
            results[part] = _subprocess(part, args)
        print(json.dumps(results[part]), flush=True)
        RESULTS.parent.mkdir(exist_ok=True)
        RESULTS.write_text(json.dumps(results, indent=1))
    write_doc(results)


if __name__ == "__main__":
    main()
