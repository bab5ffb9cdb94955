"""Training data generated from any SPHS: exact derivatives for deterministic
systems, the Euler estimate of the Itô drift (forward differences) for SDEs."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ...simulate import simulate
from ...solve import solve, solve_adaptive
from ..excitation import drive
from ._dataset import Dataset
from ._readers import estimate_derivatives

__all__ = ["generate", "uniform"]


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

    **Parameters**

    - `system`: any [`sphnn.PHS`][sphnn.PHS] (its default control, e.g. a forcing, applies).
    - `n_traj`: number of trajectories.
    - `key`: ``jax.random`` key for the initial states, the process noise and the
      measurement noise.
    - `x0`: initial-state sampler ``(key, n_traj, n) -> (n_traj, n)`` (default
      [`uniform`][sphnn.nn.data.uniform] on ``[−1, 1]ⁿ``) or the initial states themselves.
    - `measurement_noise`: standard deviation of Gaussian noise added to the
      observed states (not to the derivatives or energies).
    - `substeps`: integration steps per sampling interval: for a stochastic system
      (default 10) of ``scheme``; for a deterministic one (default 16) of the
      classical RK4 method (``integrator="rk4"``: for the damped mass-spring at
      ``dt = 0.1`` the states agree with the matrix exponential to 4e-11 over
      [0, 30]). ``integrator="diffrax"`` uses Diffrax's adaptive ``Tsit5`` to
      ``rtol`` (1e-10 in float64) instead (slower to compile).
    - `scheme`: the SDE scheme for a stochastic system.
    - `excitation`: drive the system's input port with a signal
      ([`sphnn.nn.excitation.Multisine`][sphnn.nn.excitation.Multisine], ``FilteredNoise``,
      ``Steps`` or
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


def _bounds_text(v) -> str:
    a = np.asarray(v, dtype=float)
    return f"{float(a):g}" if a.ndim == 0 else ",".join(f"{float(b):g}" for b in a)
