"""Lyapunov verification in expectation (arXiv:2509.06674, §6: "the expected value of
the Lyapunov function decreases over time").

[`lyapunov_check`][sphnn.control.lyapunov.lyapunov_check] evaluates the Itô generator ``LV`` (paper
eq. (50), [`sphnn.generator`][sphnn.generator]) on sampled states of a region, fits the
tightest ``(c, d)`` with ``LV ≤ −cV + d`` there, and checks the consequence

    E V(X_t) ≤ e^{−ct} E V(X_0) + d/c

on Monte Carlo paths with confidence bands.

*Tightest*: ``d(c) = max_i (LV_i + c V_i)`` is the least ``d`` for a given ``c``. If
some ``c > 0`` has ``d(c) ≤ 0`` the largest such ``c`` is taken with ``d = 0``
(exponential stability in mean). Otherwise the stationary level ``d(c)/c =
max_i (V_i + LV_i/c)`` is minimised: it is convex in ``1/c`` (a maximum of affine
functions), so a bracketed golden-section search finds the optimum.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtri

from ..calculus import generator


@dataclass(frozen=True)
class LyapunovReport:
    """The outcome of [`lyapunov_check`][sphnn.control.lyapunov.lyapunov_check].

    ``c``, ``d``: the fitted decrease rate and noise floor of ``LV ≤ −cV + d`` on the
    sampled region; ``level = d/c`` (``0`` when ``d = 0``). ``holds``: the Monte Carlo
    ``E V(X_t)`` stays under ``e^{−ct}E V(X_0) + d/c`` at every saved time (``None``
    without a Monte Carlo part). ``verdict``: the finding in words. ``details``: the
    numbers behind it; ``series``: ``t``, ``mean``, ``lo``, ``hi``, ``bound``."""

    c: float
    d: float
    level: float
    holds: bool | None
    verdict: str
    confidence: float
    details: dict = field(default_factory=dict)
    series: dict | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        return {"c": self.c, "d": self.d, "level": self.level, "holds": self.holds,
                "verdict": self.verdict, "confidence": self.confidence, "details": self.details}

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, ensure_ascii=False, default=float)

    def __str__(self) -> str:
        return self.verdict


def fit_decrease(LV, V) -> tuple[float, float]:
    """The tightest ``(c, d)`` with ``LV_i ≤ −c V_i + d`` for all samples (module
    docstring)."""
    LV, V = np.asarray(LV, float), np.asarray(V, float)
    ok = np.isfinite(LV) & np.isfinite(V)
    if not ok.all():
        raise ValueError(f"lyapunov_check: LV or V is not finite at {int((~ok).sum())} states")
    if (V < 0).any():
        raise ValueError(f"lyapunov_check: V must be ≥ 0, got {V.min():.3g}")
    pos = V > 1e-12 * max(1.0, V.max())
    if np.all(LV[~pos] <= 0) and pos.any():
        c0 = float(np.min(-LV[pos] / V[pos]))
        if c0 > 0:
            return c0, 0.0
    if not (LV > 0).any():
        return 0.0, 0.0  # LV ≤ 0 with no rate: stable, no decrease guaranteed

    def g(s):  # d(c)/c at s = 1/c
        return float(np.max(V + s * LV))

    hi = 1.0 / float(np.max(np.abs(LV[pos] / V[pos]))) if pos.any() else 1.0
    for _ in range(400):  # bracket: g convex, → ∞ as s → ∞ since some LV_i > 0
        if g(2 * hi) > g(hi):
            break
        hi *= 2
    lo, top = 0.0, 2 * hi
    phi = (math.sqrt(5) - 1) / 2
    for _ in range(200):
        a, b = top - phi * (top - lo), lo + phi * (top - lo)
        if g(a) < g(b):
            top = b
        else:
            lo = a
    s = max(0.5 * (lo + top), 1e-12 * hi)
    c = 1.0 / s
    return c, max(0.0, c * g(s))


def _sample_region(region, n_states, key, dtype):
    low, high = (jnp.asarray(v, dtype) for v in region)
    if low.shape != high.shape or low.ndim != 1 or not bool(jnp.all(high > low)):
        raise ValueError("region must be (low, high), two (n,) arrays with high > low")
    u = jax.random.uniform(key, (n_states, low.shape[0]), dtype)
    return low[None] + (high - low)[None] * u


def lyapunov_check(closed, V: Callable | None = None, *, region=None, states=None,
                   key=None, n_states: int = 4096, x0=None, t1: float | None = None,
                   dt: float | None = None, n_paths: int = 1000, save_every: int = 1,
                   scheme: str = "euler_maruyama", control=None, confidence: float = 0.99,
                   c: float | None = None, rtol: float = 0.01,
                   simulate_fn: Callable | None = None, traj=None) -> LyapunovReport:
    """Verify ``LV ≤ −cV + d`` and ``E V(X_t) ≤ e^{−ct}E V(X_0) + d/c`` for the
    closed loop ``closed`` (a [`sphnn.PHS`][sphnn.PHS], e.g. from
    [`sphnn.control.closed_loop`][sphnn.control.closed_loop]).

    **Parameters**

    - `V`: the Lyapunov function (default: the closed loop's storage ``closed.hamiltonian``).
    - `region`: ``(low, high)`` box to sample ``n_states`` states from (with ``key``), or
      ``states`` ``(k, n)`` given.
    - `c`: fix the rate and fit ``d`` only.
    - `x0`, `t1`, `dt`, `n_paths`: the Monte Carlo part (``x0``: ``(n,)`` or ``(P, n)``;
      ``key`` draws the paths). Without ``t1`` only the generator fit is made.
    - `control`: an input for ``closed`` (``None``: its own default input).
    - `confidence`: level of the simultaneous bands ``mean ± z s/√P`` over the ``T`` saved
      times (Bonferroni: ``z = Φ⁻¹(1 − (1 − confidence)/(2T))``).
    - `rtol`: relative allowance on the bound for the time-discretisation bias of the
      scheme (the paths are of the discrete chain, whose law differs by ``O(dt)``).
    - `simulate_fn`: replaces [`sphnn.simulate`][sphnn.simulate.simulate] (same signature), e.g.
      a sampled-data run.
    - `traj`: paths already simulated (a [`sphnn.Trajectory`][sphnn.Trajectory] or
      [`sphnn.Solution`][sphnn.Solution] of ``closed``, paths it was not fitted on) instead of
      simulating them here.
    """
    V = closed.hamiltonian if V is None else V
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    dtype = jnp.result_type(float)
    if states is None:
        if region is None:
            raise ValueError("lyapunov_check: pass region=(low, high) (with key) or states")
        if key is None:
            raise ValueError("lyapunov_check: key is required to sample the region")
        states = _sample_region(region, n_states, jax.random.fold_in(key, 0), dtype)
    xs = jnp.atleast_2d(jnp.asarray(states, dtype))
    if xs.shape[-1] != closed.state_dim:
        raise ValueError(f"states must have {closed.state_dim} components, got {xs.shape}")
    L = generator(closed, V)
    u_of = (lambda x: None) if control is None else (lambda x: control(0.0, x))
    LV = np.asarray(jax.vmap(lambda x: L(0.0, x, u_of(x)))(xs))
    Vs = np.asarray(jax.vmap(V)(xs))
    if c is None:
        c_fit, d_fit = fit_decrease(LV, Vs)
    else:
        c_fit, d_fit = float(c), max(0.0, float(np.max(LV + c * Vs)))
    level = d_fit / c_fit if c_fit > 0 and math.isfinite(c_fit) else (
        0.0 if d_fit == 0 else math.inf)
    slack = LV + c_fit * Vs - d_fit if math.isfinite(c_fit) else LV
    details = {"n_states": int(xs.shape[0]), "max_LV": float(LV.max()),
               "max_slack": float(slack.max()),
               "fraction_decreasing": float(np.mean(LV < 0))}
    if region is not None:
        details["region"] = [np.asarray(r, float).tolist() for r in region]
    fit_words = (f"LV ≤ −{c_fit:.4g}·V + {d_fit:.4g} on {xs.shape[0]} sampled states "
                 f"(stationary level d/c = {level:.4g})")
    if t1 is None and traj is None:
        return LyapunovReport(c_fit, d_fit, level, None, fit_words + "; no Monte Carlo check",
                              confidence, details)

    if traj is None:
        if key is None:
            raise ValueError("lyapunov_check: key is required for the Monte Carlo paths")
        if dt is None or x0 is None:
            raise ValueError("lyapunov_check: dt and x0 are required with t1")
        from ..simulate import simulate

        run = simulate if simulate_fn is None else simulate_fn
        x0 = jnp.asarray(x0, dtype)
        traj = run(closed, x0, t1, dt, key=jax.random.fold_in(key, 1),
                   n_paths=None if x0.ndim == 2 else n_paths, scheme=scheme, control=control,
                   save_every=save_every, keep_increments=False)
    t, x = np.asarray(traj.t), jnp.asarray(traj.x)
    Vt = np.asarray(jax.vmap(jax.vmap(V))(x))
    P = Vt.shape[0]
    z = float(ndtri(1.0 - (1.0 - confidence) / (2.0 * len(t))))
    mean = Vt.mean(0)
    se = Vt.std(0, ddof=1) / math.sqrt(P) if P > 1 else np.zeros_like(mean)
    lo, hi = mean - z * se, mean + z * se
    decay = np.exp(-c_fit * t) if math.isfinite(c_fit) else (t == 0).astype(float)
    bound = decay * mean[0] + level
    excess = lo - bound * (1 + rtol)  # > 0: significantly above the bound
    holds = bool(np.all(excess <= 1e-12 * (1 + abs(mean[0]))))
    outside = None
    if region is not None:
        low, high = (np.asarray(r, float) for r in region)
        xn = np.asarray(x)
        outside = float(np.mean(np.any((xn < low) | (xn > high), axis=-1)))
    worst = int(np.argmax(excess))
    details.update({"n_paths": P, "rtol": rtol, "z": z, "t1": float(t[-1]),
                    "expected_V_0": float(mean[0]), "expected_V_final": float(mean[-1]),
                    "expected_V_bound_final": float(bound[-1]),
                    "max_excess": float(excess[worst]), "worst_time": float(t[worst]),
                    "fraction_outside_region": outside})
    if holds:
        verdict = (f"verified: {fit_words}; the Monte Carlo E V(X_t) ({P} paths, "
                   f"{confidence:.0%} bands) stays under e^(−ct)E V(X_0) + d/c at all "
                   f"{len(t)} saved times (at t1: E V = {mean[-1]:.4g} ± {z * se[-1]:.2g}, bound "
                   f"{bound[-1]:.4g})")
    else:
        verdict = (f"NOT verified: {fit_words}, but the Monte Carlo E V(X_t) exceeds the "
                   f"bound by {excess[worst]:.3g} at t = {t[worst]:.4g} (beyond its "
                   f"{confidence:.0%} band)")
    if outside:
        verdict += (f"; {outside:.1%} of the path states left the sampled region, where the "
                    "fit says nothing")
    series = {"t": t, "mean": mean, "lo": lo, "hi": hi, "bound": bound,
              "V": Vt}
    return LyapunovReport(c_fit, d_fit, level, holds, verdict, confidence, details, series)
