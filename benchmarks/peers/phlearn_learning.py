"""phlearn's pseudo-Hamiltonian NN and its baseline on data exported by
``benchmarks/bench_learning.py`` (run with the peers venv's python, see
benchmarks/README.md; never imported by sphnn).

    benchmarks/.peers-venv/bin/python benchmarks/peers/phlearn_learning.py IN.npz OUT.npz

``IN.npz`` holds ``{train,val,test}_{t,x,dx}`` and a JSON ``config``
(``setup``, ``epochs``, ``batch_size``, ``lr``, ``hidden_dim``, ``force``,
``seed``). ``OUT.npz`` gets, per model (``phnn``, ``baseline``), the test
rollouts, the per-epoch wall times and validation MSEs, the training time and
the number of parameters. Training is phlearn's own: ``train_one_epoch`` and
``compute_validation_loss`` (what ``phlearn.phnns.train`` runs per epoch),
Adam with phlearn's default weight decay 1e-4, the derivative loss
(``integrator=False``) on the exact derivatives, as sphnn's ``qp_loss``.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
import phlearn.phnns as pn
import torch


def _transitions(t, x, dx, ttype):
    """phlearn's data tuple ((x_start, x_end, t_start, t_end, dt, u), dxdt)."""
    n = x.shape[-1]
    xs = torch.tensor(x[:, :-1], dtype=ttype).reshape(-1, n)
    xe = torch.tensor(x[:, 1:], dtype=ttype).reshape(-1, n)
    ts = torch.tensor(t[:, :-1], dtype=ttype).reshape(-1, 1)
    te = torch.tensor(t[:, 1:], dtype=ttype).reshape(-1, 1)
    dt = te - ts
    u = torch.zeros_like(xs)
    d = torch.tensor(dx[:, :-1], dtype=ttype).reshape(-1, n)
    return (xs, xe, ts, te, dt, u), d


def rollout(model, t, x0, substeps, ttype):
    """Classical RK4, ``substeps`` steps per sampling interval, all test states
    at once: the integrator sphnn's ``nn.evaluate`` uses for its own models
    (phlearn's ``simulate_trajectory`` calls SciPy's ``solve_ivp`` one state at
    a time, about 40 s per trajectory here)."""
    x = torch.tensor(x0, dtype=ttype)
    h = float(t[1] - t[0]) / substeps
    f = lambda s, y: model.x_dot(y, torch.full((y.shape[0], 1), s, dtype=ttype)).detach()
    out = [x.numpy().copy()]
    for k in range(len(t) - 1):
        for j in range(substeps):
            s = float(t[k]) + j * h
            k1 = f(s, x)
            k2 = f(s + h / 2, x + h / 2 * k1)
            k3 = f(s + h / 2, x + h / 2 * k2)
            k4 = f(s + h, x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x.numpy().copy())
    return np.stack(out, axis=1)


def _models(cfg, nstates):
    hidden = cfg["hidden_dim"]
    if cfg["force"]:
        forces = pn.ExternalForcesNN(nstates, 1, hidden, timedependent=True,
                                     statedependent=False, external_forces_filter=[0, 1])
    else:
        forces = None
    phnn = pn.PseudoHamiltonianNN(
        nstates, dissipation_est=pn.R_estimator([False, True]),
        hamiltonian_est=pn.HamiltonianNN(nstates, hidden), external_forces_est=forces)
    baseline = pn.DynamicSystemNN(
        nstates, rhs_model=pn.BaselineNN(nstates, hidden, timedependent=cfg["force"],
                                         statedependent=True))
    return {"phnn": phnn, "baseline": baseline}


def main(inp: str, outp: str) -> None:
    data = np.load(inp, allow_pickle=False)
    cfg = json.loads(str(data["config"]))
    torch.manual_seed(cfg["seed"])
    torch.set_num_threads(cfg.get("threads", 2))
    ttype = torch.float32
    train = _transitions(data["train_t"], data["train_x"], data["train_dx"], ttype)
    val = _transitions(data["val_t"], data["val_x"], data["val_dx"], ttype)
    test_t, test_x = data["test_t"], data["test_x"]
    nstates = test_x.shape[-1]
    out = {}
    for name, model in _models(cfg, nstates).items():
        optimizer = torch.optim.Adam(model.parameters(), lr=cfg["lr"], weight_decay=1e-4)
        loss_fn = torch.nn.MSELoss()
        times, vals = [], []
        start = time.perf_counter()
        for _ in range(cfg["epochs"]):
            batched = pn.batch_data(train, cfg["batch_size"], True)
            model.train(True)
            pn.train_one_epoch(model, batched, loss_fn, optimizer, False, 0.0, 0.0)
            model.train(False)
            vals.append(pn.compute_validation_loss(model, False, val, None, loss_fn))
            times.append(time.perf_counter() - start)
        train_time = time.perf_counter() - start
        model.eval()
        t0 = time.perf_counter()
        preds = rollout(model, test_t[0], test_x[:, 0], cfg.get("substeps", 16), ttype)
        n_params = sum(p.numel() for p in model.parameters() if p.requires_grad)
        out[f"{name}_pred"] = preds
        out[f"{name}_epoch_time"] = np.asarray(times)
        out[f"{name}_val_mse"] = np.asarray(vals)
        out[f"{name}_train_time"] = np.asarray(train_time)
        out[f"{name}_rollout_time"] = np.asarray(time.perf_counter() - t0)
        out[f"{name}_n_params"] = np.asarray(n_params)
        if name == "phnn":
            out["phnn_damping"] = np.asarray(model.R(None).detach().numpy())
        print(f"phlearn {name}: {cfg['epochs']} epochs in {train_time:.1f} s, val MSE "
              f"{vals[-1]:.3g}, {n_params} parameters", flush=True)
    np.savez(outp, **out)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
