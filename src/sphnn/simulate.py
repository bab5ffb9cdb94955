"""``simulate``: the one driver loop for every scheme (SPEC §2).

Paths are advanced together (``vmap`` of the scheme's pure step over paths,
``lax.scan`` over steps); increments are drawn inside the loop from
``fold_in(key, step)``, so memory grows with the saved states only.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .calculus import correlation_factor
from .schemes import AbstractScheme, get_scheme
from .schemes.brownian import increments as brownian_increments
from .trajectory import Trajectory


class SimulationError(RuntimeError):
    """A simulation produced non-finite states or an implicit solve failed."""


def _version() -> str:
    from . import __version__

    return __version__


def simulate(
    sys,
    x0: Float[Array, " n"] | Float[Array, "P n"],
    t1: float,
    dt: float,
    *,
    key: PRNGKeyArray | None = None,
    n_paths: int | None = None,
    scheme: str | AbstractScheme = "euler_maruyama",
    control: Callable | None = None,
    save_every: int = 1,
    t0: float = 0.0,
    increments: Float[Array, "P steps M"] | None = None,
    keep_increments: bool = True,
    truncate_increments: bool | float = False,
    progress: bool | None = None,
    meta: dict | None = None,
) -> Trajectory:
    """Simulate ``n_paths`` paths of ``sys`` on ``[t0, t1]`` with step ``dt``.

    Parameters
    ----------
    x0: initial state ``(n,)`` (shared by all paths) or ``(P, n)``.
    key: ``jax.random`` key for the Brownian increments (required for noisy
        systems unless ``increments`` are given).
    scheme: a name from :data:`sphnn.schemes.SCHEMES` or a scheme object.
    control: input ``u(t, x) -> (m_u,)``; the system's default input otherwise.
    save_every: keep every ``save_every``-th state (``(t1 − t0)/dt`` must be a
        multiple of it).
    increments: given Brownian increments ``(P, steps, M)`` instead of drawing
        them (e.g. to compare step sizes on one Brownian path).
    keep_increments: store the increments between saved times in ``traj.dW``
        (the energy ledger needs them).
    truncate_increments: clip increments to ``|ΔW| ≤ √(2k|ln h|)√h``; ``True``
        means ``k = 2``.
    progress: show a Rich progress bar (default: for long runs in a terminal).
    meta: extra entries for ``traj.meta`` (e.g. the seed).

    Raises
    ------
    SimulationError: non-finite states (naming the first bad time and path) or
        a failed implicit solve (naming step, time and path).
    """
    scheme = get_scheme(scheme)
    n = sys.state_dim
    x0 = jnp.asarray(x0, dtype=float)
    if x0.ndim == 1:
        if x0.shape[0] != n:
            raise ValueError(f"x0 must have {n} components (state_dim), got shape {x0.shape}")
        P = 1 if n_paths is None else int(n_paths)
        x0 = jnp.broadcast_to(x0, (P, n))
    elif x0.ndim == 2:
        if x0.shape[1] != n or (n_paths is not None and x0.shape[0] != n_paths):
            raise ValueError(
                f"x0 must have shape (n_paths, {n}), got {x0.shape} with n_paths={n_paths}"
            )
        P = x0.shape[0]
    else:
        raise ValueError(f"x0 must have shape ({n},) or (n_paths, {n}), got {x0.shape}")
    if not bool(jnp.all(jnp.isfinite(x0))):
        raise ValueError("x0 contains NaN or Inf")
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive number, got {dt}")
    steps_f = (t1 - t0) / dt
    n_steps = round(steps_f)
    if n_steps < 1 or abs(steps_f - n_steps) > 1e-6 * max(1.0, steps_f):
        raise ValueError(f"(t1 − t0)/dt must be a positive integer, got {steps_f:.6g}")
    save_every = int(save_every)
    if save_every < 1 or n_steps % save_every:
        raise ValueError(
            f"save_every must divide the number of steps {n_steps}, got {save_every}"
        )
    n_save = n_steps // save_every
    M = sys.noise_dim
    if increments is not None:
        increments = jnp.asarray(increments, dtype=x0.dtype)
        if increments.shape != (P, n_steps, M):
            raise ValueError(
                f"increments must have shape (paths, steps, M) = {(P, n_steps, M)}, "
                f"got {increments.shape}"
            )
    elif M and key is None:
        raise ValueError("key is required: the system is stochastic (pass jax.random.key(seed))")
    if key is None:
        key = jax.random.key(0)
    truncate = None
    if truncate_increments:
        truncate = 2.0 if truncate_increments is True else float(truncate_increments)

    u_fn = _input_function(sys, control)
    factor = correlation_factor(sys)

    if progress is None:
        progress = n_save * save_every * P * n > 5e8 and _interactive()
    n_chunks = min(n_save, 50) if progress else 1
    bounds = np.linspace(0, n_save, n_chunks + 1).astype(int)

    x, bad = x0, jnp.full((P,), -1, dtype=jnp.int32)
    saved, dws, bals = [x0[None]], [], []
    bar = _Progress(total=n_save * save_every, enabled=progress, label=f"{scheme.name}")
    with bar:
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            chunk_inc = None
            if increments is not None:
                chunk_inc = increments[:, a * save_every : b * save_every]
            x, bad, xs, dw, bal = _run(
                scheme, sys, u_fn, x, bad, jnp.asarray(a * save_every), int(b - a), save_every,
                jnp.asarray(t0, x0.dtype), jnp.asarray(dt, x0.dtype), key, factor, truncate,
                chunk_inc, keep_increments and M > 0,
            )
            saved.append(xs)
            dws.append(dw)
            bals.append(bal)
            bar.advance(int(b - a) * save_every)

    bad = np.asarray(bad)
    if (bad >= 0).any():
        path = int(np.argmin(np.where(bad >= 0, bad, np.iinfo(np.int32).max)))
        step = int(bad[path])
        reason = ("the implicit solve did not converge" if scheme.implicit
                  else "the state became NaN/Inf")
        raise SimulationError(
            f"{scheme.name}: {reason} at step {step} (t = {t0 + step * dt:.6g}) on path {path}"
            f" ({int((bad >= 0).sum())} of {P} paths affected); try a smaller dt"
        )

    xs = jnp.concatenate(saved, axis=0).swapaxes(0, 1)  # (P, T, n)
    ts = t0 + dt * save_every * jnp.arange(n_save + 1, dtype=x0.dtype)
    dW = jnp.concatenate(dws, axis=0).swapaxes(0, 1) if dws[0] is not None else None
    balance = None
    if bals[0]:
        balance = {k: jnp.concatenate([b[k] for b in bals], 0).T for k in bals[0]}
    u, y = _ports(sys, u_fn, ts, xs)
    info = {
        "system": sys.name,
        "params": dict(sys.params),
        "scheme": scheme.name,
        "calculus": scheme.calculus,
        "convention": sys.convention,
        "t0": float(t0), "t1": float(t1), "dt": float(dt),
        "n_paths": P, "save_every": save_every,
        "key": np.asarray(jax.random.key_data(key)).tolist(),
        "truncate_increments": truncate,
        "sphnn_version": _version(),
        "parts": {k: list(v) for k, v in getattr(sys, "parts", ())},
        **(meta or {}),
    }
    return Trajectory(t=ts, x=xs, u=u, y=y, dW=dW, balance=balance, meta=info)


def _input_function(sys, control):
    if control is None:
        return sys.default_input
    m = sys.input_dim
    if m == 0:
        raise ValueError("control given, but the system has no input port G")

    def u(t, x):
        return jnp.reshape(jnp.asarray(control(t, x), dtype=jnp.result_type(x)), (m,))

    return u


@eqx.filter_jit
def _run(scheme, sys, u_fn, x, bad, step0, n_save, save_every, t0, dt, key, factor, truncate,
         incs, keep):
    P = x.shape[0]
    M = sys.noise_dim
    step_fn = jax.vmap(lambda t, xi, dwi: scheme.step(sys, t, dt, xi, dwi, u_fn),
                       in_axes=(None, 0, 0))

    def draw(k, inc):
        if inc is not None:
            return inc
        if M:
            return brownian_increments(key, k, (P, M), dt, factor, truncate)
        return jnp.zeros((P, 0), x.dtype)

    def one_step(carry, k_inc):
        # The increments and balance terms of an interval are summed in the
        # carry, not stacked and summed afterwards: memory stays O(P·M), not
        # O(save_every·P·M) (10 GB for agents_ring(10⁴) with save_every=1000).
        x, bad, dw_sum, aux_sum = carry
        k, inc = k_inc
        t = t0 + k * dt
        dW = draw(k, inc)
        x_next, aux = step_fn(t, x, dW)
        aux = dict(aux)
        ok = jnp.all(jnp.isfinite(x_next), axis=-1)
        if "converged" in aux:
            ok = ok & aux.pop("converged")
        bad = jnp.where((bad < 0) & ~ok, k.astype(bad.dtype), bad)
        if keep:
            dw_sum = dw_sum + dW
        aux_sum = {name: aux_sum[name] + v for name, v in aux.items()}
        return (x_next, bad, dw_sum, aux_sum), None

    def interval(carry, j):
        ks = step0 + j * save_every + jnp.arange(save_every)
        inc = None
        if incs is not None:
            inc = jax.lax.dynamic_slice_in_dim(incs, j * save_every, save_every, axis=1)
            inc = inc.swapaxes(0, 1)
        x, bad = carry
        inc0 = None if inc is None else inc[0]
        dW0 = jax.eval_shape(draw, ks[0], inc0)
        aux0 = dict(jax.eval_shape(step_fn, t0, x, dW0)[1])
        aux0.pop("converged", None)
        dw_sum = jnp.zeros(dW0.shape, dW0.dtype) if keep else None
        aux_sum = {name: jnp.zeros(v.shape, jnp.int32 if v.dtype == bool else v.dtype)
                   for name, v in aux0.items()}
        (x, bad, dw_sum, aux_sum), _ = jax.lax.scan(
            one_step, (x, bad, dw_sum, aux_sum), (ks, inc))
        return (x, bad), (x, dw_sum, aux_sum)

    (x, bad), (xs, dws, bals) = jax.lax.scan(interval, (x, bad), jnp.arange(n_save))
    return x, bad, xs, dws, bals


@eqx.filter_jit
def _ports(sys, u_fn, ts, xs):
    if sys.input_dim == 0:
        return None, None
    per_time = jax.vmap(lambda t, x: (u_fn(t, x), sys.output(t, x)), in_axes=(0, 0))
    return jax.vmap(per_time, in_axes=(None, 0))(ts, xs)


def _interactive() -> bool:
    import sys as _sys

    return _sys.stderr.isatty()


class _Progress:
    """A Rich progress bar that is a no-op when disabled."""

    def __init__(self, total: int, enabled: bool, label: str):
        self.enabled = enabled
        self.total = total
        self.label = label

    def __enter__(self):
        if self.enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), TimeRemainingColumn(), transient=True)
            self._bar.__enter__()
            self._task = self._bar.add_task(f"simulate ({self.label})", total=self.total)
        return self

    def advance(self, k: int):
        if self.enabled:
            self._bar.advance(self._task, k)

    def __exit__(self, *exc):
        if self.enabled:
            self._bar.__exit__(*exc)
