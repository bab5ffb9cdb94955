"""Runners of ``bench_simulate.py``: the timed implementations (sphnn, the
hand-written scans, Diffrax, the PyTorch subprocess) and the timer. No
measured number lives here; ``bench_simulate.py`` runs them and
``simulate_report.py`` writes the docs section from the JSON."""

from __future__ import annotations

import json
import os
import platform
import subprocess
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
from benchmark_doc import cpu_name
from sphnn.systems import agents_ring_initial

HERE = Path(__file__).resolve().parent
PEERS_PYTHON = HERE / ".peers-venv" / "bin" / "python"
PEER_SCRIPT = HERE / "peers" / "torchsde_simulate.py"

SIGMA = 0.1
R_DIAG = (0.0, 0.1)
X0 = (1.0, 0.0)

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


def ring_interconnect(N: int, alpha=1.0, beta=0.5, sigma=0.1):
    """The agents ring assembled by ``sphnn.interconnect`` from N springs, N agents
    (point masses) and N dampers (``bench_interconnect.ring``)."""
    from bench_interconnect import ring

    return ring(N, alpha, beta, sigma)
