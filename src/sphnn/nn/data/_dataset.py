"""The [`Dataset`][sphnn.nn.data.Dataset] of trajectories for learning, its splits and its file."""

from __future__ import annotations

import os
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ...trajectory import Trajectory, save_npz
from ._readers import check_arrays, read_trajectories

__all__ = ["FORMAT", "FORMAT_VERSION", "Dataset", "load_trajectories"]


FORMAT = "sphnn.nn dataset"
FORMAT_VERSION = 1


class Dataset(eqx.Module):
    """Trajectories for training and evaluating learned models.

    **Attributes**

    - `t`: ``(N, T)`` times of each trajectory (strictly increasing).
    - `x`: ``(N, T, n)`` observed states.
    - `dx`: ``(N, T, n)`` time derivatives (exact or finite differences), or ``None``.
    - `energy`: ``(N, T)`` true energy ``H(x)`` of the noise-free states, or ``None``.
    - `u`: ``(N, T, m)`` measured inputs (a CSV's input columns), or ``None``.
    - `meta`: JSON-serialisable description (system, parameters, sampler, how
      derivatives were obtained, measurement noise, seed, source file).
    """

    # NumPy arrays too (a file's or a user's): checked here, converted where used.
    t: Float[Array | np.ndarray, "N T"]
    x: Float[Array | np.ndarray, "N T n"]
    dx: Float[Array | np.ndarray, "N T n"] | None = None
    energy: Float[Array | np.ndarray, "N T"] | None = None
    meta: dict = eqx.field(default_factory=dict)
    u: Float[Array | np.ndarray, "N T m"] | None = None

    def __check_init__(self):
        check_arrays(np.asarray(self.t), np.asarray(self.x),
                      None if self.dx is None else np.asarray(self.dx),
                      None if self.energy is None else np.asarray(self.energy), "Dataset",
                      u=None if self.u is None else np.asarray(self.u))

    def __repr__(self) -> str:
        """One line: sizes, time window, where derivatives came from (never the
        trajectory ids, which a large CSV has thousands of)."""
        t = np.asarray(self.t)
        parts = [f"{self.n_traj} trajectories × {self.n_times} times × {self.state_dim} states",
                 f"t ∈ [{t[:, 0].min():g}, {t[:, -1].max():g}]", f"dt = {self.dt:g}"]
        if self.dx is not None:
            parts.append(f"dx: {self.meta.get('derivatives', 'given')}")
        if self.energy is not None:
            parts.append("energy")
        if self.u is not None:
            parts.append(f"{self.u.shape[-1]} input(s)")
        what = self.meta.get("source") or self.meta.get("system")
        if what:
            parts.append(f"from {what}")
        return f"Dataset({', '.join(parts)})"

    __str__ = __repr__

    # -------------------------------------------------------------- sizes
    @property
    def n_traj(self) -> int:
        return int(self.x.shape[0])

    @property
    def n_times(self) -> int:
        return int(self.x.shape[1])

    @property
    def state_dim(self) -> int:
        return int(self.x.shape[2])

    @property
    def dt(self) -> float:
        """The median sampling interval."""
        return float(np.median(np.diff(np.asarray(self.t), axis=1)))

    @property
    def horizon(self) -> float:
        """Length of the longest trajectory's time window (normalises time inputs)."""
        t = np.asarray(self.t)
        return float(np.max(t[:, -1] - t[:, 0]))

    @property
    def t0(self) -> float:
        return float(np.min(np.asarray(self.t)[:, 0]))

    def __len__(self) -> int:
        return self.n_traj

    # ------------------------------------------------------------ splitting
    def subset(self, idx) -> Dataset:
        """The trajectories ``idx`` (an index array or slice)."""
        idx = np.asarray(idx) if not isinstance(idx, slice) else idx
        take = lambda a: None if a is None else a[idx]
        return Dataset(self.t[idx], self.x[idx], take(self.dx), take(self.energy),
                       meta=self.meta, u=take(self.u))

    def split(self, fractions=(0.8, 0.1, 0.1), *, seed: int = 0) -> tuple[Dataset, ...]:
        """Random split *by trajectory* into parts of the given fractions
        (``(train, val, test)`` by default); each part gets at least one
        trajectory when the fraction is positive."""
        fractions = np.asarray(fractions, dtype=float)
        if np.any(fractions < 0) or fractions.sum() <= 0:
            raise ValueError(f"split fractions must be ≥ 0 and not all zero, got {fractions}")
        fractions = fractions / fractions.sum()
        N = self.n_traj
        wanted = [int(f > 0) for f in fractions]
        if sum(wanted) > N:
            raise ValueError(f"cannot split {N} trajectories into {sum(wanted)} non-empty parts")
        counts = np.floor(fractions * N).astype(int)
        counts = np.maximum(counts, wanted)
        while counts.sum() > N:  # take from the largest part
            counts[np.argmax(counts)] -= 1
        counts[np.argmax(fractions)] += N - counts.sum()
        perm = np.random.default_rng(seed).permutation(N)
        bounds = np.concatenate([[0], np.cumsum(counts)])
        return tuple(self.subset(np.sort(perm[a:b])) for a, b in zip(bounds[:-1], bounds[1:],
                                                                      strict=True))

    # -------------------------------------------------------------- storage
    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
        """Write an ``.npz`` (arrays ``t, x[, dx, energy]`` and a JSON ``meta``);
        never pickle. Written atomically."""
        arrays = {"t": np.asarray(self.t), "x": np.asarray(self.x)}
        if self.dx is not None:
            arrays["dx"] = np.asarray(self.dx)
        if self.energy is not None:
            arrays["energy"] = np.asarray(self.energy)
        if self.u is not None:
            arrays["u"] = np.asarray(self.u)
        meta = {**self.meta, "format": FORMAT, "format_version": FORMAT_VERSION}
        return save_npz(path, arrays, meta, overwrite=overwrite)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Dataset:
        """Read an ``.npz`` written by [`save`][sphnn.nn.data.Dataset.save] (or any file
        [`load_trajectories`][sphnn.nn.data.load_trajectories] accepts)."""
        return load_trajectories(path)

    def to_trajectory(self):
        """The states as a [`sphnn.Trajectory`][sphnn.Trajectory] (needs a common time grid)."""
        t = np.asarray(self.t)
        if not np.allclose(t, t[:1]):
            raise ValueError("to_trajectory needs all trajectories on the same time grid")
        return Trajectory(t=jnp.asarray(t[0]), x=self.x, meta=dict(self.meta))


def load_trajectories(
    path: str | os.PathLike,
    *,
    time_column: str | None = None,
    trajectory_column: str | None = None,
    state_columns: list[str] | None = None,
    input_columns: list[str] | None = None,
    derivative_columns: list[str] | None = None,
    energy_column: str | None = None,
    ignore_columns: list[str] | None = None,
    log=None,
) -> Dataset:
    """Load users' trajectories from ``.npz`` or CSV.

    ``.npz``: arrays ``t`` (``(T,)`` or ``(N, T)``) and ``x`` (``(N, T, n)`` or
    ``(T, n)``), optional ``dx`` (same shape as ``x``), ``energy``
    (``(N, T)``) and inputs ``u`` (``(N, T, m)``); a [`sphnn.Trajectory`][sphnn.Trajectory]
    file (``sphnn simulate --out``) is accepted as it is.

    CSV (the layout [`CSV_LAYOUT`][sphnn.nn.data.CSV_LAYOUT] describes; what
    [`sphnn.Trajectory.to_csv`][sphnn.Trajectory.to_csv] writes): a time column (``t`` or
    ``time``), an optional trajectory id (``trajectory``, ``traj``, ``path``,
    ``run`` or ``id``), the states (``q, p``; ``q1..qd, p1..pd``; ``x1..xn``),
    optional inputs (``u``, ``u1..um``), derivatives (``dq``, ``dqdt``,
    ``dq/dt``, ``q_dot`` for every state) and energy (``H`` or ``energy``).
    The ``*_column(s)`` arguments name them explicitly; a column that is
    neither recognised nor named raises a ``ValueError`` naming it (list it in
    ``ignore_columns`` to skip it).

    Raises a ``ValueError`` naming the place of the problem for NaN/Inf values,
    trajectories of different lengths (ragged), non-increasing time, and
    missing or malformed columns. When no derivatives are given they are
    estimated by second-order central differences (``numpy.gradient``,
    one-sided second order at the ends; forward differences for two times),
    recorded in ``meta["derivatives"]`` and passed to ``log`` when given.
    """
    t, x, dx, energy, u, meta = read_trajectories(
        path, time_column=time_column, trajectory_column=trajectory_column,
        state_columns=state_columns, input_columns=input_columns,
        derivative_columns=derivative_columns, energy_column=energy_column,
        ignore_columns=ignore_columns, log=log)
    return Dataset(jnp.asarray(t, float), jnp.asarray(x, float), jnp.asarray(dx, float),
                   None if energy is None else jnp.asarray(energy, float), meta=meta,
                   u=None if u is None else jnp.asarray(u, float))
