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

Writes benchmarks/results/se_snn.json.
"""

from __future__ import annotations

import argparse
import json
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


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)))
    ap.add_argument("--tag", default=None, help="results/se_snn_TAG.json (parallel runs)")
    ap.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                    help="merge result files into results/se_snn.json and print the table")
    a = ap.parse_args()
    out = ROOT / "benchmarks" / "results" / "se_snn.json"
    if a.merge:
        cells = {(r["seed"], r["data"], r["layers"]): r  # one row per cell, later files win
                 for p in a.merge for r in json.loads(Path(p).read_text())["rows"]}
        rows = sorted(cells.values(), key=lambda r: (r["seed"], r["data"], r["layers"]))
        out.write_text(json.dumps(dict(settings=dict(dt=DT, steps=STEPS, seeds=sorted(
            {r["seed"] for r in rows})), rows=rows), indent=1))
        print(table(rows))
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
                out.write_text(json.dumps(dict(settings=dict(dt=DT, steps=STEPS, seeds=seeds),
                                               rows=rows), indent=1))
    print(table(rows))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
