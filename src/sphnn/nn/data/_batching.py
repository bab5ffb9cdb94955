"""Minibatches of transitions (and rollout windows) gathered from a
[`Dataset`][sphnn.nn.data.Dataset]; traceable, so a training step gathers inside ``jit``."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ._dataset import Dataset

__all__ = ["Batch", "make_batch", "sample_indices"]


class Batch(eqx.Module):
    """A minibatch of transitions ``x_k → x_{k+1}`` (what every loss reads).

    ``t, x, dt (B,), x_next, dx (B, n)``, the true ``energy (B,)`` and, for
    rollout losses, windows ``(K, L+1, n)`` of consecutive states starting at
    the first ``K`` samples, with their start times ``window_t (K,)``;
    ``progress`` is the fraction of training done (1 for validation), which
    lets a loss ramp a term in (e.g. the VER rollout); ``u (B, m)`` the
    recorded input at ``t`` (held over the transition), when the data has one."""

    t: Float[Array, " B"]
    x: Float[Array, "B n"]
    x_next: Float[Array, "B n"]
    dt: Float[Array, " B"]
    dx: Float[Array, "B n"] | None = None
    energy: Float[Array, " B"] | None = None
    window: Float[Array, "K L n"] | None = None
    window_t: Float[Array, " K"] | None = None
    progress: Float[Array, ""] | float = 1.0
    u: Float[Array, "B m"] | None = None


def sample_indices(data: Dataset, window: int = 0) -> tuple[Int[Array, " S"], Int[Array, " S"]]:
    """All valid ``(trajectory, time)`` indices of transitions (and of windows of
    ``window`` steps when ``window > 0``)."""
    last = data.n_times - 1 - max(1, window)
    if last < 0:
        raise ValueError(
            f"trajectories of {data.n_times} times are too short for a window of {window} steps"
        )
    i, k = np.meshgrid(np.arange(data.n_traj), np.arange(last + 1), indexing="ij")
    return jnp.asarray(i.ravel()), jnp.asarray(k.ravel())


def make_batch(data: Dataset, i, k, window: int = 0, n_windows: int = 0,
               progress=1.0) -> Batch:
    """Gather the batch at trajectory indices ``i`` and time indices ``k``
    (traceable: use inside ``jit``)."""
    t = data.t[i, k]
    dt = data.t[i, k + 1] - t
    win = win_t = None
    if window > 0 and n_windows > 0:
        K = min(n_windows, i.shape[0])
        take = lambda a, b: jax.lax.dynamic_slice_in_dim(data.x[a], b, window + 1, axis=0)
        win = jax.vmap(take)(i[:K], k[:K])
        win_t = t[:K]
    return Batch(
        t=t, x=data.x[i, k], x_next=data.x[i, k + 1], dt=dt,
        dx=None if data.dx is None else data.dx[i, k],
        energy=None if data.energy is None else data.energy[i, k],
        window=win, window_t=win_t, progress=progress,
        u=None if data.u is None else data.u[i, k],
    )
