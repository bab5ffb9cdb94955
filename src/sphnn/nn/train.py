"""Training: [`fit`][sphnn.nn.train.fit] (Optax, minibatches, validation, early stopping,
NaN/divergence guards, Rich progress), writing checkpoints as it goes.

The update is one pure function ``(params, opt_state, key) -> ...`` jitted with
``eqx.filter_jit``; ``eval_every`` updates run inside one ``lax.scan`` call, so
Python is entered once per evaluation, not once per step. A step whose loss or
gradient is not finite is *not applied* (the parameters stay the last good
ones) and stops training.

Checkpoints (``save``, ``load``, ``CheckpointError``) live in
[`sphnn.nn.checkpoints`][sphnn.nn.checkpoints] and are re-exported here.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .checkpoints import (  # noqa: F401  (sphnn.nn.train.load, … stay importable)
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    CONFIG_FILE,
    LEAVES_FILE,
    CheckpointError,
    load,
    save,
    write_json,
)
from .data import Dataset, make_batch, sample_indices
from .defaults import LR as DEFAULT_LR
from .losses import Loss


@dataclass
class FitResult:
    """What [`fit`][sphnn.nn.train.fit] returns.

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

    **Parameters**

    - `steps`: optimiser updates; ``batch_size`` samples (transitions) each, drawn
      uniformly with replacement over all trajectories and times (the whole
      set when ``batch_size`` is at least its size).
    - `lr`, `schedule`, `warmup`: learning rate and its schedule (``"cosine"`` decays to
      1 % over ``steps``; ``"constant"``; ``"exponential"``) or ``lr`` a
      callable ``step -> lr``.
    - `optimizer`: an Optax transformation replacing the default Adam (``AdamW``
      when ``weight_decay > 0``; weight decay is off by default because it
      biases the learned damping); ``clip_norm`` clips the global gradient.
      ``optimizer="lbfgs"``: full-batch L-BFGS with a zoom line search (Optax),
      a polishing phase after Adam (``lr``/``schedule`` are then unused).
    - `val_data`, `val_fraction`: validation trajectories (given, or split off
      ``data`` by trajectory); ``val_loss`` (default ``loss``) is evaluated
      every ``eval_every`` steps on up to ``val_samples`` fixed samples.
    - `patience`: early stopping after this many evaluations without an
      improvement of the validation loss by more than ``min_delta``
      (relative).
    - `divergence`: stop when the training loss rises above the best one seen by
      more than ``(divergence − 1) · |best|`` (for a positive loss: exceeds
      ``divergence`` times the best; losses such as a log-likelihood may be
      negative); the parameters revert to the best ones.
    - `checkpoint_dir`: save the best model there (``model.eqx`` + ``config.json``)
      at each improvement, and ``history.json`` at the end; ``config`` is
      stored alongside (e.g. the data and training settings).
    - `callback`: ``callback(step, record)`` after each evaluation.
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
        write_json(checkpoint_dir / "history.json", {**history, "stopped": stopped,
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


__all__ = ["CheckpointError", "FitResult", "fit", "load", "save"]
