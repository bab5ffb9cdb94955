"""Streaming Monte Carlo statistics: running mean, variance and standard error
of observables of the paths, accumulated over chunks of paths.

``solve(..., observe=...)`` and ``simulate(..., observe=...)`` integrate the
paths ``chunk_size`` at a time (a ``lax.scan`` over chunks, inside one
``jit``) and keep only the running statistics, so memory is ``O(chunk)``,
not ``O(paths)``.

**The update** (Chan, Golub & LeVeque's pairwise form of Welford's
recurrence). A group of ``n`` values is summarised by ``(n, m, M₂)`` with
``m`` its mean and ``M₂ = Σ (v − m)²``; two groups merge exactly as::

    n = n_a + n_b,  δ = m_b − m_a,
    m = m_a + δ n_b / n,  M₂ = M₂,a + M₂,b + δ² n_a n_b / n.

Within a chunk the paths are summarised in blocks of a fixed size (two-pass
mean and ``M₂`` per block), the blocks are merged pairwise (a binary tree)
and each chunk is merged into the running total. The grouping depends only
on the number of paths and ``chunk_size``, never on the number of devices,
so that sharded runs give the same bits. The results are
``mean``, ``var = M₂/(n − 1)`` (unbiased), ``se = √(var/n)`` and ``n``.

**Observables.** ``observe`` is

- a callable ``f(t, x)`` of one state at one saved time (any pytree of
  arrays), or
- a built-in name: ``"H"`` (the Hamiltonian), ``"x"`` (the state, first
  moments), ``"moments"`` (``x`` and ``xx = x xᵀ``, first and second
  moments), ``"ledger"`` (the cumulative terms of [`sphnn.energy_ledger`][sphnn.energy_ledger]:
  stored, dissipated, supplied, injected, martingale, residual),
  ``"passivity"`` (``excess = H(X_t) − H(X_0) − ∫uᵀy δZ^C`` and the
  ledger's ``residual``, what [`sphnn.check_passivity`][sphnn.check_passivity] ``kind="weak"``
  needs), or
- a dict ``{name: callable or built-in}`` or a list of built-in names.

A single callable or a built-in that gives one array returns
``{"mean", "var", "se", "n"}``; the others return one such dict per name
(and per term).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

BUILTINS = ("H", "x", "moments", "ledger", "passivity")
#: Paths per block of the pairwise summation (a power of two).
BLOCK = 128
#: Default number of paths per chunk.
CHUNK = 65536


class Observer(eqx.Module):
    """What ``observe=`` asked for, normalised: ``fns`` maps a name to a
    function of a chunk's [`sphnn.Solution`][sphnn.Solution] giving arrays
    ``(paths, T, ...)``; ``flat`` says that the result is one stats dict."""

    fns: dict
    flat: bool = eqx.field(static=True)
    needs_increments: bool = eqx.field(static=True)

    def __call__(self, system, sol) -> dict:
        return {name: f(system, sol) for name, f in self.fns.items()}


def observer(observe) -> Observer:
    """Normalise ``observe`` (module docstring); a clear error otherwise."""
    if callable(observe) and not isinstance(observe, str):
        return Observer({"value": _UserObservable(observe)}, True, False)
    if isinstance(observe, str):
        _known(observe)
        return Observer({observe: _Builtin(observe)}, observe in ("H", "x"),
                        observe in ("ledger", "passivity"))
    if isinstance(observe, list | tuple):
        for name in observe:
            if not isinstance(name, str):
                raise ValueError("observe as a list takes built-in names "
                                 f"{list(BUILTINS)}; use a dict for callables, got {name!r}")
            _known(name)
        observe = {name: name for name in observe}
    if isinstance(observe, dict) and observe:
        fns, inc = {}, False
        for name, f in observe.items():
            if isinstance(f, str):
                _known(f)
                fns[str(name)] = _Builtin(f)
                inc = inc or f in ("ledger", "passivity")
            elif callable(f):
                fns[str(name)] = _UserObservable(f)
            else:
                raise ValueError(f"observe[{name!r}] must be a callable f(t, x) or one of "
                                 f"{list(BUILTINS)}, got {type(f).__name__}")
        return Observer(fns, False, inc)
    raise ValueError(f"observe must be a callable f(t, x), one of {list(BUILTINS)}, a list of "
                     f"them or a dict name -> observable; got {observe!r}")


def _known(name):
    if name not in BUILTINS:
        raise ValueError(f"unknown built-in observable {name!r}; expected one of "
                         f"{list(BUILTINS)} or a callable f(t, x)")


class _UserObservable(eqx.Module):
    f: Callable

    def __call__(self, system, sol):
        per_time = jax.vmap(self.f, in_axes=(0, 0))
        return jax.vmap(per_time, in_axes=(None, 0))(sol.t, sol.x)


class _Builtin(eqx.Module):
    name: str = eqx.field(static=True)

    def __call__(self, system, sol):
        if self.name == "x":
            return sol.x
        if self.name == "H":
            return jax.vmap(jax.vmap(system.hamiltonian))(sol.x)
        if self.name == "moments":
            return {"x": sol.x, "xx": sol.x[..., :, None] * sol.x[..., None, :]}
        from .energy import energy_ledger, port_supply
        from .trajectory import Trajectory

        traj = Trajectory(t=sol.t, x=sol.x, u=sol.u, y=sol.y, dW=sol.dW, balance=sol.balance)
        ledger = energy_ledger(system, traj)
        if self.name == "ledger":
            return ledger.as_dict()
        return {"excess": ledger.stored - port_supply(system, traj, ledger),
                "residual": ledger.residual}


# ------------------------------------------------------------ the update
class Moments(eqx.Module):
    """``(n, m, M₂)`` of a group of values (leaves of ``mean`` and ``m2``
    share the tree of the observables)."""

    n: Float[Array | np.ndarray, "*groups"]  # () for one group, (nb,) per block
    mean: dict
    m2: dict


def merge(a: Moments, b: Moments) -> Moments:
    """Chan–Golub–LeVeque merge of two groups (module docstring); exact for
    empty groups (``n = 0``)."""
    n = a.n + b.n
    w = _barrier(jnp.where(n > 0, b.n / jnp.where(n > 0, n, 1.0), 0.0))

    def bc(s, v):  # counts (k,) against leaves (k, ...)
        return s.reshape(s.shape + (1,) * (v.ndim - s.ndim))

    def mean(ma, mb):
        return ma + _barrier((mb - ma) * bc(w, ma))

    def m2(ma, mb, sa, sb):
        d = mb - ma
        return sa + sb + _barrier(d * d * bc(a.n * w, d))

    return Moments(n, jax.tree.map(mean, a.mean, b.mean),
                   jax.tree.map(m2, a.mean, b.mean, a.m2, b.m2))


def _blocks(values, mask, block: int, place) -> Moments:
    """Per-block two-pass moments: leaves ``(nb, ...)``, ``n (nb,)``."""
    nb = mask.shape[0] // block
    w = place(mask.reshape(nb, block))
    cnt = w.sum(axis=1).astype(jnp.result_type(float))

    def shaped(v):
        return place(v.reshape((nb, block) + v.shape[1:]))

    def wsum(v):
        ww = w.reshape(w.shape + (1,) * (v.ndim - 2))
        return _pairwise(jnp.where(ww, v, 0))

    def bmean(v):
        v = shaped(v)
        c = cnt.reshape((nb,) + (1,) * (v.ndim - 2))
        return _barrier(wsum(v)) * _barrier(1.0 / jnp.where(c > 0, c, 1.0))

    means = jax.tree.map(bmean, values)
    # Barriers: a product fused into a sum may become an FMA in one program and
    # not in another (a different split); materialising it fixes the rounding.
    means = _barrier(means)
    m2 = jax.tree.map(lambda v, m: wsum(_barrier((shaped(v) - m[:, None]) ** 2)), values, means)
    return Moments(cnt, means, m2)


def _barrier(v):
    return jax.lax.optimization_barrier(v)


def _pairwise(v):
    """Sum over axis 1 (a power of two long) by halving: a fixed order of
    elementwise additions, the same bits whatever the layout or device."""
    while v.shape[1] > 1:
        h = v.shape[1] // 2
        v = v[:, :h] + v[:, h:]
    return v[:, 0]


def _tree(b: Moments) -> Moments:
    """Pairwise (binary-tree) merge of the blocks along axis 0."""
    while b.n.shape[0] > 1:
        k = b.n.shape[0]
        if k % 2:
            b = jax.tree.map(lambda v: jnp.concatenate([v, jnp.zeros((1,) + v.shape[1:],
                                                                      v.dtype)]), b)
        lo = jax.tree.map(lambda v: v[0::2], b)
        hi = jax.tree.map(lambda v: v[1::2], b)
        b = merge(lo, hi)
    return jax.tree.map(lambda v: v[0], b)


def chunk_moments(values, mask, block: int, place=lambda v: v, gather=lambda v: v) -> Moments:
    """Moments of one chunk: values ``(C, ...)`` (a pytree), ``mask (C,)``;
    ``place`` puts the ``(blocks, block, ...)`` arrays on their devices,
    ``gather`` the blocks' moments on every device before the tree merge."""
    values = jax.tree.map(lambda v: jnp.asarray(v, jnp.result_type(float)), values)
    blocks = _blocks(values, mask, block, place)
    return _tree(jax.tree.map(lambda v: _barrier(gather(v)), blocks))


def empty_like(values_shape) -> Moments:
    """Zero moments for values shaped like ``values_shape`` without the path axis."""
    z = jax.tree.map(lambda s: jnp.zeros(s.shape[1:], jnp.result_type(float)), values_shape)
    return Moments(jnp.zeros((), jnp.result_type(float)), z, z)


def finalise(m: Moments, flat: bool) -> dict:
    """``{"mean", "var", "se", "n"}`` per observable (module docstring)."""
    n = m.n

    def stats(mean, m2):
        var = m2 / jnp.maximum(n - 1.0, 1.0)
        return {"mean": mean, "var": var, "se": jnp.sqrt(var / jnp.maximum(n, 1.0)), "n": n}

    out = {}
    for name, mean in m.mean.items():
        if isinstance(mean, dict):
            out[name] = {k: stats(mean[k], m.m2[name][k]) for k in mean}
        else:
            out[name] = stats(mean, m.m2[name])
    if flat:
        (only,) = out.values()
        return only
    return out


def chunking(n_paths: int, chunk_size: int | None) -> tuple[int, int, int]:
    """``(chunk, block, n_chunks)``: at most ``chunk_size`` paths a chunk (up
    to the rounding), as few chunks as that allows, each the same multiple of
    the block (little padding); independent of the number of devices."""
    if chunk_size is not None and (isinstance(chunk_size, bool) or int(chunk_size) < 1):
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    block = min(BLOCK, 1 << max(0, math.ceil(math.log2(n_paths))))
    limit = min(n_paths, CHUNK if chunk_size is None else int(chunk_size))
    n_chunks = -(-n_paths // limit)
    per_chunk = -(-n_paths // n_chunks)
    chunk = -(-per_chunk // block) * block
    return chunk, block, -(-n_paths // chunk)


# ------------------------------------------------------------ the result
class Streamed(eqx.Module):
    """What ``simulate(..., observe=...)`` returns: the statistics at the
    saved times, no paths.

    ``t (T,)`` saved times; ``observed``: ``{"mean", "var", "se", "n"}`` (or
    one such dict per observable, see [`sphnn.streaming`][sphnn.streaming]); ``n_paths``;
    ``meta`` as [`sphnn.Trajectory`][sphnn.Trajectory]'s."""

    t: Float[Array, " T"]
    observed: dict
    n_paths: int = eqx.field(static=True)
    meta: dict = eqx.field(default_factory=dict)

    def save(self, path, *, overwrite: bool = False):
        """Write the statistics as ``.npz`` (arrays ``NAME__TERM__mean`` …) with
        the JSON meta; refuses to replace a file unless ``overwrite=True``."""
        from .trajectory import save_npz

        arrays = {"t": np.asarray(self.t)}
        for key, leaf in _flatten(self.observed):
            arrays[key] = np.asarray(leaf)
        return save_npz(path, arrays, {**self.meta, "kind": "streamed statistics"},
                        overwrite=overwrite)


def _flatten(tree, prefix=""):
    for k, v in tree.items():
        name = f"{prefix}__{k}" if prefix else str(k)
        if isinstance(v, dict):
            yield from _flatten(v, name)
        else:
            yield name, v


__all__ = ["BUILTINS", "Moments", "Observer", "Streamed", "chunk_moments", "chunking",
           "empty_like", "finalise", "merge", "observer"]
