"""The ``sphnn train`` and ``sphnn evaluate`` commands as plain functions
(the Typer shell in :mod:`sphnn.cli` only parses options and calls these).

``train`` writes ``OUT/``: ``config.json`` + ``model.eqx`` (a checkpoint that
:func:`sphnn.nn.load` reads), ``history.json``, ``train.npz`` and ``test.npz``
(the data used) and ``metrics.json`` (the test metrics).
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

MODELS = ("phnn", "sphnn", "mlp", "hnn")
LOSSES = ("qp", "dd", "ver", "rk4", "nll")


@dataclass(frozen=True)
class DataDefaults:
    """How ``sphnn train --system NAME`` generates data when not told otherwise."""

    n_traj: int
    low: float
    high: float
    t1: float
    dt: float
    n_test: int
    period: float  # one period for the VER rollout


DATA_DEFAULTS: dict[str, DataDefaults] = {
    # Desai et al.'s damped mass-spring
    "mass_spring": DataDefaults(25, -1.0, 1.0, 30.0, 0.1, 25, 2 * math.pi),
    # Desai et al.'s forced Duffing
    "duffing": DataDefaults(10, -2.5, 2.5, 10.0, 0.01, 25, 2 * math.pi / 1.2),
    "robot_arm": DataDefaults(25, -0.5, 0.5, 20.0, 0.05, 10, 2 * math.pi),
    "stochastic_rotation": DataDefaults(25, -1.0, 1.0, 10.0, 0.05, 10, 2 * math.pi),
}
GENERIC = DataDefaults(25, -1.0, 1.0, 10.0, 0.1, 10, 2 * math.pi)


def defaults_help() -> str:
    """The data defaults as one line per system (shown by ``sphnn train --help``)."""
    rows = []
    for name, d in DATA_DEFAULTS.items():
        rows.append(f"{name}: {d.n_traj} trajectories, x0 ~ U[{d.low:g}, {d.high:g}]^n, "
                    f"t in [0, {d.t1:g}], dt = {d.dt:g}, {d.n_test} test")
    rows.append(f"other systems: {GENERIC.n_traj} trajectories, x0 ~ U[{GENERIC.low:g}, "
                f"{GENERIC.high:g}]^n, t in [0, {GENERIC.t1:g}], dt = {GENERIC.dt:g}")
    return "; ".join(rows)


def _build_model(kind: str, n: int, *, width: int, depth: int, force: bool, t_scale: float,
                 coisotropic: bool, key):
    from . import HNN, PHNN, MLPField, StochasticPHNN

    if kind == "phnn":
        return PHNN(n, width=width, depth=depth, force=force, t_scale=t_scale, key=key)
    if kind == "sphnn":
        return StochasticPHNN(n, width=width, depth=depth, force=force, t_scale=t_scale,
                              coisotropic=coisotropic, key=key)
    if kind == "mlp":
        return MLPField(n, width=width, depth=depth, time_dependent=force, t_scale=t_scale,
                        key=key)
    if kind == "hnn":
        return HNN(n, width=width, depth=depth, key=key)
    raise ValueError(f"--model must be one of {list(MODELS)}, got {kind!r}")


def _build_loss(kind: str, *, lam: float, alpha: float, lam_E: float, period: float,
                centred: bool):
    from . import losses

    if kind == "qp":
        return losses.qp_loss
    if kind == "dd":
        return losses.drift_diffusion_loss(lam, alpha, centred=centred)
    if kind == "ver":
        return losses.ver_loss(lam_E, period=period)
    if kind == "rk4":
        return losses.rk4_loss
    if kind == "nll":
        return losses.gaussian_nll_loss()
    raise ValueError(f"--loss must be one of {list(LOSSES)}, got {kind!r}")


def train(
    *,
    out: Path,
    system: str | None = None,
    settings: dict | None = None,
    data_file: Path | None = None,
    model: str = "phnn",
    loss: str = "qp",
    steps: int = 2000,
    seed: int = 0,
    n_traj: int | None = None,
    n_test: int | None = None,
    t1: float | None = None,
    dt: float | None = None,
    batch_size: int = 256,
    lr: float = 3e-3,
    width: int = 64,
    depth: int = 2,
    lam: float = 100.0,
    alpha: float = 1e-5,
    lam_E: float = 1.0,
    centred: bool = False,
    coisotropic: bool = False,
    force: bool | None = None,
    x64: bool = False,
    overwrite: bool = False,
    progress: bool | None = None,
    log=print,
) -> dict:
    """Generate (``system``) or load (``data_file``) data, train, evaluate, and
    write the output folder. Returns the test metrics."""
    import jax

    from .. import enable_x64
    from .. import systems as registry
    from .data import generate, load_trajectories, uniform
    from .evaluate import evaluate
    from .train import _write_json, fit

    if (system is None) == (data_file is None):
        raise ValueError("give exactly one of --system NAME or --data FILE")
    if model not in MODELS:
        raise ValueError(f"--model must be one of {list(MODELS)}, got {model!r}")
    if loss not in LOSSES:
        raise ValueError(f"--loss must be one of {list(LOSSES)}, got {loss!r}")
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{out} exists and is not empty; pass --force to replace it")
        shutil.rmtree(out)
    if x64:  # never switch it off: the caller's process may rely on float64
        enable_x64(True)
    key = jax.random.key(seed)
    k_data, k_test, k_model, k_eval = jax.random.split(key, 4)
    params = dict(settings or {})
    sys = None
    if system is not None:
        sys = registry.get(system, **params)
        d = DATA_DEFAULTS.get(system, GENERIC)
        n_traj = d.n_traj if n_traj is None else n_traj
        n_test = d.n_test if n_test is None else n_test
        t1 = d.t1 if t1 is None else t1
        dt = d.dt if dt is None else dt
        sampler = uniform(d.low, d.high)
        log(f"data: {system} {params or ''}: {n_traj} trajectories (+{n_test} test), "
            f"x0 ~ U[{d.low:g}, {d.high:g}]^{sys.state_dim}, t in [0, {t1:g}], dt = {dt:g}")
        data = generate(sys, n_traj, t1, dt, key=k_data, x0=sampler)
        test = generate(sys, n_test, t1, dt, key=k_test, x0=sampler)
        train_set, val_set = data.split((0.8, 0.2), seed=seed)
        period = d.period
        if force is None:
            force = sys.control is not None
    else:
        data = load_trajectories(data_file)
        if data.n_traj < 3:
            raise ValueError(f"{data_file}: need at least 3 trajectories to split into "
                             f"train/validation/test, got {data.n_traj}")
        train_set, val_set, test = data.split((0.8, 0.1, 0.1), seed=seed)
        period = 2 * math.pi
        force = bool(force)
        log(f"data: {data_file}: {data.n_traj} trajectories × {data.n_times} times × "
            f"{data.state_dim} states; split {train_set.n_traj}/{val_set.n_traj}/{test.n_traj}")
    net = _build_model(model, data.state_dim, width=width, depth=depth, force=force,
                       t_scale=max(data.horizon, 1e-12), coisotropic=coisotropic, key=k_model)
    objective = _build_loss(loss, lam=lam, alpha=alpha, lam_E=lam_E, period=period,
                            centred=centred)
    run = {
        "command": "train", "system": system, "params": params,
        "data_file": None if data_file is None else str(data_file),
        "model": model, "loss": loss, "loss_name": objective.name, "steps": steps,
        "seed": seed, "batch_size": batch_size, "lr": lr, "width": width, "depth": depth,
        "force": force, "coisotropic": coisotropic, "x64": x64,
        "data": {"n_train": train_set.n_traj, "n_val": val_set.n_traj, "n_test": test.n_traj,
                 "t1": data.t0 + data.horizon, "dt": data.dt, "meta": data.meta},
    }
    log(f"model: {type(net).__name__} ({net.n_params()} parameters), loss: {objective.name}, "
        f"{steps} steps")
    result = fit(net, train_set, objective, val_data=val_set, steps=steps,
                 batch_size=batch_size, lr=lr, eval_every=max(1, min(250, steps // 10)),
                 seed=seed, progress=progress, checkpoint_dir=out, config=run)
    log(result.message + f" in {result.train_time:.1f} s")
    train_set.save(out / "train.npz", overwrite=True)
    test.save(out / "test.npz", overwrite=True)
    metrics = evaluate(result.model, test, sys, key=k_eval)
    metrics["train_time_s"] = result.train_time
    metrics["best_val_loss"] = result.best_val_loss
    metrics["stopped"] = result.stopped
    metrics["n_params"] = net.n_params()
    _write_json(out / "metrics.json", metrics)
    return metrics


def evaluate_dir(directory: Path, *, log=print) -> dict:
    """Re-evaluate the model of a ``sphnn train`` folder on its ``test.npz``."""
    import jax

    from .. import enable_x64
    from .. import systems as registry
    from .data import load_trajectories
    from .evaluate import evaluate
    from .train import CONFIG_FILE, CheckpointError, _write_json, load

    directory = Path(directory)
    cfg_path = directory / CONFIG_FILE
    if not cfg_path.exists():
        raise CheckpointError(f"{directory}: no {CONFIG_FILE}; not a `sphnn train` folder")
    try:
        cfg = json.loads(cfg_path.read_text())
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{cfg_path} is not valid JSON (corrupt?): {err}") from err
    if cfg.get("dtype") == "float64":
        enable_x64(True)
    model = load(directory)
    test_path = directory / "test.npz"
    if not test_path.exists():
        raise FileNotFoundError(f"{directory}: no test.npz to evaluate on")
    test = load_trajectories(test_path)
    run = cfg.get("run", {})
    sys = registry.get(run["system"], **run.get("params", {})) if run.get("system") else None
    metrics = evaluate(model, test, sys, key=jax.random.key(run.get("seed", 0)))
    old = directory / "metrics.json"
    if old.exists():
        previous = json.loads(old.read_text())
        for k in ("train_time_s", "best_val_loss", "stopped", "n_params"):
            if k in previous:
                metrics[k] = previous[k]
    _write_json(old, metrics)
    return metrics


def metrics_rows(metrics: dict) -> list[tuple[str, str]]:
    """``(name, value)`` rows for the metrics table."""
    names = [("model", "model"), ("state_mse", "state MSE (test rollout)"),
             ("energy_mse", "energy MSE"), ("mae", "mean absolute error"),
             ("mean_state_mse", "state MSE of the mean path"), ("best_val_loss", "best val loss"),
             ("train_time_s", "training time (s)"), ("n_params", "parameters"),
             ("n_test", "test trajectories"), ("stopped", "training stopped")]
    rows = []
    for key, label in names:
        if key in metrics:
            v = metrics[key]
            rows.append((label, f"{v:.4g}" if isinstance(v, float) else str(v)))
    if "sigma" in metrics:
        s = metrics["sigma"]
        rows.append(("σ learned / true", ", ".join(f"{a:.3g}/{b:.3g}" for a, b in
                                                   zip(s["std_learned"], s["std_true"],
                                                       strict=True))))
        rows.append(("ΣΣᵀ relative error", f"{s['rel_error']:.3g}"))
    if "law" in metrics:
        rows.append(("law: mean / var rel. error",
                     f"{metrics['law']['mean_rel_error']:.3g} / "
                     f"{metrics['law']['var_rel_error']:.3g}"))
    return rows
