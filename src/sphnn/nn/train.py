"""Training: :func:`fit` (Optax, minibatches, validation, early stopping,
NaN/divergence guards, Rich progress), checkpoints and :func:`load`.

The update is one pure function ``(params, opt_state, key) -> ...`` jitted with
``eqx.filter_jit``; ``eval_every`` updates run inside one ``lax.scan`` call, so
Python is entered once per evaluation, not once per step. A step whose loss or
gradient is not finite is *not applied* (the parameters stay the last good
ones) and stops training.

Checkpoints are a folder with ``model.eqx`` (``eqx.tree_serialise_leaves``) and
``config.json`` (model class and constructor arguments, dtype, the leaves'
size and SHA-256): never pickle. A truncated, corrupt or mismatched checkpoint
raises :class:`CheckpointError` saying which.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..filemodes import honour_umask
from .data import Dataset, make_batch, sample_indices
from .defaults import LR as DEFAULT_LR
from .losses import Loss
from .models import MODELS

CHECKPOINT_FORMAT = "sphnn.nn checkpoint"
CHECKPOINT_VERSION = 1
LEAVES_FILE = "model.eqx"
CONFIG_FILE = "config.json"


class CheckpointError(ValueError):
    """A checkpoint folder that cannot be read back: missing, truncated, corrupt
    or not matching its config."""


@dataclass
class FitResult:
    """What :func:`fit` returns.

    ``model``: the parameters with the best validation loss (the last good
    ones when there is no validation, or when training stopped on a NaN or a
    divergence before any validation); ``last_model``: the last good
    parameters; ``history``: lists per evaluation (``step``, ``train_loss``,
    ``val_loss``, ``lr``, ``time`` in seconds since the start); ``stopped``:
    ``"completed"``, ``"early_stopping"``, ``"nan"`` or ``"divergence"``."""

    model: eqx.Module
    last_model: eqx.Module
    history: dict
    best_step: int
    best_val_loss: float
    stopped: str
    message: str
    train_time: float
    steps_done: int
    extra: dict = field(default_factory=dict)


def _schedule(lr: float | Callable, schedule: str, steps: int, warmup: int):
    if callable(lr):
        return lr
    if schedule == "constant":
        base = optax.constant_schedule(lr)
    elif schedule == "cosine":
        base = optax.cosine_decay_schedule(lr, max(1, steps - warmup), alpha=1e-2)
    elif schedule == "exponential":
        base = optax.exponential_decay(lr, max(1, steps - warmup), decay_rate=1e-2)
    else:
        raise ValueError(
            f"schedule must be 'constant', 'cosine' or 'exponential' (or lr a callable), "
            f"got {schedule!r}"
        )
    if warmup:
        return optax.join_schedules([optax.linear_schedule(0.0, lr, warmup), base], [warmup])
    return base


def fit(
    model: eqx.Module,
    data: Dataset,
    loss: Loss,
    *,
    steps: int = 2000,
    batch_size: int = 256,
    lr: float | Callable = DEFAULT_LR,
    schedule: str = "cosine",
    warmup: int = 0,
    optimizer: optax.GradientTransformation | str | None = None,
    weight_decay: float = 0.0,
    clip_norm: float | None = None,
    val_data: Dataset | None = None,
    val_fraction: float = 0.0,
    val_loss: Loss | None = None,
    val_samples: int = 8192,
    eval_every: int = 100,
    patience: int | None = None,
    min_delta: float = 0.0,
    divergence: float = 1e4,
    seed: int = 0,
    progress: bool | None = None,
    checkpoint_dir: str | os.PathLike | None = None,
    config: dict | None = None,
    callback: Callable | None = None,
) -> FitResult:
    """Train ``model`` on ``data`` with ``loss``.

    Parameters
    ----------
    steps: optimiser updates; ``batch_size`` samples (transitions) each, drawn
        uniformly with replacement over all trajectories and times (the whole
        set when ``batch_size`` is at least its size).
    lr, schedule, warmup: learning rate and its schedule (``"cosine"`` decays to
        1 % over ``steps``; ``"constant"``; ``"exponential"``) or ``lr`` a
        callable ``step -> lr``.
    optimizer: an Optax transformation replacing the default Adam (``AdamW``
        when ``weight_decay > 0``; weight decay is off by default because it
        biases the learned damping); ``clip_norm`` clips the global gradient.
        ``optimizer="lbfgs"``: full-batch L-BFGS with a zoom line search (Optax),
        a polishing phase after Adam (``lr``/``schedule`` are then unused).
    val_data / val_fraction: validation trajectories (given, or split off
        ``data`` by trajectory); ``val_loss`` (default ``loss``) is evaluated
        every ``eval_every`` steps on up to ``val_samples`` fixed samples.
    patience: early stopping after this many evaluations without an
        improvement of the validation loss by more than ``min_delta``
        (relative).
    divergence: stop when the training loss rises above the best one seen by
        more than ``(divergence − 1) · |best|`` (for a positive loss: exceeds
        ``divergence`` times the best; losses such as a log-likelihood may be
        negative); the parameters revert to the best ones.
    checkpoint_dir: save the best model there (``model.eqx`` + ``config.json``)
        at each improvement, and ``history.json`` at the end; ``config`` is
        stored alongside (e.g. the data and training settings).
    callback: ``callback(step, record)`` after each evaluation.
    """
    if steps < 1:
        raise ValueError(f"steps must be ≥ 1, got {steps}")
    if not isinstance(loss, Loss):
        loss = Loss(loss, name=getattr(loss, "__name__", "loss"))
    val_loss = loss if val_loss is None else val_loss
    if val_data is None and val_fraction > 0:
        data, val_data = data.split((1 - val_fraction, val_fraction), seed=seed)
    _check_needs(loss, data, "training")
    if val_data is not None:
        _check_needs(val_loss, val_data, "validation")
    _check_fit_inputs(model, data, val_data, batch_size, lr)

    window = loss.window_steps(data.dt)
    if window > data.n_times - 2:
        window = max(1, data.n_times - 2)
    arrays = _arrays(data)
    ii, kk = sample_indices(data, window)
    n_samples = int(ii.shape[0])
    if n_samples < 1:
        raise ValueError(f"fit: the training data has no transitions to learn from "
                         f"({data.n_traj} trajectories × {data.n_times} times); expected at "
                         f"least 2 times per trajectory")
    full_batch = batch_size >= n_samples
    B = n_samples if full_batch else int(batch_size)

    lbfgs = isinstance(optimizer, str) and optimizer == "lbfgs"
    if isinstance(optimizer, str) and not lbfgs:
        raise ValueError(f"optimizer must be an Optax transformation or 'lbfgs', got {optimizer!r}")
    if lbfgs:  # deterministic full-batch quasi-Newton (a polishing phase)
        full_batch, B = True, n_samples
        optimizer = optax.lbfgs(memory_size=20)
    sched = _schedule(lr, schedule, steps, warmup)
    if optimizer is None:
        optimizer = (optax.adamw(sched, weight_decay=weight_decay) if weight_decay
                     else optax.adam(sched))
    if clip_norm is not None:
        optimizer = optax.chain(optax.clip_by_global_norm(clip_norm), optimizer)

    params, static = eqx.partition(model, eqx.is_inexact_array)
    opt_state = optimizer.init(params)

    def loss_of(p, batch, fn=loss):
        return fn(eqx.combine(p, static), batch)

    def get_batch(key, step):
        if full_batch:
            sel = jnp.arange(n_samples)
            if loss.n_windows and not lbfgs:  # a different set of windows each step
                sel = jax.random.permutation(key, n_samples)
        else:
            sel = jax.random.randint(key, (B,), 0, n_samples)
        return make_batch(arrays, ii[sel], kk[sel], window, loss.n_windows,
                          progress=step / steps)

    @eqx.filter_jit
    def run_chunk(params, opt_state, key, step0, n):
        def one(carry, k):
            p, s, good, bad = carry
            batch = get_batch(jax.random.fold_in(key, k), k)
            if lbfgs:
                f = lambda q: loss_of(q, batch)
                value, grads = optax.value_and_grad_from_state(f)(p, state=s)
                updates, s_new = optimizer.update(grads, s, p, value=value, grad=grads,
                                                  value_fn=f)
            else:
                value, grads = jax.value_and_grad(loss_of)(p, batch)
                updates, s_new = optimizer.update(grads, s, p)
            p_new = eqx.apply_updates(p, updates)
            finite = jnp.isfinite(value) & _tree_finite(grads)
            ok = finite & ~bad
            good = _select(ok, p, good)  # the last parameters with a finite loss
            p = _select(ok, p_new, p)
            s = _select(ok, s_new, s)
            bad = bad | ~finite
            return (p, s, good, bad), jnp.where(finite, value, jnp.nan)

        (params, opt_state, good, bad), values = jax.lax.scan(
            one, (params, opt_state, params, jnp.array(False)), step0 + jnp.arange(n))
        return params, opt_state, good, bad, values

    val_eval = None
    if val_data is not None:
        v_arrays = _arrays(val_data)
        v_window = min(window, max(1, val_data.n_times - 2)) if window else 0
        vi, vk = sample_indices(val_data, v_window)
        rng = np.random.default_rng(seed + 1)
        if vi.shape[0] > val_samples:
            pick = jnp.asarray(np.sort(rng.choice(vi.shape[0], val_samples, replace=False)))
            vi, vk = vi[pick], vk[pick]
        perm = jnp.asarray(rng.permutation(vi.shape[0]))  # varied windows first
        v_batch = make_batch(v_arrays, vi[perm], vk[perm], v_window, val_loss.n_windows)

        @eqx.filter_jit
        def val_eval(params):
            return loss_of(params, v_batch, val_loss)

    history: dict[str, list] = {"step": [], "train_loss": [], "val_loss": [], "lr": [],
                                "time": []}
    key = jax.random.key(seed)
    best = (math.inf, params, 0)
    best_train = math.inf
    last_good = params
    stopped, message = "completed", f"completed {steps} steps"
    stale, reference = 0, math.inf
    done = 0
    start = time.perf_counter()
    if checkpoint_dir is not None:
        checkpoint_dir = Path(checkpoint_dir)
    show = _interactive() if progress is None else bool(progress)
    bar = _Bar(steps, show, f"fit ({loss.name})")
    with bar:
        while done < steps:
            n = min(eval_every, steps - done)
            new_params, new_state, good, bad, values = run_chunk(params, opt_state, key,
                                                                 jnp.asarray(done), n)
            values = np.asarray(values)
            bad = bool(bad)
            finite_vals = values[np.isfinite(values)]
            train = float(finite_vals.mean()) if finite_vals.size else math.nan
            params, opt_state = new_params, new_state
            if bad:
                first = int(np.flatnonzero(~np.isfinite(values))[0])
                done += first
                params = last_good = good
                stopped = "nan"
                message = (f"stopped at step {done}: the loss or a gradient became NaN/Inf; "
                           f"kept the last good parameters")
                bar.advance(n)
            else:
                done += n
                last_good = params
                bar.advance(n)
            val = float(val_eval(params)) if (val_eval is not None and not bad) else math.nan
            history["step"].append(done)
            history["train_loss"].append(train)
            history["val_loss"].append(val)
            history["lr"].append(math.nan if lbfgs else float(sched(done)))
            history["time"].append(time.perf_counter() - start)
            bar.describe(f"fit ({loss.name}) train {train:.3g}"
                         + (f" val {val:.3g}" if math.isfinite(val) else ""))
            if callback is not None:
                callback(done, {k: v[-1] for k, v in history.items()})
            if bad:
                break
            if math.isfinite(train):
                if _diverged(train, best_train, divergence):
                    stopped = "divergence"
                    message = (f"stopped at step {done}: training loss {train:.3g} rose above "
                               f"the best {best_train:.3g} by more than {divergence:g} − 1 "
                               f"times its size; reverted to the best parameters")
                    break
                best_train = min(best_train, train)
            score = val if val_eval is not None else train
            if math.isfinite(score) and (score < best[0] or val_eval is None):
                best = (score, params, done)
                if checkpoint_dir is not None:
                    save(checkpoint_dir, eqx.combine(params, static), config=config)
            if math.isfinite(score) and score < reference * (1 - min_delta):
                reference, stale = score, 0
            else:
                stale += 1
                if patience is not None and stale >= patience:
                    stopped = "early_stopping"
                    message = (f"early stopping at step {done}: no validation improvement in "
                               f"{patience} evaluations (best {best[0]:.3g} at step {best[2]})")
                    break
    train_time = time.perf_counter() - start
    best_params = best[1] if best[0] < math.inf else last_good
    best_model = eqx.combine(best_params, static)
    last_model = eqx.combine(last_good, static)
    if checkpoint_dir is not None:
        if best[0] == math.inf:
            save(checkpoint_dir, best_model, config=config)
        _write_json(checkpoint_dir / "history.json", {**history, "stopped": stopped,
                                                       "message": message,
                                                       "best_step": best[2],
                                                       "train_time": train_time})
    return FitResult(model=best_model, last_model=last_model, history=history,
                     best_step=best[2], best_val_loss=best[0], stopped=stopped,
                     message=message, train_time=train_time, steps_done=done)


def _check_fit_inputs(model, data: Dataset, val_data, batch_size, lr) -> None:
    """Named errors for what would otherwise fail deep inside JAX (``dot_general``)
    or train silently on nothing: model/data dimensions, empty data, the
    batch size and a non-finite learning rate."""
    n = getattr(model, "state_dim", None)
    for what, d in (("training", data), ("validation", val_data)):
        if d is None:
            continue
        if d.n_traj < 1:
            raise ValueError(f"fit: the {what} data is empty (0 trajectories)")
        if n is not None and d.state_dim != n:
            raise ValueError(f"fit: the model has state_dim = {n} but the {what} data has "
                             f"{d.state_dim} state components")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int | np.integer) \
            or batch_size < 1:
        raise ValueError(f"batch_size must be an integer ≥ 1, got {batch_size!r}")
    if not callable(lr) and not (math.isfinite(float(lr)) and float(lr) > 0):
        raise ValueError(f"lr must be a finite number > 0 (or a schedule), got {lr!r}")


def _diverged(train: float, best: float, divergence: float) -> bool:
    """Whether ``train`` rose above ``best`` by more than ``(divergence − 1)|best|``
    (scale-free and right for negative losses, unlike ``train > divergence · best``)."""
    return best < math.inf and train - best > (divergence - 1) * abs(best)


def _check_needs(loss: Loss, data: Dataset, what: str):
    for need in loss.needs:
        if getattr(data, need) is None:
            raise ValueError(f"{loss.name} needs {need!r} in the {what} data, which has none")


def _arrays(data: Dataset) -> Dataset:
    return Dataset(jnp.asarray(data.t), jnp.asarray(data.x),
                   None if data.dx is None else jnp.asarray(data.dx),
                   None if data.energy is None else jnp.asarray(data.energy), meta={},
                   u=None if data.u is None else jnp.asarray(data.u))


def _tree_finite(tree):
    leaves = jax.tree_util.tree_leaves(tree)
    if not leaves:
        return jnp.array(True)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def _select(pred, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def _interactive() -> bool:
    return sys.stderr.isatty()


class _Bar:
    """A Rich progress bar that is a no-op when disabled."""

    def __init__(self, total: int, enabled: bool, label: str):
        self.total, self.enabled, self.label = total, enabled, label

    def __enter__(self):
        if self.enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), TimeElapsedColumn(),
                                 TimeRemainingColumn(), transient=False)
            self._bar.__enter__()
            self._task = self._bar.add_task(self.label, total=self.total)
        return self

    def advance(self, k):
        if self.enabled:
            self._bar.advance(self._task, k)

    def describe(self, text):
        if self.enabled:
            self._bar.update(self._task, description=text)

    def __exit__(self, *exc):
        if self.enabled:
            self._bar.__exit__(*exc)


# --------------------------------------------------------------- checkpoints
def _dtype_of(model) -> str:
    leaves = jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_inexact_array))
    return str(leaves[0].dtype) if leaves else "float32"


def save(directory: str | os.PathLike, model: eqx.Module, *, config: dict | None = None) -> Path:
    """Write a checkpoint folder: ``model.eqx`` (the leaves, by
    ``eqx.tree_serialise_leaves``) and ``config.json`` (``model.class``,
    ``model.kwargs``, ``dtype``, the leaves' byte size and SHA-256, plus
    ``config`` under ``"run"``).

    The pair is replaced as one unit: both files are written in full to
    temporaries first, the new config is kept as ``config.json.pending`` while
    the two renames run (with Ctrl-C deferred), so an interrupt or a crash at
    any point leaves a pair that :func:`load` reads (the old one, or the new
    one through the pending config), and no temporary file behind."""
    name = type(model).__name__
    if name not in MODELS or not hasattr(model, "config"):
        raise TypeError(f"save: {name} is not one of the sphnn.nn models {sorted(MODELS)}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for stale in directory.glob(".*.partial-*"):  # left by a killed process
        stale.unlink(missing_ok=True)
    from .. import __version__

    leaves_tmp = cfg_tmp = None
    try:
        fd, leaves_tmp = tempfile.mkstemp(prefix=f".{LEAVES_FILE}.partial-", dir=directory)
        os.close(fd)
        eqx.tree_serialise_leaves(leaves_tmp, model)
        honour_umask(leaves_tmp)  # mkstemp makes 0600
        blob = Path(leaves_tmp).read_bytes()
        cfg = {
            "format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION,
            "model": {"class": name, "kwargs": model.config()},
            "dtype": _dtype_of(model), "n_params": model.n_params(),
            "leaves": {"file": LEAVES_FILE, "bytes": len(blob),
                       "sha256": hashlib.sha256(blob).hexdigest()},
            "sphnn_version": __version__,
        }
        if config:
            cfg["run"] = config
        fd, cfg_tmp = tempfile.mkstemp(prefix=f".{CONFIG_FILE}.partial-", dir=directory)
        honour_umask(cfg_tmp)
        with os.fdopen(fd, "w") as f:
            json.dump(cfg, f, indent=2, default=_json_default)
            f.flush()
            os.fsync(f.fileno())
        with _interrupts_deferred():
            pending = directory / PENDING_FILE
            os.replace(cfg_tmp, pending)
            cfg_tmp = None
            os.replace(leaves_tmp, directory / LEAVES_FILE)
            leaves_tmp = None
            os.replace(pending, directory / CONFIG_FILE)
    finally:
        for tmp in (leaves_tmp, cfg_tmp):
            if tmp is not None and os.path.exists(tmp):
                os.remove(tmp)
    return directory


PENDING_FILE = CONFIG_FILE + ".pending"


class _interrupts_deferred:
    """Hold back SIGINT (Ctrl-C) for the few renames that commit a checkpoint,
    then deliver it; a no-op outside the main thread."""

    def __enter__(self):
        import signal
        import threading

        self._old = None
        self._hit = False
        if threading.current_thread() is threading.main_thread():
            def hold(signum, frame):
                self._hit = True

            self._old = signal.signal(signal.SIGINT, hold)
        return self

    def __exit__(self, *exc):
        import signal

        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            if self._hit:
                raise KeyboardInterrupt
        return False


# Bounds of the integer constructor arguments a checkpoint may ask for: a
# crafted config.json (width = 10⁹, or −3) is refused before anything is built.
_INT_LIMITS = {"state_dim": (1, 1 << 20), "width": (1, 1 << 16), "depth": (0, 64),
               "force_width": (1, 1 << 16), "force_depth": (0, 64), "noise_dim": (1, 1 << 20)}


def _check_kwargs(cfg_path, cls_name, kwargs) -> None:
    import inspect

    if not isinstance(kwargs, dict):
        raise CheckpointError(f"{cfg_path}: model.kwargs must be a JSON object, got "
                              f"{type(kwargs).__name__}")
    params = inspect.signature(MODELS[cls_name]).parameters
    unknown = sorted(set(kwargs) - set(params) - {"key"})
    if unknown or "key" in kwargs:
        raise CheckpointError(f"{cfg_path}: {cls_name} takes no argument(s) "
                              f"{unknown or ['key']}; expected some of "
                              f"{sorted(set(params) - {'key'})}")
    for k, v in kwargs.items():
        if k in _INT_LIMITS and v is not None:
            lo, hi = _INT_LIMITS[k]
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                raise CheckpointError(f"{cfg_path}: model.kwargs.{k} must be an integer in "
                                      f"[{lo}, {hi}], got {v!r}")
        elif isinstance(v, float) and not math.isfinite(v):
            raise CheckpointError(f"{cfg_path}: model.kwargs.{k} must be finite, got {v}")


def _leaves_path(directory: Path, cfg_path, leaves) -> Path:
    """``leaves.file``, confined to the checkpoint folder (a plain file name)."""
    name = leaves.get("file", LEAVES_FILE) if isinstance(leaves, dict) else None
    if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
        raise CheckpointError(f"{cfg_path}: leaves.file must be a file name inside the "
                              f"checkpoint folder, got {name!r}")
    return directory / name


def _read_config(directory: Path):
    """The config of a checkpoint: ``config.json``, or the pending one when a save
    was interrupted after its leaves were in place (its SHA-256 tells)."""
    cfg_path = directory / CONFIG_FILE
    pending = directory / PENDING_FILE
    if pending.exists():
        try:
            cfg = json.loads(pending.read_text())
            leaves = cfg["leaves"]
            blob = _leaves_path(directory, pending, leaves).read_bytes()
            if hashlib.sha256(blob).hexdigest() == leaves.get("sha256"):
                return pending, cfg
        except (OSError, ValueError, KeyError, TypeError, CheckpointError):
            pass
    if not cfg_path.exists():
        raise CheckpointError(f"{directory}: no {CONFIG_FILE}; not a sphnn.nn checkpoint folder")
    try:
        cfg = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{cfg_path} is not valid JSON (corrupt?): {err}") from err
    if not isinstance(cfg, dict):
        raise CheckpointError(f"{cfg_path}: expected a JSON object, got "
                              f"{type(cfg).__name__}; not a sphnn.nn checkpoint")
    return cfg_path, cfg


def load(directory: str | os.PathLike) -> eqx.Module:
    """The trained model from a checkpoint folder (e.g. ``sphnn train --out DIR``).

    Raises :class:`CheckpointError` for a missing or unreadable config, an
    unknown model class, a truncated or corrupt ``model.eqx`` (size or SHA-256
    differs from the config), a dtype that JAX's current precision cannot
    hold, or leaves that do not fit the skeleton the config describes."""
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise CheckpointError(f"{directory} is not a folder; expected a sphnn.nn checkpoint "
                              f"folder (config.json + model.eqx)")
    cfg_path, cfg = _read_config(directory)
    if cfg.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{cfg_path}: not a sphnn.nn checkpoint (format "
                              f"{cfg.get('format')!r})")
    if not isinstance(cfg.get("format_version", 0), int) or \
            cfg.get("format_version", 0) > CHECKPOINT_VERSION:
        raise CheckpointError(f"{cfg_path}: format version {cfg['format_version']} is newer "
                              f"than this sphnn reads ({CHECKPOINT_VERSION})")
    try:
        cls_name = cfg["model"]["class"]
        kwargs = cfg["model"]["kwargs"]
        leaves = cfg["leaves"]
    except (KeyError, TypeError) as err:
        raise CheckpointError(f"{cfg_path}: missing entry {err}") from err
    if not isinstance(cls_name, str) or cls_name not in MODELS:
        raise CheckpointError(f"{cfg_path}: unknown model class {cls_name!r}; "
                              f"expected one of {sorted(MODELS)}")
    _check_kwargs(cfg_path, cls_name, kwargs)
    kwargs = dict(kwargs)
    blob_path = _leaves_path(directory, cfg_path, leaves)
    if not blob_path.is_file():
        raise CheckpointError(f"{directory}: {blob_path.name} is missing")
    blob = blob_path.read_bytes()
    if len(blob) != leaves.get("bytes"):
        raise CheckpointError(
            f"{blob_path} is truncated or corrupt: {len(blob)} bytes, the config says "
            f"{leaves.get('bytes')}"
        )
    if hashlib.sha256(blob).hexdigest() != leaves.get("sha256"):
        raise CheckpointError(f"{blob_path} is corrupt: its SHA-256 differs from the config's")
    want = cfg.get("dtype", "float32")
    have = str(jnp.zeros(()).dtype)
    if want == "float64" and have != "float64":
        raise CheckpointError(
            f"{directory} holds a float64 model but JAX runs in float32; call "
            f"sphnn.enable_x64() (or set JAX_ENABLE_X64=1) before loading"
        )
    # Before building anything: every model holds an MLP (state_dim → width, depth
    # hidden layers), so its leaves take at least this many bytes of the file.
    n_in, width, depth = (kwargs.get("state_dim", 2), kwargs.get("width", 64),
                          kwargs.get("depth", 2))
    need = 4 * (n_in * width + max(depth - 1, 0) * width * width + width if depth else n_in)
    if need > len(blob):
        raise CheckpointError(
            f"{blob_path} ({len(blob)} bytes) cannot hold the {cls_name} that {cfg_path} "
            f"describes ({need} bytes of parameters): the config does not match the leaves")
    try:
        skeleton = MODELS[cls_name](**kwargs)
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{cfg_path}: cannot rebuild {cls_name}({kwargs}): {err}") from err
    if want == "float32" and have == "float64":
        skeleton = jax.tree_util.tree_map(
            lambda a: a.astype(jnp.float32) if eqx.is_inexact_array(a) else a, skeleton)
    try:
        with open(blob_path, "rb") as f:
            model = eqx.tree_deserialise_leaves(f, skeleton)
    except (RuntimeError, ValueError, OSError, EOFError) as err:
        raise CheckpointError(
            f"{blob_path} does not match the {cls_name} described by {cfg_path}: {err}"
        ) from err
    return model


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.partial-", dir=path.parent)
    honour_umask(tmp)  # mkstemp makes 0600
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=2, default=_json_default)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _json_default(obj):
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, float | int | str):
        return obj
    return str(obj)


__all__ = ["CheckpointError", "FitResult", "fit", "load", "save"]
