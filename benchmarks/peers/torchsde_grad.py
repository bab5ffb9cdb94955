"""torchsde peer of ``bench_solve.py``: the gradient of a Monte Carlo loss through
Euler–Maruyama of the 2-D MLP-Hamiltonian PHS.

Run by the peers venv's python (``benchmarks/.peers-venv``). It loads the MLP
weights exported by ``bench_solve.py`` as trainable parameters, simulates
``dx = (J − R)∇H_θ(x) dt + σ dW`` with ``torchsde.sdeint(method="euler")``
(Itô, diagonal noise), ∇H_θ by ``torch.autograd.grad(..., create_graph=True)``
so that the weights' gradient flows through it, and back-propagates
``mean_paths H_θ(X_T)`` by autograd (``loss.backward()``; the adjoint method
of torchsde is slower for 1000 steps and not what its docs recommend for
Euler). Variants: the default ``BrownianInterval`` and a plain per-step
Brownian motion (torchsde's fastest setting; the interval runs only at small
sizes, where it costs 40–50× more). Prints one JSON line with the best wall
time (and CPU time, all threads) over ``--repeats`` runs of the fastest variant.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
import torch
import torchsde
from torchsde._brownian import BaseBrownian


class MLP(torch.nn.Module):
    def __init__(self, weights):
        super().__init__()
        n = len([k for k in weights if k.startswith("w")])
        self.layers = torch.nn.ModuleList()
        for i in range(n):
            w = torch.from_numpy(np.asarray(weights[f"w{i}"], np.float32))
            lin = torch.nn.Linear(w.shape[1], w.shape[0])
            with torch.no_grad():
                lin.weight.copy_(w)
                lin.bias.copy_(torch.from_numpy(np.asarray(weights[f"b{i}"], np.float32)))
            self.layers.append(lin)

    def forward(self, x):
        for lin in self.layers[:-1]:
            x = torch.tanh(lin(x))
        return self.layers[-1](x)


class SDE(torch.nn.Module):
    noise_type = "diagonal"
    sde_type = "ito"

    def __init__(self, mlp, JR, sigma):
        super().__init__()
        self.mlp = mlp
        self.JRt = torch.from_numpy(np.asarray(JR, np.float32).T.copy())
        self.sigma = sigma

    def f(self, t, y):
        with torch.enable_grad():
            if not y.requires_grad:
                y = y.requires_grad_(True)
            (e,) = torch.autograd.grad(self.mlp(y).sum(), y, create_graph=True)
        return e @ self.JRt

    def g(self, t, y):
        return torch.full_like(y, self.sigma)


class PlainBrownian(BaseBrownian):
    __slots__ = ("_shape", "levy_area_approximation")

    def __init__(self, shape):
        self._shape = torch.Size(shape)
        self.levy_area_approximation = "none"

    def __call__(self, ta, tb=None, return_U=False, return_A=False):
        return torch.randn(self._shape) * math.sqrt(float(tb - ta))

    def __repr__(self):
        return f"PlainBrownian(shape={tuple(self._shape)})"

    @property
    def dtype(self):
        return torch.float32

    @property
    def device(self):
        return torch.device("cpu")

    @property
    def shape(self):
        return self._shape


def grad_once(sde, y0, t1, dt, plain):
    sde.mlp.zero_grad()
    ts = torch.tensor([0.0, t1])
    bm = PlainBrownian(y0.shape) if plain else None
    ys = torchsde.sdeint(sde, y0, ts, bm=bm, method="euler", dt=dt)
    loss = sde.mlp(ys[-1]).mean()
    loss.backward()
    return float(loss)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", required=True)
    p.add_argument("--paths", type=int, default=4096)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--dt", type=float, default=0.01)
    p.add_argument("--sigma", type=float, default=0.1)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    data = dict(np.load(args.weights))
    mlp = MLP({k: v for k, v in data.items() if k[0] in "wb" and k[1:].isdigit()})
    sde = SDE(mlp, data["JR"], args.sigma)
    y0 = torch.from_numpy(np.asarray(data["x0"], np.float32)).expand(args.paths, -1).contiguous()
    t1 = args.steps * args.dt
    out = {"torch_version": torch.__version__, "threads": torch.get_num_threads(),
           "variants": {}}
    variants = [("plain_bm", True)]
    if args.paths * args.steps <= 100_000:
        # BrownianInterval costs 40-50x the plain motion here (measured at 256 x 100);
        # at full size it would take hours, so it runs only at small sizes.
        variants.append(("brownian_interval", False))
    for name, plain in variants:
        grad_once(sde, y0, 20 * args.dt, args.dt, plain)  # warm-up
        times, cpu, loss = [], [], None
        for _ in range(args.repeats):
            t, c = time.perf_counter(), time.process_time()
            loss = grad_once(sde, y0, t1, args.dt, plain)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        out["variants"][name] = {"times": times, "cpu_s": cpu, "loss": loss}
    out["best_s"] = min(min(v["times"]) for v in out["variants"].values())
    out["best_cpu_s"] = min(min(v["cpu_s"]) for v in out["variants"].values())
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
