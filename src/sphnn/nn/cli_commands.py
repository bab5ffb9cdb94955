"""The ``sphnn train`` and ``sphnn evaluate`` commands as plain functions
(the Typer shell in `sphnn.cli` only parses options and calls these).

``train`` writes ``OUT/``: ``config.json`` + ``model.eqx`` (a checkpoint that
`sphnn.nn.load` reads), ``history.json``, ``train.npz`` and ``test.npz``
(the data used), ``metrics.json`` (the test metrics) and ``report.html`` with
``loss.png`` (the metrics as tables and the loss curve, `sphnn.nn.train_report`).

One idea: the two learning commands of the command line, train and evaluate.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

from ..outputs import staged_output
from . import registry as names

# The names `sphnn train` offers: read from the one registry of the API.
MODELS = names.TRAINABLE_MODELS
STOCHASTIC_MODELS = names.STOCHASTIC_MODELS
LOSSES = names.TRAIN_LOSSES
DISSIPATION = ("momenta", "full", "none")
PAPER_LAM = 100.0  # λ of the paper's (uncentred) drift-diffusion loss
NOISY_ROUGHNESS = 0.1  # increments this rough are noise, not a smooth flow sampled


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


# The model options each `sphnn train --model` takes (constructor keyword → flag).
MODEL_OPTIONS = {
    "phnn": ("activation", "damping", "init_damping", "force_width", "force_depth"),
    "stochastic-phnn": ("activation", "J", "diffusion", "noise_dim", "state_dependent_noise",
                        "convention", "init_noise", "init_damping"),
    "mlp": ("activation",),
    "hnn": ("activation",),
}
OPTION_FLAGS = {"activation": "--activation", "damping": "--damping",
                "init_damping": "--init-damping", "force_width": "--forcing-width",
                "force_depth": "--forcing-depth", "J": "--structure",
                "diffusion": "--diffusion", "noise_dim": "--noise-dim",
                "state_dependent_noise": "--state-noise", "convention": "--convention",
                "init_noise": "--init-noise"}


def model_options(kind: str, options: dict | None) -> dict:
    """The set ``options`` (``None`` values dropped) as constructor keywords of
    ``--model kind``; an option that model does not take is refused by its flag."""
    options = {k: v for k, v in (options or {}).items() if v is not None}
    wrong = [OPTION_FLAGS.get(k, k) for k in options if k not in MODEL_OPTIONS[kind]]
    if wrong:
        takes = ", ".join(OPTION_FLAGS[k] for k in MODEL_OPTIONS[kind])
        raise ValueError(f"{', '.join(wrong)}: not an option of --model {kind} (it takes "
                         f"{takes})")
    if options.get("damping") == "none":
        options["damping"] = None
    return options


def _build_model(kind: str, n: int, *, width: int, depth: int, forcing: bool, t_scale: float,
                 coisotropic: bool, key, structure: dict | None = None,
                 options: dict | None = None):
    from . import HNN, PHNN, MLPField, StochasticPHNN

    structure = dict(structure or {})
    options = dict(options or {})
    if kind == "phnn":
        return PHNN(n, width=width, depth=depth, force=forcing, t_scale=t_scale, key=key,
                    hamiltonian=structure.get("hamiltonian"), **options)
    if kind == "stochastic-phnn":
        return StochasticPHNN(n, width=width, depth=depth, force=forcing, t_scale=t_scale,
                              coisotropic=coisotropic, key=key, **structure, **options)
    if kind == "mlp":
        return MLPField(n, width=width, depth=depth, time_dependent=forcing, t_scale=t_scale,
                        key=key, **options)
    if kind == "hnn":
        return HNN(n, width=width, depth=depth, key=key, **options)
    raise ValueError(f"--model must be one of {list(MODELS)}, got {kind!r}")


def _ported(net, inputs: str, data, model: str, *, width, depth, structure, key,
            port_mask: str | None = None):
    """``net``'s skeleton with an input port (``sphnn train --inputs``)."""
    from .ported import PortedPHNN

    if data.u is None:
        raise ValueError("--inputs needs recorded inputs: a data file with input columns "
                         "(u, u1.., or --input-columns NAMES) or an .npz with an array u")
    if model not in ("phnn", "stochastic-phnn"):
        raise ValueError(f"--inputs needs --model phnn or stochastic-phnn, got {model!r}")
    G = inputs
    if inputs not in ("default", "learned"):
        try:
            G = json.loads(inputs)
        except json.JSONDecodeError:
            raise ValueError(f"--inputs must be 'default', 'learned' or a JSON matrix such as "
                             f"'[[0], [1]]', got {inputs!r}") from None
    G_mask = None
    if port_mask is not None:
        try:
            G_mask = json.loads(port_mask)
        except json.JSONDecodeError:
            raise ValueError(f"--port-mask must be a JSON 0/1 matrix such as '[[0], [1]]', got "
                             f"{port_mask!r}") from None
    opts = dict(structure or {}) if model == "stochastic-phnn" else {
        k: v for k, v in (structure or {}).items() if k == "hamiltonian"}
    return PortedPHNN(data.state_dim, G=G, G_mask=G_mask, input_dim=data.u.shape[-1],
                      stochastic=model == "stochastic-phnn", width=width, depth=depth, key=key,
                      **opts)


def structure_options(n: int, *, dissipation: str = "momenta", separable: bool = False,
                      kinetic: str = "quadratic", mass: float | None = None) -> dict:
    """The known structure ``sphnn train`` imposes, as `StochasticPHNN`
    keyword arguments.

    ``dissipation``: ``"momenta"`` (``R = [[0, 0], [0, R_pp]]``: friction acts
    on the momenta, as in the PHNN of Desai et al.; needs ``x = (q, p)``),
    ``"full"`` (any PSD ``R``) or ``"none"``; ``separable``: ``H = T(p) + V(q)``
    with ``kinetic`` quadratic (``mass`` known, or learned) or learned."""
    from .models import Separable

    if dissipation not in DISSIPATION:
        raise ValueError(f"--dissipation must be one of {list(DISSIPATION)}, got "
                         f"{dissipation!r}")
    out: dict = {}
    if dissipation == "momenta":
        if n % 2:
            raise ValueError(f"--dissipation momenta needs x = (q, p) of even dimension, got "
                             f"{n} states; use --dissipation full")
        d = n // 2
        out["R_mask"] = [[float(i >= d and j >= d) for j in range(n)] for i in range(n)]
    elif dissipation == "none":
        out["damping"] = None
    if separable or mass is not None:
        out["hamiltonian"] = Separable(kinetic=kinetic, mass=mass)
    return out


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
    if kind == "rollout":  # training by simulation through sphnn.solve, windows of 1 time unit
        return losses.rollout_loss()
    if kind == "ekf":  # the default of stochastic models (nn.defaults.EKF_OPTIONS)
        from .defaults import ekf_loss

        return ekf_loss()
    if kind == "split":  # Strang-splitting transition likelihood (issue 12)
        return losses.LOSSES[kind]()
    raise ValueError(f"--loss must be one of {list(LOSSES)}, got {kind!r}")


def loss_with_options(kind: str, extra: dict, *, lam, alpha, lam_E, period, centred):
    """``--loss kind`` with ``--loss-option k=v`` settings: any keyword of the
    loss's factory in `sphnn.nn.registry.LOSSES` (unknown ones refused by
    name), over the options the other flags set."""
    import inspect

    from .defaults import EKF_OPTIONS

    factory = names.LOSSES[kind]
    params = inspect.signature(factory).parameters
    unknown = sorted(set(extra) - set(params))
    if unknown:
        raise ValueError(f"--loss-option {', '.join(unknown)}: not an option of --loss {kind}; "
                         f"it takes {sorted(params) or 'none'}")
    base = {"dd": dict(lam=lam, alpha=alpha, centred=centred),
            "ver": dict(lam_E=lam_E, period=period), "ekf": dict(EKF_OPTIONS)}.get(kind, {})
    return factory(**{**base, **extra})


def canonical_model(model: str, log=print) -> str:
    """The canonical model name (`sphnn.nn.registry.MODELS`): class names such
    as ``PHNN`` are accepted, the deprecated ``sphnn`` is mapped to
    ``stochastic-phnn`` with a warning."""
    if model == "sphnn":
        log(f"warning: --model {model} is deprecated (it is the package's name); "
            f"use --model stochastic-phnn")
    name = names.MODELS.canonical(model, warn=False) if model in names.MODELS else model
    if name not in MODELS:
        raise ValueError(f"--model must be one of {list(MODELS)}, got {model!r}")
    return name


def increment_statistics(data) -> dict:
    """How noisy a data set is, from its one-step increments ``ΔX`` and second
    differences ``δ²X = X_{k+1} − 2X_k + X_{k−1}``, per state component.

    For a smooth flow ``δ²X = O(Δt²)``; Brownian noise gives
    ``E[(δ²X)²] ≈ 2σ²Δt``. Returns ``roughness`` (``½E[(δ²X)²] / E[ΔX²]``: near
    0 for smooth data, near 1 when noise dominates the increments), the noise
    level ``sigma ≈ √(E[(δ²X)²] / 2Δt)`` and the drift's share of the raw second
    moment, ``drift_term = E[ΔX²]/Δt − σ²`` (≈ ``f²Δt``), which the paper's
    uncentred loss adds to ``ΣΣᵀ``."""
    import numpy as np

    x = np.asarray(data.x, float)
    dt = data.dt
    d1 = np.diff(x, axis=1)
    d2 = np.diff(x, n=2, axis=1)
    m1 = np.mean(d1**2, axis=(0, 1))
    m2 = np.mean(d2**2, axis=(0, 1))
    rough = 0.5 * m2 / np.maximum(m1, 1e-300)
    sigma2 = m2 / (2 * dt)
    drift_term = np.maximum(m1 / dt - sigma2, 0.0)
    return {"roughness": rough.tolist(), "sigma": np.sqrt(sigma2).tolist(),
            "drift_term": drift_term.tolist(), "sigma2": sigma2.tolist(), "dt": dt}


def _noise_notes(data, net, *, loss: str, centred: bool, names, log) -> list[str]:
    """Say what a model does with noisy data: a deterministic one ignores the
    noise; the uncentred loss biases ΣΣᵀ by ffᵀΔt (warn with the numbers)."""
    from .defaults import DRIFT_BIAS_WARNING

    stats = increment_statistics(data)
    noisy = [j for j, r in enumerate(stats["roughness"]) if r > NOISY_ROUGHNESS]
    notes = []
    if noisy and not getattr(net, "is_stochastic", False):
        what = ", ".join(f"{names[j]}: σ ≈ {stats['sigma'][j]:.3g} "
                         f"({100 * stats['roughness'][j]:.0f} % of the increments' variance)"
                         for j in noisy)
        notes.append(f"note: the data look noisy ({what}); {type(net).__name__} is "
                     f"deterministic: it fits the mean flow and ignores the noise. Use "
                     f"--model stochastic-phnn to learn the noise Σ as well")
    if getattr(net, "is_stochastic", False) and loss == "dd" and not centred:
        biased = [j for j in range(len(names))
                  if stats["drift_term"][j] > DRIFT_BIAS_WARNING * stats["sigma2"][j]]
        if biased:
            each = "; ".join(
                f"{names[j]}: ffᵀΔt ≈ {stats['drift_term'][j]:.3g} against ΣΣᵀ ≈ "
                f"{stats['sigma2'][j]:.3g}, so σ_{names[j]} ≈ "
                f"{math.sqrt(stats['sigma2'][j] + stats['drift_term'][j]):.3g} instead of "
                f"≈ {math.sqrt(stats['sigma2'][j]):.3g}" for j in biased)
            notes.append(f"warning: the uncentred drift-diffusion loss (the paper's) fits "
                         f"ΔXΔXᵀ/Δt = ΣΣᵀ + ffᵀΔt, and on these data the drift term is not "
                         f"small ({each}); --centred removes this bias")
    for line in notes:
        log(line)
    return notes


def _state_names(n: int, meta: dict) -> list[str]:
    from ..tabular import state_names

    cols = (meta.get("columns") or {}).get("state")
    return list(cols) if cols and len(cols) == n else state_names(n)


def eval_key(seed: int):
    """The key ``train`` evaluates with (``evaluate`` uses the same: same numbers)."""
    import jax

    return jax.random.split(jax.random.key(seed), 4)[3]


# Built in a temporary sibling of OUT and swapped in on success (sphnn.outputs).
@staged_output(out="out", force="overwrite", inputs=("data_file",), command="sphnn train",
               known=("config.json", "model.eqx", "history.json", "train.npz", "test.npz",
                      "metrics.json", "report.html", "loss.png"))
def train(
    *,
    out: Path,
    system: str | None = None,
    settings: dict | None = None,
    data_file: Path | None = None,
    columns: dict | None = None,
    model: str = "phnn",
    loss: str | None = None,
    steps: int | None = None,
    seed: int = 0,
    n_traj: int | None = None,
    n_test: int | None = None,
    t1: float | None = None,
    dt: float | None = None,
    batch_size: int | None = None,
    lr: float | None = None,
    width: int = 64,
    depth: int = 2,
    lam: float | None = None,
    alpha: float = 1e-5,
    lam_E: float = 1.0,
    centred: bool | None = None,
    coisotropic: bool = False,
    dissipation: str | None = None,
    separable: bool = False,
    kinetic: str = "quadratic",
    mass: float | None = None,
    forcing: bool | None = None,
    period: float | None = None,
    options: dict | None = None,
    loss_options: dict | None = None,
    x64: bool = False,
    overwrite: bool = False,
    progress: bool | None = None,
    inputs: str | None = None,
    port_mask: str | None = None,
    log=print,
) -> dict:
    """Generate (``system``) or load (``data_file``, read with the CSV
    ``columns`` options of `sphnn.nn.load_trajectories`) data, train,
    evaluate, and write the output folder. Returns the test metrics.

    Unset options take the defaults of `sphnn.nn.defaults`: for a
    stochastic model the EKF transition likelihood, 4000 steps on batches of
    4096; for a deterministic one ``qp``, 2000 steps on batches of 256.

    ``inputs``: learn a part with an input port from the recorded inputs
    (`sphnn.nn.PortedPHNN`): ``"default"`` (``G = [0; I]``),
    ``"learned"`` or a JSON matrix ``G``; with ``system`` the data are
    generated under a multisine excitation."""
    from .. import enable_x64
    from .. import systems as registry
    from . import defaults
    from .data import generate, load_trajectories, uniform
    from .evaluate import evaluate
    from .train import fit, write_json
    from .train_report import write_report

    if (system is None) == (data_file is None):
        raise ValueError("give exactly one of --system NAME or --data FILE")
    model = canonical_model(model, log)
    stochastic = model in STOCHASTIC_MODELS
    if loss is None:
        loss = defaults.STOCHASTIC_LOSS if stochastic else defaults.DETERMINISTIC_LOSS
    if loss not in LOSSES:
        raise ValueError(f"--loss must be one of {list(LOSSES)}, got {loss!r}")
    centred = defaults.STOCHASTIC_CENTRED if centred is None else bool(centred)
    if lam is None:
        lam = defaults.STOCHASTIC_LAM if centred else PAPER_LAM
    if batch_size is None:
        batch_size = defaults.STOCHASTIC_BATCH if stochastic else defaults.BATCH
    lr = defaults.LR if lr is None else lr
    if steps is None:
        steps = defaults.STOCHASTIC_STEPS if stochastic else defaults.STEPS
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{out} exists and is not empty; pass --force to replace it")
        shutil.rmtree(out)
    if x64:  # never switch it off: the caller's process may rely on float64
        enable_x64(True)
    import jax

    key = jax.random.key(seed)
    k_data, k_test, k_model, _ = jax.random.split(key, 4)
    params = dict(settings or {})
    truth = None
    if system is not None:
        truth = registry.get(system, **params)
        d = DATA_DEFAULTS.get(system, GENERIC)
        n_traj = d.n_traj if n_traj is None else n_traj
        n_test = d.n_test if n_test is None else n_test
        t1 = d.t1 if t1 is None else t1
        dt = d.dt if dt is None else dt
        sampler = uniform(d.low, d.high)
        log(f"data: {system} {params or ''}: {n_traj} trajectories (+{n_test} test), "
            f"x0 ~ U[{d.low:g}, {d.high:g}]^{truth.state_dim}, t in [0, {t1:g}], dt = {dt:g}")
        exc = "multisine" if inputs is not None else None
        data = generate(truth, n_traj, t1, dt, key=k_data, x0=sampler, excitation=exc)
        test = generate(truth, n_test, t1, dt, key=k_test, x0=sampler, excitation=exc)
        train_set, val_set = data.split((0.8, 0.2), seed=seed)
        period = d.period if period is None else period
        if forcing is None:
            forcing = truth.control is not None
    else:
        data = load_trajectories(data_file, **(columns or {}))
        if data.n_traj < 3:
            raise ValueError(f"{data_file}: need at least 3 trajectories to split into "
                             f"train/validation/test, got {data.n_traj}")
        train_set, val_set, test = data.split((0.8, 0.1, 0.1), seed=seed)
        period = 2 * math.pi if period is None else period
        forcing = bool(forcing)
        log(f"data: {data_file}: {data.n_traj} trajectories × {data.n_times} times × "
            f"{data.state_dim} states {_state_names(data.state_dim, data.meta)}; split "
            f"{train_set.n_traj}/{val_set.n_traj}/{test.n_traj}; derivatives "
            f"{data.meta.get('derivatives')}")
        if data.u is not None and inputs is None:
            log(f"warning: the input columns {data.meta['columns']['input']} were read, but the "
                f"models learn a force F(t) (--forcing), not a response to measured inputs: "
                f"training ignores them")
    if model in ("mlp", "hnn") and (separable or mass is not None):
        raise ValueError(f"--separable/--mass need a port-Hamiltonian model (phnn or "
                         f"stochastic-phnn), got --model {model}")
    if dissipation is None:  # friction on the momenta when x = (q, p), else any PSD R
        dissipation = "momenta" if data.state_dim % 2 == 0 else "full"
    elif model != "stochastic-phnn":
        raise ValueError(f"--dissipation applies to --model stochastic-phnn (the PHNN's "
                         f"damping acts on the momenta by construction), got --model {model}")
    structure = (structure_options(data.state_dim, dissipation=dissipation,
                                   separable=separable, kinetic=kinetic, mass=mass)
                 if model == "stochastic-phnn" else
                 {"hamiltonian": structure_options(data.state_dim, dissipation="full",
                                                   separable=separable, kinetic=kinetic,
                                                   mass=mass).get("hamiltonian")})
    options = model_options(model, options)
    net = _build_model(model, data.state_dim, width=width, depth=depth, forcing=forcing,
                       t_scale=max(data.horizon, 1e-12), coisotropic=coisotropic, key=k_model,
                       structure=structure, options=options)
    if inputs is not None:
        net = _ported(net, inputs, data, model, width=width, depth=depth, structure=structure,
                      key=k_model, port_mask=port_mask)
    elif port_mask is not None:
        raise ValueError("--port-mask needs --inputs (the port it masks)")
    objective = _build_loss(loss, lam=lam, alpha=alpha, lam_E=lam_E, period=period,
                            centred=centred)
    if loss_options:
        objective = loss_with_options(loss, loss_options, lam=lam, alpha=alpha, lam_E=lam_E,
                                      period=period, centred=centred)
    notes = _noise_notes(train_set, net, loss=loss, centred=centred,
                         names=_state_names(data.state_dim, data.meta), log=log)
    run = {
        "command": "train", "system": system, "params": params,
        "data_file": None if data_file is None else str(data_file),
        "columns": columns or {},
        "model": model, "loss": loss, "loss_name": objective.name, "steps": steps,
        "seed": seed, "batch_size": batch_size, "lr": lr, "width": width, "depth": depth,
        "lam": lam, "centred": centred, "dissipation": dissipation, "separable": separable,
        "forcing": forcing, "period": period, "options": options,
        "coisotropic": coisotropic, "x64": x64, "notes": notes,
        "data": {"n_train": train_set.n_traj, "n_val": val_set.n_traj, "n_test": test.n_traj,
                 "t1": data.t0 + data.horizon, "dt": data.dt, "meta": data.meta},
    }
    log(f"model: {type(net).__name__} ({net.n_params()} parameters), loss: {objective.name}, "
        f"{steps} steps, batch {batch_size}, lr {lr:g}")
    result = fit(net, train_set, objective, val_data=val_set, steps=steps,
                 batch_size=batch_size, lr=lr, eval_every=max(1, min(250, steps // 10)),
                 seed=seed, progress=progress, checkpoint_dir=out, config=run)
    log(result.message + f" in {result.train_time:.1f} s")
    train_set.save(out / "train.npz", overwrite=True)
    test.save(out / "test.npz", overwrite=True)
    # a ported model is driven by the test's recorded inputs in every rollout
    metrics = evaluate(result.model, test, truth, key=eval_key(seed))
    if inputs is not None:
        metrics["port"] = inputs
    if forcing and hasattr(result.model, "force"):
        metrics["forcing"] = forcing_samples(result.model, test)
    metrics["train_time_s"] = result.train_time
    metrics["best_val_loss"] = result.best_val_loss
    metrics["stopped"] = result.stopped
    metrics["n_params"] = net.n_params()
    write_json(out / "metrics.json", metrics)
    write_report(out, run=run, metrics=metrics, history=result.history,
                 summary=metrics_rows(metrics))
    return metrics


def evaluate_dir(directory: Path, *, data_file: Path | None = None, columns: dict | None = None,
                 seed: int | None = None, reference: str | None = None,
                 settings: dict | None = None, out_file: Path | None = None,
                 overwrite: bool = False, log=print) -> dict:
    """Evaluate the model of a ``sphnn train`` folder.

    By default on its ``test.npz`` with the run's seed and reference system:
    the numbers ``train`` printed, exactly (and ``metrics.json`` is rewritten
    with them). ``data_file``: your own trajectories instead (all of them);
    ``seed``: another key for the stochastic rollouts; ``reference`` (a name from
    ``sphnn systems``, with ``settings``): the true system to compare against
    (σ, drift, energy). Results for other data, seed or reference are written
    only to ``out_file`` (a ``.json``), never over the run's ``metrics.json``."""
    from .. import enable_x64
    from .. import systems as registry
    from .data import load_trajectories
    from .evaluate import evaluate
    from .train import CONFIG_FILE, CheckpointError, load, write_json

    directory = Path(directory)
    cfg_path = directory / CONFIG_FILE
    if not cfg_path.exists():
        raise CheckpointError(f"{directory}: no {CONFIG_FILE}; not a `sphnn train` folder")
    try:
        cfg = json.loads(cfg_path.read_text())
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{cfg_path} is not valid JSON (corrupt?): {err}") from err
    if out_file is not None:
        out_file = Path(out_file)
        if out_file.suffix != ".json":
            raise ValueError(f"--out must name a .json file, got {str(out_file)!r}")
        if out_file.exists() and not overwrite:
            raise FileExistsError(f"{out_file} exists; pass --force to replace it")
    if cfg.get("dtype") == "float64":
        enable_x64(True)
    model = load(directory)
    run = cfg.get("run", {})
    if data_file is None:
        test_path = directory / "test.npz"
        if not test_path.exists():
            raise FileNotFoundError(f"{directory}: no test.npz to evaluate on")
        test = load_trajectories(test_path)
    else:
        test = load_trajectories(data_file, **(columns or {}))
        log(f"data: {data_file}: {test.n_traj} trajectories × {test.n_times} times")
    if test.state_dim != model.state_dim:
        raise ValueError(f"the model has {model.state_dim} states but the data "
                         f"{test.state_dim}")
    if reference is not None:
        truth = registry.get(reference, **(settings or {}))
    elif settings:
        raise ValueError("--set needs --reference SYSTEM (the true system it parametrises)")
    else:
        truth = registry.get(run["system"], **run.get("params", {})) if run.get("system") else None
    own_seed = run.get("seed", 0)
    seed = own_seed if seed is None else seed
    metrics = evaluate(model, test, truth, key=eval_key(seed))
    same_run = data_file is None and seed == own_seed and reference is None
    old = directory / "metrics.json"
    if same_run and old.exists():
        previous = json.loads(old.read_text())
        for k in ("train_time_s", "best_val_loss", "stopped", "n_params"):
            if k in previous:
                metrics[k] = previous[k]
        write_json(old, metrics)
    if out_file is not None:
        write_json(out_file, metrics)
    return metrics


def forcing_samples(model, data, n: int = 201) -> dict:
    """The learned force ``F_θ(t)`` on ``n`` times of ``data``'s window (what
    ``sphnn train --forcing`` learned; compare it with the true forcing)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    t = np.linspace(float(data.t0), float(data.t0 + data.horizon), n)
    F = np.asarray(jax.vmap(model.force)(jnp.asarray(t)))
    return {"t": t.tolist(), "F": F.tolist(), "rms": float(np.sqrt(np.mean(F**2)))}


def metrics_rows(metrics: dict) -> list[tuple[str, str]]:
    """``(name, value)`` rows for the metrics table."""
    names = [("model", "model"), ("state_mse", "state MSE (test rollout)"),
             ("energy_mse", "energy MSE"), ("mae", "mean absolute error"),
             ("mean_state_mse", "state MSE of the mean path"), ("best_val_loss", "best val loss"),
             ("train_time_s", "training time (s)"), ("n_params", "parameters"),
             ("n_test", "test trajectories"), ("stopped", "training stopped"),
             ("inputs", "inputs in the rollouts")]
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
    if "drift" in metrics:
        rows.append(("drift relative RMS error", f"{metrics['drift']['rel_error']:.3g}"))
    if "law" in metrics:
        law = metrics["law"]
        if law.get("mean_rel_error") is not None:
            rows.append((f"law per initial state vs {law.get('truth')}: mean / var rel. error",
                         f"{law['mean_rel_error']:.3g} / {law['var_rel_error']:.3g}"))
        if "calibration" in law:
            rows.append(("data in the model's 95 % band", f"{100 * law['coverage']:.1f} %"))
    return rows
