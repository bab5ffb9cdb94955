"""Excitation signals for identification data of systems with input ports.

An *excitation* is a recipe (a frozen description: amplitude, band, hold
time); ``excitation.sample(key, count, m, t0, t1)`` draws ``count``
independent realisations as one [`Signal`][sphnn.nn.excitation.Signal] (an ``eqx.Module`` whose
array leaves carry a leading ``count`` axis). One realisation is a function
``u(t, x) -> (m,)`` of time only: what [`sphnn.solve`][sphnn.solve.solve] takes as
``control=``. [`drive`][sphnn.nn.excitation.drive] simulates a system under one realisation per
trajectory and records the inputs with the states, which is what
``sphnn.nn.generate(..., excitation=...)`` calls.

Choices (the standard ones of system identification):

- [`Multisine`][sphnn.nn.excitation.Multisine]: ``u(t) = Σ_k a sin(2π f_k t + φ_k)`` with ``K``
  frequencies evenly spaced on ``[f_min, f_max]`` and independent uniform
  random phases (a random-phase multisine): a flat amplitude spectrum over
  the band, a crest factor near ``√2·√(log K)`` rather than ``√K``, and the
  amplitude ``a = rms·√(2/K)`` so that the per-channel RMS is ``rms``.
- [`FilteredNoise`][sphnn.nn.excitation.FilteredNoise]: white Gaussian noise through a first-order
  low-pass filter of time constant ``tau`` (an Ornstein–Uhlenbeck process, stationary
  from the start, standard deviation ``std``), sampled on knots ``hold``
  apart and linearly interpolated: a broadband signal whose bandwidth is
  ``1/(2π tau)``.
- [`Steps`][sphnn.nn.excitation.Steps]: piecewise-constant levels drawn uniformly from
  ``[−amplitude, amplitude]``, switching every ``hold`` time units (a random
  step sequence: transients and steady-state gains). [`drive`][sphnn.nn.excitation.drive] applies
  them as a zero-order hold (``control_period=hold``), so a stage of the
  scheme never sees the next level early.

Every draw takes an explicit ``jax.random`` key.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray


class Signal(eqx.Module):
    """Realised excitation(s): ``u(t, x) -> (m,)`` (one realisation), or a
    batch of them along the leading axis of every leaf (what ``sample``
    returns; ``signal[i]`` picks one, ``jax.vmap`` maps over them)."""

    @abc.abstractmethod
    def __call__(self, t, x=None) -> Float[Array, " m"]:
        """The excitation ``u(t)`` (``x`` is ignored: an open-loop signal)."""

    def __getitem__(self, i) -> Signal:
        return jax.tree_util.tree_map(lambda a: a[i], self)

    def values(self, ts: Float[Array, " T"]) -> Float[Array, "T m"]:
        """The realisation at the times ``ts``."""
        return jax.vmap(lambda t: self(t))(ts)


class MultisineSignal(Signal):
    """``u_j(t) = Σ_k a_jk sin(2π f_k t + φ_jk)``."""

    freq: Float[Array, "*batch K"]  # *batch: the count of a sample, none for one realisation
    amp: Float[Array, "*batch m K"]
    phase: Float[Array, "*batch m K"]

    def __call__(self, t, x=None):
        arg = 2 * jnp.pi * self.freq[None, :] * t + self.phase   # (m, K)
        return jnp.sum(self.amp * jnp.sin(arg), axis=-1)


class KnotSignal(Signal):
    """Values on knots ``t0 + j·hold``: linearly interpolated (``smooth``) or
    held (zero-order hold); constant beyond the last knot."""

    t0: Float[Array, "*batch"]  # *batch: the count of a sample, none for one realisation
    hold: Float[Array, "*batch"]
    levels: Float[Array, "*batch J m"]
    smooth: bool = eqx.field(static=True, default=True)

    def __call__(self, t, x=None):
        s = (t - self.t0) / self.hold
        J = self.levels.shape[0]
        j = jnp.clip(jnp.floor(s), 0, J - 1).astype(jnp.int32)
        if not self.smooth:
            return self.levels[j]
        j1 = jnp.minimum(j + 1, J - 1)
        w = jnp.clip(s - j, 0.0, 1.0)
        return (1 - w) * self.levels[j] + w * self.levels[j1]


def _positive(name: str, value) -> float:
    if not isinstance(value, int | float) or isinstance(value, bool) or not value > 0 \
            or not math.isfinite(value):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return float(value)


def _window(t0, t1) -> tuple[float, float]:
    if not t1 > t0:
        raise ValueError(f"excitation window needs t1 > t0, got t0={t0}, t1={t1}")
    return float(t0), float(t1)


@dataclass(frozen=True)
class Multisine:
    """Random-phase multisine with per-channel RMS ``rms`` over
    ``[f_min, f_max]`` (Hz, i.e. cycles per time unit), ``n_freq`` lines."""

    rms: float = 1.0
    f_min: float = 0.02
    f_max: float = 1.0
    n_freq: int = 16

    def __post_init__(self):
        _positive("Multisine: rms", self.rms)
        _positive("Multisine: f_min", self.f_min)
        _positive("Multisine: f_max", self.f_max)
        if self.f_max < self.f_min:
            raise ValueError(f"Multisine: f_max must be ≥ f_min, got {self.f_min}, {self.f_max}")
        if not isinstance(self.n_freq, int) or self.n_freq < 1:
            raise ValueError(f"Multisine: n_freq must be a positive integer, got {self.n_freq!r}")

    def sample(self, key: PRNGKeyArray, count: int, m: int, t0: float = 0.0,
               t1: float = 1.0) -> MultisineSignal:
        _window(t0, t1)
        K = self.n_freq
        freq = jnp.linspace(self.f_min, self.f_max, K)
        phase = jax.random.uniform(key, (count, m, K), maxval=2 * jnp.pi)
        amp = jnp.full((count, m, K), self.rms * math.sqrt(2.0 / K))
        return MultisineSignal(jnp.broadcast_to(freq, (count, K)), amp, phase)

    def describe(self) -> dict:
        return {"kind": "multisine", "rms": self.rms, "f_min": self.f_min, "f_max": self.f_max,
                "n_freq": self.n_freq}


@dataclass(frozen=True)
class FilteredNoise:
    """Low-pass filtered Gaussian noise: a stationary OU process of standard
    deviation ``std`` and time constant ``tau``, on knots ``hold`` apart
    (default ``tau/5``), linearly interpolated."""

    std: float = 1.0
    tau: float = 1.0
    hold: float | None = None

    def __post_init__(self):
        _positive("FilteredNoise: std", self.std)
        _positive("FilteredNoise: tau", self.tau)
        if self.hold is not None:
            _positive("FilteredNoise: hold", self.hold)

    def sample(self, key: PRNGKeyArray, count: int, m: int, t0: float = 0.0,
               t1: float = 1.0) -> KnotSignal:
        t0, t1 = _window(t0, t1)
        h = self.tau / 5 if self.hold is None else float(self.hold)
        J = int(math.ceil((t1 - t0) / h)) + 2
        a = math.exp(-h / self.tau)
        k0, k1 = jax.random.split(key)
        first = self.std * jax.random.normal(k0, (count, m))
        xi = self.std * math.sqrt(1 - a * a) * jax.random.normal(k1, (J - 1, count, m))

        def step(z, e):
            z = a * z + e
            return z, z

        _, rest = jax.lax.scan(step, first, xi)
        levels = jnp.concatenate([first[None], rest]).transpose(1, 0, 2)   # (count, J, m)
        return KnotSignal(jnp.full((count,), t0), jnp.full((count,), h), levels, smooth=True)

    def describe(self) -> dict:
        return {"kind": "filtered_noise", "std": self.std, "tau": self.tau, "hold": self.hold}


@dataclass(frozen=True)
class Steps:
    """Random steps: levels ``~ U[−amplitude, amplitude]`` held for ``hold``."""

    amplitude: float = 1.0
    hold: float = 2.0

    def __post_init__(self):
        _positive("Steps: amplitude", self.amplitude)
        _positive("Steps: hold", self.hold)

    def sample(self, key: PRNGKeyArray, count: int, m: int, t0: float = 0.0,
               t1: float = 1.0) -> KnotSignal:
        t0, t1 = _window(t0, t1)
        J = int(math.ceil((t1 - t0) / self.hold)) + 1
        levels = jax.random.uniform(key, (count, J, m), minval=-self.amplitude,
                                    maxval=self.amplitude)
        return KnotSignal(jnp.full((count,), t0), jnp.full((count,), self.hold), levels,
                          smooth=False)

    def describe(self) -> dict:
        return {"kind": "steps", "amplitude": self.amplitude, "hold": self.hold}


EXCITATIONS = {"multisine": Multisine, "filtered_noise": FilteredNoise, "steps": Steps}


def as_excitation(excitation):
    """An excitation object, or one built from its name (``"multisine"``,
    ``"filtered_noise"``, ``"steps"``) with default settings."""
    if isinstance(excitation, str):
        if excitation not in EXCITATIONS:
            raise ValueError(f"excitation must be one of {sorted(EXCITATIONS)} or an excitation "
                             f"object, got {excitation!r}")
        return EXCITATIONS[excitation]()
    if not hasattr(excitation, "sample"):
        raise ValueError(f"excitation must be sphnn.nn.Multisine(...), FilteredNoise(...), "
                         f"Steps(...) or their name, got {excitation!r}")
    return excitation


def drive(system, excitation, X0: Float[Array, "N n"], t0: float, t1: float, dt: float, *,
          key: PRNGKeyArray, substeps: int | None = None, scheme: str = "euler_maruyama",
          zoh: bool = True):
    """``system`` driven by one realisation of ``excitation`` per trajectory
    (passed to [`sphnn.solve`][sphnn.solve.solve] as ``control=``), saved every ``dt``
    (``substeps`` steps of ``scheme`` per interval, default 10; a
    deterministic system is integrated by RK4, default 16 substeps).

    Returns ``(xs (N, T, n), us (N, T, m), dxs (N, T, n), energy (N, T), info)``:
    the input recorded at ``t_k`` is ``u(t_k)``. ``zoh=True`` (default): it
    is applied as a zero-order hold over ``[t_k, t_{k+1})`` (a digital input;
    exactly what the losses assume, so the recorded samples describe the
    input completely; [`Steps`][sphnn.nn.Steps] hold their own levels);
    ``False``: the continuous signal at every stage (the losses' hold then
    errs by ``½Δt·u̇``, a force bias that a learned potential absorbs); the
    derivatives are forward differences ``(x_{k+1} − x_k)/Δt`` for a stochastic system and the exact
    ``f(t_k, x_k, u_k)`` for a deterministic one; ``energy`` is ``H(x_k)``."""
    excitation = as_excitation(excitation)
    m = system.input_dim
    if m == 0:
        raise ValueError(f"excitation given, but the system {system.name!r} has no input port G")
    stochastic = system.is_stochastic
    substeps = (10 if stochastic else 16) if substeps is None else int(substeps)
    N = X0.shape[0]
    k_sig, k_path = jax.random.split(key)
    signals = excitation.sample(k_sig, N, m, t0, t1)
    h = dt / substeps
    n_steps = int(round((t1 - t0) / h))
    keys = jax.random.split(k_path, N)
    hold = getattr(excitation, "hold", None) if isinstance(excitation, Steps) else None
    if hold is not None and abs(hold / h - round(hold / h)) > 1e-9 * (hold / h):
        hold = None  # not on the step grid: evaluated at every stage instead
    if hold is None and zoh:
        hold = dt
    xs = _driven_paths(system, signals, X0, keys, t0, h, n_steps, substeps,
                       scheme if stochastic else "rk4", hold)
    ts = t0 + dt * jnp.arange(xs.shape[1], dtype=X0.dtype)
    us = jax.vmap(lambda s: s.values(ts))(signals)
    if stochastic:
        d = jnp.diff(xs, axis=1) / dt
        dxs = jnp.concatenate([d, d[:, -1:]], axis=1)
    else:
        dxs = input_drift(system, ts, xs, us)
    energy = jax.vmap(jax.vmap(system.hamiltonian))(xs)
    info = {"excitation": excitation.describe(), "substeps": substeps,
            "input_recorded": "u(t_k) at each sampling time",
            "input_applied": "zero-order hold" if hold is not None else "continuous",
            "derivatives": "forward finite differences" if stochastic
            else "exact f(t, x, u) with the recorded input"}
    if stochastic:
        info["scheme"] = scheme
    return xs, us, dxs, energy, info


@eqx.filter_jit
def _driven_paths(system, signals, X0, keys, t0, h, n_steps, substeps, scheme, hold):
    # jitted at module level so that repeated calls with one system reuse the compilation
    from ..solve import solve

    def one(sig, x0, k):
        sol = solve(system, x0, None, h, key=k if system.is_stochastic else None,
                    scheme=scheme, control=sig, control_period=hold, save_every=substeps,
                    t0=t0, steps=n_steps,
                    keep_increments=False)
        return sol.x[0]

    return jax.vmap(one)(signals, X0, keys)


def recorded(us: Float[Array, "N T m"], t0: float, dt: float) -> KnotSignal:
    """Recorded inputs as signals, one per trajectory: ``u(t) = u_k`` on
    ``[t_k, t_{k+1})`` (the zero-order hold the losses assume)."""
    us = jnp.asarray(us, float)
    N = us.shape[0]
    # knots half a step early: floor((t_k − t0)/dt + ½) = k even when t_k is rounded down
    return KnotSignal(jnp.full((N,), t0 - 0.5 * dt), jnp.full((N,), dt), us, smooth=False)


def replay(system, us: Float[ArrayLike, "N T m"], X0: Float[ArrayLike, "P n"], t0: float,
           dt: float, *,
           key: PRNGKeyArray | None = None, substeps: int = 16,
           scheme: str = "rk4") -> Float[Array, "N T n"]:
    """``system`` driven by the recorded inputs ``us`` (one row per path, held
    over each sampling interval ``dt``, as the losses hold them) from ``X0``:
    the states at ``t0 + k·dt``, ``k = 0..T−1``, with ``substeps`` steps of
    ``scheme`` per interval (a stochastic system needs ``key`` and an SDE
    scheme)."""
    # X0's rows are named P, not N, in the annotation: the shape check below names the mismatch
    us = jnp.asarray(us, float)
    X0 = jnp.atleast_2d(jnp.asarray(X0, float))
    if us.ndim != 3 or us.shape[0] != X0.shape[0] or us.shape[2] != system.input_dim:
        raise ValueError(f"recorded inputs must have shape (paths, times, m) = "
                         f"({X0.shape[0]}, T, {system.input_dim}), got {tuple(us.shape)}")
    if us.shape[1] < 2:
        raise ValueError(f"recorded inputs need at least 2 times, got {us.shape[1]}")
    if system.is_stochastic and key is None:
        raise ValueError("replay: the system is stochastic, pass key=jax.random.key(seed)")
    substeps = int(substeps)
    keys = jax.random.split(jax.random.key(0) if key is None else key, X0.shape[0])
    h = float(dt) / substeps
    return _driven_paths(system, recorded(us, t0, dt), X0, keys, float(t0), h,
                         (us.shape[1] - 1) * substeps, substeps, scheme, float(dt))


def input_drift(system, ts, xs, us):
    """The vector field ``f(t_k, x_k, u_k)`` at recorded states and inputs."""
    f = lambda t, x, u: system.drift(t, x, u)
    return jax.vmap(jax.vmap(f, in_axes=(0, 0, 0)), in_axes=(None, 0, 0))(ts, xs, us)


__all__ = ["EXCITATIONS", "FilteredNoise", "KnotSignal", "Multisine", "MultisineSignal",
           "Signal", "Steps", "as_excitation", "drive", "input_drift", "recorded", "replay"]
