"""Learning benchmark (issue 5): sphnn's PHNN against phlearn's
pseudo-Hamiltonian NN and its baseline on Desai et al.'s setups.

One run, identical data for every model (generated once by sphnn in float64,
exported to ``.npz`` for phlearn, which runs in its own PyTorch venv as a
subprocess: ``benchmarks/peers/phlearn_learning.py``):

* ``damped``: mass-spring ``H = p²/2 + q²/2``, damping ``c = 0.3``,
  ``x₀ ~ U[−1, 1]²``, ``t ∈ [0, 30]``, ``dt = 0.1``; 25 train / 5 validation /
  25 test trajectories;
* ``duffing``: forced Duffing ``α = −1, β = 1, δ = 0.3, γ = 0.2, ω = 1.2``,
  ``x₀ ~ U[−2.5, 2.5]²``, ``t ∈ [0, 10]``, ``dt = 0.01``; 10 train / 3
  validation / 25 test; the models learn the force ``F(t)``.

Both libraries fit the exact derivatives with the derivative loss
(sphnn ``qp_loss``, phlearn ``integrator=False``); validation is the
vector-field MSE per component on the validation trajectories. Test metrics
(Desai et al.): state MSE ``(1/2N) Σ ((q − q̂)² + (p − p̂)²)`` of rollouts from
the test initial states over the whole horizon, and the energy MSE under the
true H; every model is rolled out by the same classical RK4 with ``substeps``
steps per sampling interval. Reported: training wall time (compilation
included for sphnn), the time each needs to reach phlearn PHNN's best
validation MSE, and parameter counts.

    .venv/bin/python benchmarks/bench_learning.py            # full run (~30 min on 2 cores)
    .venv/bin/python benchmarks/bench_learning.py --quick    # smoke test, writes nothing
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

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import sphnn  # noqa: E402
from benchmark_doc import cpu_name, write_section  # noqa: E402
from sphnn import nn  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "learning.json"
PEERS_PY = HERE / ".peers-venv" / "bin" / "python"
SECTION = "## Learning"
DESAI = {"damped": 1.74e-6, "duffing": 3.50e-4}  # Desai et al., PHNN state MSE

SETUPS = {
    "damped": dict(system=lambda: sphnn.systems.mass_spring(c=0.3), n_train=25, n_val=5,
                   n_test=25, low=-1.0, high=1.0, t1=30.0, dt=0.1, force=False, substeps=4,
                   epochs=100, adam_steps=3000, lbfgs_steps=600, batch_size=512),
    "duffing": dict(system=lambda: sphnn.systems.duffing(), n_train=10, n_val=3, n_test=25,
                    low=-2.5, high=2.5, t1=10.0, dt=0.01, force=True, substeps=1, epochs=150,
                    adam_steps=3000, lbfgs_steps=600, batch_size=512),
}


NOTES = [
    "Notes. phlearn's networks are Tanh → ReLU → linear (hidden width 100), so its learned "
    "vector field is only piecewise smooth; sphnn's are tanh throughout. phlearn's damping is "
    "`R_estimator([False, True])` = diag(0, |r|) (which state is damped is given to it); "
    "sphnn's is `N = −LLᵀ` on the momenta. phlearn's own rollout "
    "(`simulate_trajectory`, SciPy `solve_ivp` at rtol 1e-10 one state at a time) takes about "
    "40 s per trajectory here, so every model is rolled out by the same batched RK4 instead "
    "(its error is far below the reported MSEs). The time to phlearn's best validation MSE is "
    "read at sphnn's evaluations (every 50 Adam / 50 L-BFGS steps) and phlearn's epochs, so "
    "both are upper bounds at that resolution.",
]


def make_data(setup: dict, seed: int):
    sys_ = setup["system"]()
    keys = jax.random.split(jax.random.key(seed), 3)
    sampler = nn.uniform(setup["low"], setup["high"])
    parts = [nn.generate(sys_, setup[f"n_{name}"], setup["t1"], setup["dt"], key=k, x0=sampler)
             for name, k in zip(("train", "val", "test"), keys, strict=True)]
    return sys_, parts


def run_phlearn(parts, setup, seed, workdir: Path) -> dict | None:
    if not PEERS_PY.exists():
        print(f"phlearn skipped: no peers venv at {PEERS_PY} (see benchmarks/README.md)")
        return None
    arrays = {}
    for name, d in zip(("train", "val", "test"), parts, strict=True):
        arrays[f"{name}_t"] = np.asarray(d.t)
        arrays[f"{name}_x"] = np.asarray(d.x)
        arrays[f"{name}_dx"] = np.asarray(d.dx)
    cfg = dict(epochs=setup["epochs"], batch_size=32, lr=1e-3, hidden_dim=100,
               force=setup["force"], seed=seed, substeps=setup["substeps"], threads=2)
    arrays["config"] = np.asarray(json.dumps(cfg))
    inp, outp = workdir / "phlearn_in.npz", workdir / "phlearn_out.npz"
    np.savez(inp, **arrays)
    # passive OpenMP waiting: on a shared machine spinning workers slow torch 10-50x
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_WAIT_POLICY": "PASSIVE"}
    proc = subprocess.run([str(PEERS_PY), str(HERE / "peers" / "phlearn_learning.py"),
                           str(inp), str(outp)], env=env, capture_output=True, text=True)
    if proc.returncode:
        raise RuntimeError(f"phlearn run failed:\n{proc.stdout}\n{proc.stderr[-3000:]}")
    print(proc.stdout.strip())
    with np.load(outp) as f:
        res = {k: f[k] for k in f.files}
    return {"config": cfg, **res}


def run_sphnn(parts, setup, seed) -> dict:
    train, val, test = parts
    model = nn.PHNN(2, width=64, depth=2, force=setup["force"], t_scale=train.horizon,
                    key=jax.random.key(seed))
    adam = nn.fit(model, train, nn.qp_loss, val_data=val, steps=setup["adam_steps"],
                  batch_size=setup["batch_size"], lr=3e-3, eval_every=50, seed=seed,
                  progress=False)
    polish = nn.fit(adam.model, train, nn.qp_loss, val_data=val, steps=setup["lbfgs_steps"],
                    optimizer="lbfgs", eval_every=50, seed=seed, progress=False)
    times = adam.history["time"] + [adam.train_time + t for t in polish.history["time"]]
    vals = adam.history["val_loss"] + polish.history["val_loss"]
    t0 = time.perf_counter()
    pred = nn.rollout(polish.model, test.x[:, 0], test.t[0], substeps=setup["substeps"])
    pred.block_until_ready()
    return {"model": polish.model, "pred": np.asarray(pred), "epoch_time": np.asarray(times),
            # qp_loss sums the n = 2 components; phlearn's MSELoss averages them
            "val_mse": np.asarray(vals) / 2, "train_time": adam.train_time + polish.train_time,
            "rollout_time": time.perf_counter() - t0, "n_params": polish.model.n_params(),
            "damping": np.asarray(-polish.model.damping()), "adam_time": adam.train_time}


def time_to_reach(times, vals, target):
    hit = np.flatnonzero(np.asarray(vals) <= target)
    return float(np.asarray(times)[hit[0]]) if hit.size else float("nan")


def metrics(sys_, test, pred) -> dict:
    return {"state_mse": nn.state_mse(test.x, pred),
            "energy_mse": nn.energy_mse(sys_.hamiltonian, test.x, jnp.asarray(pred))}


def bench(name: str, setup: dict, seed: int, workdir: Path) -> dict:
    print(f"== {name}")
    sys_, parts = make_data(setup, seed)
    test = parts[2]
    peer = run_phlearn(parts, setup, seed, workdir)
    ours = run_sphnn(parts, setup, seed)
    print(f"sphnn PHNN: {ours['train_time']:.1f} s, val MSE {ours['val_mse'][-1]:.3g}")
    rows = {"sphnn PHNN": {**metrics(sys_, test, ours["pred"]),
                           "train_time_s": ours["train_time"], "n_params": ours["n_params"],
                           "final_val_mse": float(ours["val_mse"][-1]),
                           "damping": ours["damping"].tolist()}}
    if peer is not None:
        for key, label in (("phnn", "phlearn PHNN"), ("baseline", "phlearn baseline")):
            rows[label] = {**metrics(sys_, test, peer[f"{key}_pred"]),
                           "train_time_s": float(peer[f"{key}_train_time"]),
                           "n_params": int(peer[f"{key}_n_params"]),
                           "final_val_mse": float(peer[f"{key}_val_mse"][-1])}
        rows["phlearn PHNN"]["damping"] = np.asarray(peer["phnn_damping"]).tolist()
        target = float(np.min(peer["phnn_val_mse"]))
        t_peer = time_to_reach(peer["phnn_epoch_time"], peer["phnn_val_mse"], target)
        t_ours = time_to_reach(ours["epoch_time"], ours["val_mse"], target)
        ratios = {
            "target_val_mse": target, "phlearn_time_to_target_s": t_peer,
            "sphnn_time_to_target_s": t_ours, "time_ratio": t_ours / t_peer,
            "state_mse_ratio_vs_phlearn": rows["sphnn PHNN"]["state_mse"]
            / rows["phlearn PHNN"]["state_mse"],
        }
    else:
        ratios = {}
    ratios["state_mse_ratio_vs_desai"] = rows["sphnn PHNN"]["state_mse"] / DESAI[name]
    history = {"sphnn": {"time": ours["epoch_time"].tolist(), "val_mse": ours["val_mse"].tolist()}}
    if peer is not None:
        for key in ("phnn", "baseline"):
            history[f"phlearn_{key}"] = {"time": peer[f"{key}_epoch_time"].tolist(),
                                         "val_mse": peer[f"{key}_val_mse"].tolist()}
    return {"setup": {k: v for k, v in setup.items() if k != "system"}, "rows": rows,
            "comparison": ratios, "desai_phnn_state_mse": DESAI[name], "history": history}


def render(res: dict) -> str:
    env = res["environment"]
    lines = [
        SECTION, "",
        "Desai et al.'s setups, one run, identical data for every model "
        "(`benchmarks/bench_learning.py`; phlearn in its own PyTorch venv via "
        "`benchmarks/peers/phlearn_learning.py`). Both fit the exact derivatives with the "
        "derivative loss (sphnn `qp_loss`; phlearn `integrator=False`, its default Adam with "
        "weight decay 1e-4, batch 32, lr 1e-3, hidden width 100); sphnn's PHNN (width 64, "
        "tanh, `N = −LLᵀ`) trains with Adam (batch 512, lr 3e-3, cosine) and then full-batch "
        "L-BFGS. Test metrics over the whole horizon from the test initial states, every "
        "model rolled out by the same RK4; training times include sphnn's compilation. "
        f"{env['cpu']}, {env['cores']} cores, load average at start {env['load']:.1f}; "
        f"sphnn float64, phlearn float32 (its default).", "",
    ]
    for name, r in res["setups"].items():
        s = r["setup"]
        lines += [f"**{name}** ({s['n_train']} train / {s['n_val']} validation / "
                  f"{s['n_test']} test, t ∈ [0, {s['t1']:g}], dt = {s['dt']:g}; phlearn "
                  f"{s['epochs']} epochs; sphnn {s['adam_steps']} Adam + {s['lbfgs_steps']} "
                  f"L-BFGS steps)", "",
                  "| model | state MSE | energy MSE | val MSE | training (s) | parameters |",
                  "|---|---:|---:|---:|---:|---:|"]
        for label, row in r["rows"].items():
            lines.append(f"| {label} | {row['state_mse']:.3g} | {row['energy_mse']:.3g} | "
                         f"{row['final_val_mse']:.3g} | {row['train_time_s']:.1f} | "
                         f"{row['n_params']} |")
        lines.append(f"| Desai et al. PHNN (published) | {r['desai_phnn_state_mse']:.3g} | | "
                     f"| | |")
        c = r["comparison"]
        lines.append("")
        text = (f"sphnn/Desai state MSE ×{c['state_mse_ratio_vs_desai']:.2f}")
        if "time_ratio" in c:
            text += (f"; sphnn/phlearn state MSE ×{c['state_mse_ratio_vs_phlearn']:.3g}; "
                     f"time to phlearn's best validation MSE {c['target_val_mse']:.3g}: "
                     f"sphnn {c['sphnn_time_to_target_s']:.1f} s, phlearn "
                     f"{c['phlearn_time_to_target_s']:.1f} s (×{c['time_ratio']:.3g}).")
        lines += [text, ""]
    lines += res.get("notes", [])
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description="sphnn learning benchmark (issue 5)")
    p.add_argument("--setups", nargs="+", default=list(SETUPS), choices=list(SETUPS))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="tiny budgets, writes nothing")
    args = p.parse_args(argv)
    res = {"environment": {"cpu": cpu_name(),
                           "cores": os.cpu_count(), "load": os.getloadavg()[0],
                           "jax": jax.__version__, "python": platform.python_version()},
           "setups": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.setups:
            setup = dict(SETUPS[name])
            if args.quick:
                setup.update(epochs=1, adam_steps=200, lbfgs_steps=20, n_train=4, n_test=3,
                             n_val=2)
            res["setups"][name] = bench(name, setup, args.seed, Path(tmp))
    res["notes"] = NOTES
    print(render(res))
    if not args.quick:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(res, indent=2, default=float))
        write_section(SECTION, render(res))
    return res


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
