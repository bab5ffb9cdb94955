"""Do SE-SNN stochastic layers (arXiv:2509.06674, Appendix A) make a StochasticPHNN
more robust to scarce or noisy data than the deterministic networks?

One system, the stochastic Duffing oscillator (double well, δ = 0.3, σ = 0.1 on
p), sampled at Δt = 0.05. Three training sets per seed:

- ``plenty``: 16 paths of 10 s;
- ``scarce``: 2 paths of 5 s (200 transitions);
- ``noisy``: the 16 paths of ``plenty`` with measurement noise of standard
  deviation 0.02 added to q and p (``nn.observed_only``).

The same StochasticPHNN (width 32, depth 2, friction on p, constant diagonal Σ)
is trained on each, with deterministic layers and with SE-SNN layers
(``stochastic_layers=True``, trained through ``nn.with_layer_noise`` with
β = 10⁻³, evaluated as the mean network), by the centred drift–diffusion
loss (λ = 1), Adam 1500 steps, lr 3·10⁻³, batches of 1024. Test error on 16
fresh clean paths (every 5th state): the relative drift error and the ΣΣᵀ
error. Seeds 0, 1, 2 (data, model initialisation and layer noise).

    .venv/bin/python benchmarks/bench_se_snn.py     # 18 fits; ≈ 1 h on 2 busy cores
    .venv/bin/python benchmarks/bench_se_snn.py --seeds 2 --tag s2   # a part, in parallel
    .venv/bin/python benchmarks/bench_se_snn.py --merge benchmarks/results/se_snn*.json
    .venv/bin/python benchmarks/bench_se_snn.py --render   # docs section from the JSON only

Writes benchmarks/results/se_snn.json and its section of docs/benchmarks.md
(every number read from the JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from sphnn import nn  # noqa: E402
from sphnn.nn.stochastic_layers import with_layer_noise  # noqa: E402
from sphnn.systems import duffing  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from benchmark_doc import cpu_name, write_section  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "se_snn.json"
SECTION = "## SE-SNN stochastic layers: scarce and noisy data"
SEEDS = (0, 1, 2)
DT = 0.05
STEPS = 1500


def datasets(true, seed: int) -> dict:
    kd, kn, ks = jax.random.split(jax.random.key(100 + seed), 3)
    x0 = nn.uniform(-1.5, 1.5)
    plenty = nn.generate(true, 16, 10.0, DT, key=kd, substeps=25, scheme="heun", x0=x0)
    scarce = nn.generate(true, 2, 5.0, DT, key=ks, substeps=25, scheme="heun", x0=x0)
    noisy = nn.observed_only(plenty, [0, 1], 0.02, key=kn)
    return {"plenty": plenty, "scarce": scarce, "noisy": noisy}


def train(data, seed: int, stochastic: bool):
    model = nn.StochasticPHNN(2, width=32, depth=2, R_mask=[[0.0, 0.0], [0.0, 1.0]],
                              stochastic_layers=stochastic, key=jax.random.key(seed))
    loss = nn.drift_diffusion_loss(1.0, centred=True)
    if stochastic:
        loss = with_layer_noise(loss, jax.random.key(1000 + seed), 1e-3)
    res = nn.fit(model, data, loss, steps=STEPS, lr=3e-3, batch_size=1024, progress=False,
                 seed=seed)
    return res.model


def table(rows) -> str:
    out = ["| data | layers | drift error % (mean ± sd over seeds) | ΣΣᵀ error % | seeds |",
           "|---|---|---|---|---|"]
    for cond in ("plenty", "scarce", "noisy"):
        for layers in ("deterministic", "SE-SNN"):
            sel = [r for r in rows if r["data"] == cond and r["layers"] == layers]
            if not sel:
                continue
            d = 100 * np.array([r["drift_error"] for r in sel])
            s = 100 * np.array([r["noise_error"] for r in sel])
            sd = (lambda v: f" ± {v.std(ddof=1):.2g}" if v.size > 1 else "")
            out.append(f"| {cond} | {layers} | {d.mean():.3g}{sd(d)} | {s.mean():.3g}{sd(s)} | "
                       f"{', '.join(str(r['seed']) for r in sel)} |")
    return "\n".join(out)


def render(res: dict) -> str:
    """The docs/benchmarks.md section, every number from ``res`` (the results JSON)."""
    rows, settings = res["rows"], res["settings"]
    wins = []
    for cond in ("plenty", "scarce", "noisy"):
        pairs = [(r, q) for r in rows for q in rows if r["data"] == q["data"] == cond
                 and r["seed"] == q["seed"] and r["layers"] == "SE-SNN"
                 and q["layers"] == "deterministic"]
        if pairs:
            better = sum(r["drift_error"] < q["drift_error"] for r, q in pairs)
            wins.append(f"{better} of {len(pairs)} seeds on the {cond} data")
    secs = {layers: [r["seconds"] for r in rows if r["layers"] == layers]
            for layers in ("deterministic", "SE-SNN")}
    env = settings.get("environment")
    where = (f"{env['cpu']}, {env['cores']} cores, load {env['load']:.1f}" if env else
             "the CPU and load of this run are not in its results file")
    lines = [SECTION, "",
             "Does a StochasticPHNN with SE-SNN stochastic layers (arXiv:2509.06674, "
             "Appendix A) learn the stochastic Duffing oscillator (double well, δ = 0.3, "
             "σ = 0.1 on p) better from scarce or noisy data than the same model with "
             f"deterministic layers? Sampled at Δt = {settings['dt']:g}; centred drift–diffusion "
             f"loss, Adam {settings['steps']} steps; seeds "
             f"{', '.join(str(s) for s in settings['seeds'])} (`benchmarks/bench_se_snn.py`, "
             "results in `benchmarks/results/se_snn.json`; its docstring gives the data sets). "
             "Errors on 16 fresh clean paths: the relative drift error and the relative ΣΣᵀ "
             "error.", "", table(rows), "",
             "SE-SNN has the lower drift error on " + ", ".join(wins) + ". "
             "Mean time per fit: deterministic "
             f"{np.mean(secs['deterministic']):.0f} s, SE-SNN {np.mean(secs['SE-SNN']):.0f} s "
             f"({where}). On the noisy data the measurement noise enters the increments, so "
             "both over-estimate ΣΣᵀ.", ""]
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)))
    ap.add_argument("--tag", default=None, help="results/se_snn_TAG.json (parallel runs)")
    ap.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                    help="merge result files into results/se_snn.json and print the table")
    ap.add_argument("--render", action="store_true",
                    help="rewrite the docs section from benchmarks/results/se_snn.json")
    a = ap.parse_args()
    out = RESULTS
    if a.render:
        write_section(SECTION, render(json.loads(RESULTS.read_text())))
        return
    if a.merge:
        cells = {(r["seed"], r["data"], r["layers"]): r  # one row per cell, later files win
                 for p in a.merge for r in json.loads(Path(p).read_text())["rows"]}
        rows = sorted(cells.values(), key=lambda r: (r["seed"], r["data"], r["layers"]))
        res = dict(settings=dict(dt=DT, steps=STEPS, seeds=sorted({r["seed"] for r in rows})),
                   rows=rows)
        out.write_text(json.dumps(res, indent=1))
        print(table(rows))
        write_section(SECTION, render(res))
        return
    seeds = tuple(int(v) for v in a.seeds.split(","))
    if a.tag:
        out = out.with_name(f"se_snn_{a.tag}.json")
    true = duffing(alpha=-1.0, beta=1.0, delta=0.3, gamma=0.0, sigma=0.1)
    test = nn.generate(true, 16, 10.0, DT, key=jax.random.key(999), substeps=25, scheme="heun",
                       x0=nn.uniform(-1.5, 1.5))
    states = jnp.reshape(test.x, (-1, 2))[::5]
    rows = []
    for seed in seeds:
        for cond, data in datasets(true, seed).items():
            for stochastic in (False, True):
                t0 = time.perf_counter()
                m = train(data, seed, stochastic)
                row = dict(seed=seed, data=cond, layers="SE-SNN" if stochastic else
                           "deterministic",
                           drift_error=nn.drift_error(m, true, states)["rel_error"],
                           noise_error=nn.diffusion_error(m, true, states)["rel_error"],
                           seconds=time.perf_counter() - t0)
                rows.append(row)
                print(f"seed {seed} {cond:7s} {row['layers']:13s} drift "
                      f"{100 * row['drift_error']:6.2f} %  noise {100 * row['noise_error']:7.2f} % "
                      f"({row['seconds']:.0f} s)", flush=True)
                env = dict(cpu=cpu_name(), cores=os.cpu_count(), load=os.getloadavg()[0])
                out.write_text(json.dumps(dict(settings=dict(dt=DT, steps=STEPS, seeds=seeds,
                                                             environment=env),
                                               rows=rows), indent=1))
    print(table(rows))
    print(f"wrote {out}")
    if out == RESULTS:
        write_section(SECTION, render(json.loads(out.read_text())))


if __name__ == "__main__":
    main()
