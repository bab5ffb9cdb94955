"""torchsde peer of ``bench_simulate.py``: Euler–Maruyama of the 2-D MLP-Hamiltonian PHS.

Run by the peers venv's python (``benchmarks/.peers-venv``), never imported by
sphnn. It receives the MLP weights as an ``.npz`` (exported by
``bench_simulate.py`` from the Equinox network), simulates

    dx = (J − R) ∇H(x) dt + σ dW,   H = MLP(x),  x ∈ R²,

with ``torchsde.sdeint(method="euler")`` (Itô, diagonal noise ``g = σ``) in
float32, and prints one JSON object on stdout: per variant the wall times of
``--repeats`` timed runs (after an untimed warm-up of ``--warmup-steps``
steps) and their process CPU times, the number of steps actually taken and
the mean/std of the final state. Variants (all run in one process,
interleaved):

* ``torchsde``: ``∇H`` by ``torch.autograd.grad`` inside the drift (the
  idiomatic way), the default ``BrownianInterval``;
* ``torchsde_plainbm``: the same with a plain Brownian motion
  (``torch.randn`` per step), i.e. without the Brownian-interval cache;
* ``torchsde_manualgrad``: ``∇H`` by a hand-written backward pass of the MLP,
  plain Brownian motion (the fastest torchsde configuration we found);
* ``torch_loop``: no torchsde, a hand-written Python loop with the
  hand-written gradient (a lower bound for eager PyTorch).

Threads: ``--threads`` (``torch.set_num_threads``; one inter-op thread). On a
machine shared with other jobs, set ``OMP_WAIT_POLICY=PASSIVE`` (the caller
does): PyTorch's OpenMP workers otherwise spin at every barrier and a
preempted worker makes each op wait, which made runs 10–50× slower here.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torchsde
from torchsde._brownian import BaseBrownian  # the documented base class of `bm`


class MLP(torch.nn.Module):
    """``2 → 64 → 64 → 1`` with tanh, loaded from the Equinox weights."""

    def __init__(self, weights: dict[str, np.ndarray]):
        super().__init__()
        n_layers = len([k for k in weights if k.startswith("w")])
        self.layers = torch.nn.ModuleList()
        for i in range(n_layers):
            w = torch.from_numpy(np.asarray(weights[f"w{i}"], np.float32))
            b = torch.from_numpy(np.asarray(weights[f"b{i}"], np.float32))
            lin = torch.nn.Linear(w.shape[1], w.shape[0])
            with torch.no_grad():
                lin.weight.copy_(w)
                lin.bias.copy_(b)
            lin.requires_grad_(False)
            self.layers.append(lin)

    def forward(self, x):
        for lin in self.layers[:-1]:
            x = torch.tanh(lin(x))
        return self.layers[-1](x)

    def grad_autograd(self, x):
        with torch.enable_grad():
            x = x.detach().requires_grad_(True)
            (e,) = torch.autograd.grad(self(x).sum(), x)
        return e

    def grad_manual(self, x):
        """Hand-written backward pass: ``∇H = W0ᵀ((1−a0²) ⊙ W1ᵀ((1−a1²) ⊙ W2ᵀ))``."""
        acts = []
        for lin in self.layers[:-1]:
            x = torch.tanh(lin(x))
            acts.append(x)
        g = self.layers[-1].weight.expand(x.shape[0], -1)  # (B, 64)
        for lin, a in zip(reversed(self.layers[:-1]), reversed(acts), strict=True):
            g = (g * (1.0 - a * a)) @ lin.weight
        return g


class PHSSDE(torch.nn.Module):
    noise_type = "diagonal"
    sde_type = "ito"

    def __init__(self, mlp: MLP, JR: np.ndarray, sigma: np.ndarray, manual: bool):
        super().__init__()
        self.mlp = mlp
        self.JRt = torch.from_numpy(np.asarray(JR, np.float32).T.copy())
        self.sigma = torch.from_numpy(np.asarray(sigma, np.float32))
        self.grad = mlp.grad_manual if manual else mlp.grad_autograd
        self.n_f = 0

    def f(self, t, y):
        self.n_f += 1
        return self.grad(y) @ self.JRt

    def g(self, t, y):
        return self.sigma.expand_as(y)


class PlainBrownian(BaseBrownian):
    """Independent ``N(0, (tb − ta) I)`` increments, drawn on each query."""

    __slots__ = ("_shape", "_dtype", "_device", "levy_area_approximation")

    def __init__(self, shape, dtype=torch.float32, device="cpu"):
        self._shape = torch.Size(shape)
        self._dtype = dtype
        self._device = torch.device(device)
        self.levy_area_approximation = "none"

    def __call__(self, ta, tb=None, return_U=False, return_A=False):
        h = float(tb - ta)
        return torch.randn(self._shape, dtype=self._dtype, device=self._device) * math.sqrt(h)

    def __repr__(self):
        return f"PlainBrownian(shape={tuple(self._shape)})"

    @property
    def dtype(self):
        return self._dtype

    @property
    def device(self):
        return self._device

    @property
    def shape(self):
        return self._shape


def run_torchsde(sde, y0, t1, dt, plain_bm):
    sde.n_f = 0
    ts = torch.tensor([0.0, t1], dtype=torch.float64)
    bm = PlainBrownian(y0.shape) if plain_bm else None
    with torch.no_grad():
        ys = torchsde.sdeint(sde, y0, ts, bm=bm, method="euler", dt=dt)
    # sdeint evaluates f once on y0 in its shape check (check_contract).
    return ys[-1], sde.n_f - 1


def run_torch_loop(sde, y0, n_steps, dt):
    sq = math.sqrt(dt)
    x = y0
    with torch.no_grad():
        for _ in range(n_steps):
            x = x + sde.f(0.0, x) * dt + sde.sigma * (sq * torch.randn_like(x))
    return x, n_steps


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", required=True,
                   help=".npz with w0..wL, b0..bL, JR, sigma, x0, probe")
    p.add_argument("--paths", type=int, default=4096)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--dt", type=float, default=0.01)
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--warmup-steps", type=int, default=20)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--variants", default="torchsde,torchsde_plainbm,torchsde_manualgrad,torch_loop")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    torch.set_num_threads(args.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    torch.manual_seed(args.seed)
    data = dict(np.load(args.weights))
    mlp = MLP({k: v for k, v in data.items() if k[0] in "wb" and k[1:].isdigit()})
    x0 = torch.from_numpy(np.asarray(data["x0"], np.float32))
    y0 = x0.expand(args.paths, -1).contiguous()
    t1 = args.steps * args.dt
    sdes = {False: PHSSDE(mlp, data["JR"], data["sigma"], manual=False),
            True: PHSSDE(mlp, data["JR"], data["sigma"], manual=True)}

    runners = {
        "torchsde": lambda n, t: run_torchsde(sdes[False], y0, t, args.dt, plain_bm=False),
        "torchsde_plainbm": lambda n, t: run_torchsde(sdes[False], y0, t, args.dt, plain_bm=True),
        "torchsde_manualgrad": lambda n, t: run_torchsde(sdes[True], y0, t, args.dt, plain_bm=True),
        "torch_loop": lambda n, t: run_torch_loop(sdes[True], y0, n, args.dt),
    }
    names = [v for v in args.variants.split(",") if v]
    out = {
        "torch_version": torch.__version__,
        "torchsde_version": getattr(torchsde, "__version__", "?"),
        "threads": torch.get_num_threads(),
        "dtype": "float32",
        "paths": args.paths,
        "variants": {},
    }
    probe = torch.from_numpy(np.asarray(data["probe"], np.float32))
    out["omp_wait_policy"] = os.environ.get("OMP_WAIT_POLICY", "(default)")
    out["drift_probe"] = sdes[False].f(0.0, probe).tolist()
    out["drift_probe_manual"] = sdes[True].f(0.0, probe).tolist()
    for name in names:
        t = time.perf_counter()
        runners[name](args.warmup_steps, args.warmup_steps * args.dt)
        out["variants"][name] = {"warmup_s": time.perf_counter() - t, "times": [], "cpu": []}
    for r in range(args.repeats):
        for name in names[r % len(names):] + names[: r % len(names)]:
            c, t = time.process_time(), time.perf_counter()
            x, steps = runners[name](args.steps, t1)
            elapsed = time.perf_counter() - t
            rec = out["variants"][name]
            rec["times"].append(elapsed)
            rec["cpu"].append(time.process_time() - c)
            rec["steps"] = int(steps)
            rec["final_mean"] = x.mean(0).tolist()
            rec["final_std"] = x.std(0).tolist()
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
