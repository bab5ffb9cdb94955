"""Training data for port-Hamiltonian networks: generated from any SPHS, or loaded.

A :class:`Dataset` holds ``N`` trajectories on a common number of times ``T``:
times ``t (N, T)``, states ``x (N, T, n)``, time derivatives ``dx (N, T, n)``
and, when known, the true energy ``energy (N, T)``. Splits are by trajectory
(never by time point, so that validation and test states are unseen paths).

Derivatives are exact where the generating system is deterministic (the
vector field evaluated at the true states, as Desai et al. did) and forward
finite differences ``(x_{k+1} − x_k)/Δt`` otherwise (for an SDE the forward
difference is the Euler estimate of the Itô drift, ``E[ΔX]/Δt = f + O(Δt)``).
"""

from __future__ import annotations

import csv
import json
import os
import re
import zipfile
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int, PRNGKeyArray

from ..simulate import simulate
from ..solve import solve, solve_adaptive
from ..trajectory import read_npz, save_npz

FORMAT = "sphnn.nn dataset"
FORMAT_VERSION = 1


class Dataset(eqx.Module):
    """Trajectories for training and evaluating learned models.

    Attributes
    ----------
    t: ``(N, T)`` times of each trajectory (strictly increasing).
    x: ``(N, T, n)`` observed states.
    dx: ``(N, T, n)`` time derivatives (exact or finite differences), or ``None``.
    energy: ``(N, T)`` true energy ``H(x)`` of the noise-free states, or ``None``.
    u: ``(N, T, m)`` measured inputs (a CSV's input columns), or ``None``.
    meta: JSON-serialisable description (system, parameters, sampler, how
        derivatives were obtained, measurement noise, seed, source file).
    """

    t: Float[Array, "N T"]
    x: Float[Array, "N T n"]
    dx: Float[Array, "N T n"] | None = None
    energy: Float[Array, "N T"] | None = None
    meta: dict = eqx.field(default_factory=dict)
    u: Float[Array, "N T m"] | None = None

    def __check_init__(self):
        _check_arrays(np.asarray(self.t), np.asarray(self.x),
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
        """Read an ``.npz`` written by :meth:`save` (or any file
        :func:`load_trajectories` accepts)."""
        return load_trajectories(path)

    def to_trajectory(self):
        """The states as a :class:`sphnn.Trajectory` (needs a common time grid)."""
        from ..trajectory import Trajectory

        t = np.asarray(self.t)
        if not np.allclose(t, t[:1]):
            raise ValueError("to_trajectory needs all trajectories on the same time grid")
        return Trajectory(t=jnp.asarray(t[0]), x=self.x, meta=dict(self.meta))


# ------------------------------------------------------------ generation
def uniform(low: float | Float[Array, " n"] = -1.0, high: float | Float[Array, " n"] = 1.0):
    """Initial-state sampler ``x₀ ~ U[low, high]ⁿ`` (per-component bounds allowed)."""

    def sample(key: PRNGKeyArray, n_traj: int, n: int) -> Float[Array, "N n"]:
        lo = jnp.broadcast_to(jnp.asarray(low, float), (n,))
        hi = jnp.broadcast_to(jnp.asarray(high, float), (n,))
        return jax.random.uniform(key, (n_traj, n), minval=lo, maxval=hi)

    sample.description = f"uniform[{_bounds_text(low)}, {_bounds_text(high)}]"
    return sample


def generate(
    system,
    n_traj: int,
    t1: float,
    dt: float,
    *,
    key: PRNGKeyArray,
    x0: Callable | Float[Array, "N n"] | None = None,
    t0: float = 0.0,
    measurement_noise: float = 0.0,
    substeps: int | None = None,
    scheme: str = "euler_maruyama",
    integrator: str = "rk4",
    rtol: float | None = None,
    excitation=None,
) -> Dataset:
    """Trajectories of ``system`` on ``[t0, t1]`` sampled every ``dt``.

    Parameters
    ----------
    system: any :class:`sphnn.PHS` (its default control, e.g. a forcing, applies).
    n_traj: number of trajectories.
    key: ``jax.random`` key for the initial states, the process noise and the
        measurement noise.
    x0: initial-state sampler ``(key, n_traj, n) -> (n_traj, n)`` (default
        :func:`uniform` on ``[−1, 1]ⁿ``) or the initial states themselves.
    measurement_noise: standard deviation of Gaussian noise added to the
        observed states (not to the derivatives or energies).
    substeps: integration steps per sampling interval: for a stochastic system
        (default 10) of ``scheme``; for a deterministic one (default 16) of the
        classical RK4 method (``integrator="rk4"``: for the damped mass-spring at
        ``dt = 0.1`` the states agree with the matrix exponential to 4e-11 over
        [0, 30]). ``integrator="diffrax"`` uses Diffrax's adaptive ``Tsit5`` to
        ``rtol`` (1e-10 in float64) instead (slower to compile).
    scheme: the SDE scheme for a stochastic system.
    excitation: drive the system's input port with a signal
        (:class:`sphnn.nn.excitation.Multisine`, ``FilteredNoise``, ``Steps`` or
        their name), one realisation per trajectory, recorded as ``u (N, T, m)``;
        derivatives are then forward differences (stochastic) or ``f(x, u)``.

    The derivatives ``dx`` are the exact vector field at the true states for a
    deterministic system, forward finite differences of the observed states
    otherwise (the last point repeats the backward difference).
    """
    n = system.state_dim
    if n_traj < 1:
        raise ValueError(f"n_traj must be ≥ 1, got {n_traj}")
    steps_f = (t1 - t0) / dt
    n_steps = round(steps_f)
    if n_steps < 1 or abs(steps_f - n_steps) > 1e-6 * max(1.0, steps_f):
        raise ValueError(f"(t1 − t0)/dt must be a positive integer, got {steps_f:.6g}")
    k_x0, k_path, k_meas = jax.random.split(key, 3)
    sampler = uniform(-1.0, 1.0) if x0 is None else x0
    if callable(sampler):
        X0 = jnp.asarray(sampler(k_x0, n_traj, n), dtype=float)
        x0_text = getattr(sampler, "description", getattr(sampler, "__name__", "callable"))
    else:
        X0 = jnp.asarray(sampler, dtype=float)
        x0_text = "given"
    if X0.shape != (n_traj, n):
        raise ValueError(f"initial states must have shape ({n_traj}, {n}), got {X0.shape}")
    ts = t0 + dt * jnp.arange(n_steps + 1, dtype=X0.dtype)
    info = {
        "system": system.name, "params": dict(system.params), "n_traj": n_traj,
        "t0": float(t0), "t1": float(t1), "dt": float(dt), "x0": x0_text,
        "measurement_noise": float(measurement_noise),
        "key": np.asarray(jax.random.key_data(key)).tolist(),
    }
    us = None
    if excitation is not None:  # one realisation per trajectory, passed as control=
        from .excitation import drive

        xs, us, dxs, energy, more = drive(system, excitation, X0, t0, t1, dt, key=k_path,
                                          substeps=substeps, scheme=scheme)
        info.update(more)
    elif system.is_stochastic:
        substeps = 10 if substeps is None else int(substeps)
        traj = simulate(system, X0, t1, dt / substeps, key=k_path, scheme=scheme,
                        save_every=substeps, t0=t0, keep_increments=False, progress=False)
        xs = traj.x
        dxs = _forward_differences(ts, xs)
        energy = _fields(system, ts, xs)[1]
        info.update(derivatives="forward finite differences", scheme=scheme, substeps=substeps)
    else:
        if integrator == "rk4":
            substeps = 16 if substeps is None else int(substeps)
            xs = solve(system, X0, t1, dt / substeps, scheme="rk4", save_every=substeps,
                       t0=t0).x
            info.update(solver="rk4", substeps=substeps)
        elif integrator == "diffrax":
            tol = rtol if rtol is not None else (1e-10 if X0.dtype == jnp.float64 else 1e-6)
            xs = solve_adaptive(system, X0, ts, rtol=tol, atol=tol)
            info.update(solver="diffrax.Tsit5", rtol=tol)
        else:
            raise ValueError(f"integrator must be 'rk4' or 'diffrax', got {integrator!r}")
        dxs, energy = _fields(system, ts, xs)
        info.update(derivatives="exact")
    if measurement_noise:
        xs = xs + measurement_noise * jax.random.normal(k_meas, xs.shape, xs.dtype)
        if system.is_stochastic:
            dxs = _forward_differences(ts, xs)
    if not bool(jnp.all(jnp.isfinite(xs))):
        raise ValueError("generate: the simulated states contain NaN/Inf; try a smaller dt")
    T = jnp.broadcast_to(ts, (n_traj, ts.shape[0]))
    return Dataset(T, xs, dxs, energy, meta=info, u=us)


@eqx.filter_jit
def _fields(system, ts, xs):
    dxs = jax.vmap(jax.vmap(lambda t, x: system.drift(t, x)), in_axes=(None, 0))(ts, xs)
    return dxs, jax.vmap(jax.vmap(system.hamiltonian))(xs)


def _forward_differences(ts, xs):
    # generate()'s derivatives of SDE paths: the Euler estimate of the drift.
    T = np.broadcast_to(np.asarray(ts), np.shape(xs)[:2])
    return jnp.asarray(estimate_derivatives(T, xs, order=1)[0], xs.dtype)


# ------------------------------------------------------------------ batches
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


# ----------------------------------------------------------------- loading
TIME_NAMES = ("t", "time")
TRAJECTORY_NAMES = ("trajectory", "traj", "path", "run", "id", "trajectory_id", "run_id")
ENERGY_NAMES = ("H", "energy")
_STATE = re.compile(r"^(q|p|x)(?:_?(\d+))?$")
_INPUT = re.compile(r"^u(?:_?(\d+))?$")
_DERIVATIVE_FORMS = ("d{s}", "d{s}dt", "d{s}/dt", "{s}_dot", "{s}dot", "d_{s}")

CSV_COLUMNS = (
    ("time", "t or time (or --time-column NAME)"),
    ("trajectory", "optional id: trajectory, traj, path, run or id (or --trajectory-column); "
                   "without one the file is a single trajectory"),
    ("states", "q, p (one degree of freedom); q1..qd, p1..pd; or x1..xn (or --state-columns "
               "a,b,...); the q's come before the p's, as the models expect x = (q, p)"),
    ("inputs", "optional u or u1..um (or --input-columns)"),
    ("derivatives", "optional, one per state: dq, dqdt, dq/dt or q_dot (estimated by "
                    "second-order central differences when absent)"),
    ("energy", "optional H or energy"),
)
"""The CSV layout :func:`load_trajectories` reads: (role, columns) pairs."""

CSV_LAYOUT = (
    "One row per sample, a header of named columns: "
    + "; ".join(f"{role}: {text}" for role, text in CSV_COLUMNS)
    + ". Any other column is refused by name (list it in --ignore-columns to skip it). All "
    "trajectories need the same number of rows, strictly increasing time and no NaN/Inf.")
"""The CSV layout in one paragraph (shown by ``sphnn train --help``)."""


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
    (``(N, T)``) and inputs ``u`` (``(N, T, m)``); a :class:`sphnn.Trajectory`
    file (``sphnn simulate --out``) is accepted as it is.

    CSV (the layout :data:`CSV_LAYOUT` describes; what
    :meth:`sphnn.Trajectory.to_csv` writes): a time column (``t`` or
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
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no data file at {path}")
    if path.suffix == ".npz":
        t, x, dx, energy, u, meta = _read_npz(path)
    elif path.suffix in (".csv", ".txt"):
        t, x, dx, energy, u, meta = _read_csv(path, time_column, trajectory_column,
                                              state_columns, input_columns, derivative_columns,
                                              energy_column, ignore_columns or [])
    else:
        raise ValueError(f"{path}: expected a .npz or .csv file, got {path.suffix!r}")
    _check_arrays(t, x, dx, energy, str(path), u=u)
    meta = {**meta, "source": str(path)}
    if dx is None:
        dx, how = estimate_derivatives(t, x)
        meta["derivatives"] = how
    else:
        meta.setdefault("derivatives", "given")
    if log is not None:
        log(f"derivatives: {meta['derivatives']}")
    return Dataset(jnp.asarray(t, float), jnp.asarray(x, float), jnp.asarray(dx, float),
                   None if energy is None else jnp.asarray(energy, float), meta=meta,
                   u=None if u is None else jnp.asarray(u, float))


def estimate_derivatives(t: np.ndarray, x: np.ndarray, *,
                         order: int = 2) -> tuple[np.ndarray, str]:
    """Time derivatives of sampled states ``x (N, T, n)`` at the times ``t (N, T)``.

    Second-order central differences (``numpy.gradient``: exact for
    quadratics, on non-uniform grids too; one-sided second order at the two
    ends), error ``O(Δt²)`` against ``O(Δt)`` for forward differences; with
    only two times (or ``order=1``), forward differences
    ``(x_{k+1} − x_k)/Δt`` with the last one repeated. Returns the estimate and
    a description of the method used.

    For paths of an SDE neither is an estimate of the drift at ``x_k`` (the
    central difference also sees the noise that led to ``x_k``): the
    drift–diffusion and likelihood losses read the increments ``x_{k+1} − x_k``
    and ignore these derivatives."""
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    if order == 1 or x.shape[1] < 3:
        d = np.diff(x, axis=1) / np.diff(t, axis=1)[..., None]
        return np.concatenate([d, d[:, -1:]], axis=1), "estimated: forward finite differences"
    dx = np.stack([np.gradient(x[i], t[i], axis=0, edge_order=2) for i in range(x.shape[0])])
    return dx, "estimated: second-order central differences"


def _read_npz(path):
    try:
        # The safe reader: a random, truncated or crafted file is named as such
        # (never NumPy's allow_pickle text, never a giant allocation).
        contents = read_npz(path, what="sphnn dataset (.npz)")
    except ValueError as err:
        if "object arrays" in str(err).lower():
            raise ValueError(
                f"{path}: holds object arrays (ragged trajectories?); sphnn needs rectangular "
                f"arrays t (N, T) and x (N, T, n) of equal lengths: resample or trim them"
            ) from err
        raise ValueError(f"{path} is not a readable .npz file: {err}") from err
    except (zipfile.BadZipFile, OSError, EOFError, AttributeError) as err:
        raise ValueError(f"{path} is not a readable .npz file: {err}") from err
    for key in ("t", "x"):
        if key not in contents:
            raise ValueError(f"{path}: missing array {key!r} (found {sorted(contents)}); "
                             f"expected t (T,) or (N, T) and x (N, T, n)")
    meta = {}
    if "meta" in contents:
        try:
            meta = json.loads(str(contents["meta"]))
        except json.JSONDecodeError:
            meta = {}
    meta = {k: v for k, v in meta.items() if k not in ("format", "format_version")}
    t = np.asarray(contents["t"], dtype=float)
    x = np.asarray(contents["x"], dtype=float)
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3:
        raise ValueError(f"{path}: x must have shape (N, T, n) or (T, n), got {x.shape}")
    if t.ndim == 1:
        if t.shape[0] != x.shape[1]:
            raise ValueError(
                f"{path}: ragged lengths: t has {t.shape[0]} times but x has {x.shape[1]}"
            )
        t = np.broadcast_to(t, x.shape[:2]).copy()
    arr = lambda k: None if contents.get(k) is None else np.asarray(contents[k], float)
    u = arr("u")
    if u is not None and u.ndim == 2 and x.shape[0] == 1:
        u = u[None]
    return t, x, arr("dx"), arr("energy"), u, meta


def _order_states(names: list[str]) -> list[str]:
    """Recognised state names in the order of ``x = (q, p)``: the q's, the p's
    (each by index), then the x's."""
    def key(c):
        m = _STATE.match(c)
        return ("qpx".index(m.group(1)), int(m.group(2) or 0))

    return sorted(names, key=key)


def _derivative_names(header, states):
    """The derivative column of each state under one naming (``dq`` …), or ``None``."""
    for form in _DERIVATIVE_FORMS:
        names = [form.format(s=s) for s in states]
        if all(n in header for n in names):
            return names
    return None


def _read_csv(path, time_column, trajectory_column, state_columns, input_columns,
              derivative_columns, energy_column, ignore_columns):
    with open(path, newline="") as f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ValueError(f"{path}: empty CSV file") from None
        rows = [r for r in reader if r and any(c.strip() for c in r)]
    if not rows:
        raise ValueError(f"{path}: the CSV has a header but no rows")
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise ValueError(f"{path}: duplicate column names {dup} in header {header}")

    def named(option, name):
        if name is not None and name not in header:
            raise ValueError(f"{path}: no {option} column {name!r} in header {header}")
        return name

    def pick(option, name, candidates, required=False):
        if name is not None:
            return named(option, name)
        found = next((c for c in candidates if c in header), None)
        if found is None and required:
            raise ValueError(
                f"{path}: no {option} column: expected one of {list(candidates)} (or name it: "
                f"--{option}-column NAME / {option}_column=NAME); header {header}")
        return found

    def named_list(option, names):
        missing = [c for c in names if c not in header]
        if missing:
            raise ValueError(f"{path}: {option} columns {missing} not in header {header}")
        return list(names)

    time_column = pick("time", time_column, TIME_NAMES, required=True)
    trajectory_column = pick("trajectory", trajectory_column, TRAJECTORY_NAMES)
    energy_column = pick("energy", energy_column, ENERGY_NAMES)
    ignore = named_list("ignored", ignore_columns)
    taken = {time_column, trajectory_column, energy_column, *ignore}
    if state_columns is None:
        state_columns = _order_states([c for c in header if c not in taken and _STATE.match(c)])
        if not state_columns:
            raise ValueError(
                f"{path}: no state columns recognised in header {header}: expected q, p; "
                f"q1..qd, p1..pd; or x1..xn (or name them: --state-columns a,b)")
    else:
        state_columns = named_list("state", state_columns)
    taken |= set(state_columns)
    if input_columns is None:
        input_columns = [c for c in header if c not in taken and _INPUT.match(c)]
    else:
        input_columns = named_list("input", input_columns)
    taken |= set(input_columns)
    if derivative_columns is None:
        derivative_columns = _derivative_names([c for c in header if c not in taken],
                                               state_columns)
    else:
        derivative_columns = named_list("derivative", derivative_columns)
        if len(derivative_columns) != len(state_columns):
            raise ValueError(f"{path}: {len(derivative_columns)} derivative columns for "
                             f"{len(state_columns)} states {state_columns}")
    taken |= set(derivative_columns or [])
    unknown = [c for c in header if c not in taken]
    if unknown:
        raise ValueError(
            f"{path}: column(s) {unknown} not recognised. Read as time: {time_column!r}, "
            f"trajectory id: {trajectory_column!r}, states: {state_columns}"
            + (f", inputs: {input_columns}" if input_columns else "")
            + ". Name what they are (--state-columns, --input-columns, --trajectory-column, "
            "--time-column) or skip them (--ignore-columns); see `sphnn train --help` for the "
            "layout")

    col = {name: j for j, name in enumerate(header)}
    numeric = [time_column, *state_columns, *input_columns, *(derivative_columns or []),
               *([energy_column] if energy_column else [])]
    values = np.full((len(rows), len(header)), np.nan)
    for r, row in enumerate(rows):
        if len(row) != len(header):
            raise ValueError(
                f"{path}: row {r + 2} has {len(row)} fields, the header has {len(header)}"
            )
        for c in numeric:
            cell = row[col[c]]
            try:
                values[r, col[c]] = float(cell)
            except ValueError:
                hint = (f"; if it is a trajectory id, pass --trajectory-column {c}"
                        if c in state_columns or c == time_column else "")
                raise ValueError(
                    f"{path}: row {r + 2}, column {c!r}: {cell!r} is not a number{hint}"
                ) from None
    for c in numeric:
        bad = np.flatnonzero(~np.isfinite(values[:, col[c]]))
        if bad.size:
            raise ValueError(
                f"{path}: NaN/Inf in column {c!r} at row {bad[0] + 2} "
                f"({bad.size} bad value(s)); remove or fill them"
            )
    if trajectory_column is None:
        groups = [np.arange(len(rows))]
        names = ["0"]
    else:
        ids = [row[col[trajectory_column]].strip() for row in rows]
        names = list(dict.fromkeys(ids))
        groups = [np.array([r for r, v in enumerate(ids) if v == name]) for name in names]
    lengths = [len(g) for g in groups]
    if len(set(lengths)) > 1:
        a, b = int(np.argmax(lengths)), int(np.argmin(lengths))
        raise ValueError(
            f"{path}: ragged lengths: trajectory {names[a]!r} has {lengths[a]} rows but "
            f"{names[b]!r} has {lengths[b]}; sphnn needs equal lengths (resample or trim)"
        )
    for name, g in zip(names, groups, strict=True):
        t = values[g, col[time_column]]
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            r = g[bad[0] + 1]
            hint = ("; several trajectories one after another? name their id column "
                    "(--trajectory-column NAME)" if trajectory_column is None else "")
            raise ValueError(
                f"{path}: time is not strictly increasing in trajectory {name!r} at row {r + 2} "
                f"(t = {t[bad[0] + 1]:.6g} after {t[bad[0]]:.6g}){hint}"
            )
    stack = lambda cols: np.stack([values[g][:, [col[c] for c in cols]] for g in groups])
    t = np.stack([values[g, col[time_column]] for g in groups])
    x = stack(state_columns)
    dx = stack(derivative_columns) if derivative_columns else None
    u = stack(input_columns) if input_columns else None
    energy = np.stack([values[g, col[energy_column]] for g in groups]) if energy_column else None
    meta = {"columns": {"time": time_column, "trajectory": trajectory_column,
                        "state": state_columns, "input": input_columns or None,
                        "derivatives": derivative_columns, "energy": energy_column,
                        "ignored": ignore or None},
            "n_trajectory_ids": len(names), "trajectory_ids": names[:20]}
    return t, x, dx, energy, u, meta


def _check_arrays(t, x, dx, energy, where, *, u=None):
    if x.ndim != 3:
        raise ValueError(f"{where}: x must have shape (N, T, n), got {x.shape}")
    if t.shape != x.shape[:2]:
        raise ValueError(
            f"{where}: ragged lengths: t has shape {t.shape} but x has {x.shape[:2]} times"
        )
    if x.shape[1] < 2:
        raise ValueError(f"{where}: trajectories need at least 2 times, got {x.shape[1]}")
    for name, a in (("t", t), ("x", x), ("dx", dx), ("energy", energy), ("u", u)):
        if a is None:
            continue
        if name == "dx" and a.shape != x.shape:
            raise ValueError(f"{where}: dx must have the shape of x {x.shape}, got {a.shape}")
        if name == "energy" and a.shape != x.shape[:2]:
            raise ValueError(f"{where}: energy must have shape {x.shape[:2]}, got {a.shape}")
        if name == "u" and (a.ndim != 3 or a.shape[:2] != x.shape[:2]):
            raise ValueError(f"{where}: u must have shape ({x.shape[0]}, {x.shape[1]}, m), "
                             f"got {a.shape}")
        if isinstance(a, jax.core.Tracer):
            continue
        finite = np.isfinite(a)
        if not finite.all():
            idx = np.argwhere(~finite)[0]
            raise ValueError(
                f"{where}: NaN/Inf in {name} at trajectory {idx[0]}"
                + (f", time index {idx[1]}" if len(idx) > 1 else "")
            )
    if not isinstance(t, jax.core.Tracer):
        bad = np.argwhere(np.diff(t, axis=1) <= 0)
        if bad.size:
            i, k = bad[0]
            raise ValueError(
                f"{where}: time is not strictly increasing in trajectory {i} at index {k + 1} "
                f"(t = {t[i, k + 1]:.6g} after {t[i, k]:.6g})"
            )


def _bounds_text(v) -> str:
    a = np.asarray(v, dtype=float)
    return f"{float(a):g}" if a.ndim == 0 else ",".join(f"{float(b):g}" for b in a)


__all__ = ["CSV_COLUMNS", "CSV_LAYOUT", "Batch", "Dataset", "estimate_derivatives", "generate",
           "load_trajectories", "make_batch", "sample_indices", "uniform"]
