"""One controlled Monte Carlo study: build a controller for a reference system, simulate
the closed loop on paths it was not designed on, verify ``E V(X_t)`` against the fitted
bound and measure the success rate. What ``sphnn control`` and the ``control``
experiment run.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import systems as registry
from ..solve import solve
from .closed_loop import closed_loop
from .compensation import noise_injection, stochastic_compensation
from .feedback import damping_injection
from .ida import potential_shaping
from .lqr import lqr, quadratic_lyapunov
from .lyapunov import lyapunov_check
from .neural import gradient_field_controller, train_gradient_field
from .tuning import expected_cost, scaled_gain, tune_cmaes

CONTROLLERS = ("damping", "ida", "lqr", "lqr_mu", "nn", "cmaes")

#: Defaults of the controller settings (``--set`` keys that are not system parameters).
DEFAULTS = {
    "gain": 1.0,            # damping: K; ida: the damping K_v
    "k_d": 2.0,             # ida: added stiffness of ½ k_d |q − q*|²
    "q_star": 0.5,          # ida: the shaped rest position
    "q": None,              # lqr: diagonal of Q (default 1)
    "r": 1.0,               # lqr: R
    "rho": None,            # lqr_mu: ρ of μ = −ρ s(x) y (None: ρ s(x*) = the largest
                            # damping gain the explicit step keeps stable, 1.5/(dt ∂²V/∂p²))
    "generations": 40,      # cmaes
    "population": 16,       # cmaes
    "std_init": 0.5,        # cmaes: initial step size in log-gain
    "cmaes_r": 0.01,        # cmaes: the fitness's weight R of u²
    "train_paths": 64,      # cmaes: paths per noise level in the fitness
    "nn_steps": 150,        # nn: optimiser steps
    "nn_c": 8.0,            # nn: the decrease rate c of the training condition
    "spread": 0.3,          # ball_and_beam: initial r ~ U[−spread, spread]·beam_length
    "control_period": None,  # sampled-data control Δ (zero-order hold)
}


def noise_params(name: str, sigma: float, params: dict) -> dict:
    """The system parameters for noise level ``sigma`` (ball_and_beam: the torque noise
    ``sigma`` and, unless given, the ball-momentum noise ``sigma_r = sigma``)."""
    out = dict(params)
    out["sigma"] = float(sigma)
    if name == "ball_and_beam" and "sigma_r" not in params:
        out["sigma_r"] = float(sigma)
    return out


@dataclass(frozen=True)
class Target:
    """The target set: ``description`` (for config.json) and ``x_star``."""

    description: str
    x_star: jax.Array
    tol: jax.Array  # per coordinate (inf: free)
    beam: float | None = None  # ball_and_beam: |r| ≤ beam/2 at all saved times

    def success(self, x) -> np.ndarray:
        """``(P,)``: the path is within the target set at the final time (and stayed on
        the beam)."""
        x = np.asarray(x)
        ok = np.all(np.abs(x[:, -1] - np.asarray(self.x_star)) <= np.asarray(self.tol), axis=-1)
        ok &= np.all(np.isfinite(x), axis=(1, 2))
        if self.beam is not None:
            ok &= np.all(np.abs(x[:, :, 0]) <= self.beam / 2, axis=1)
        return ok


def target_set(name: str, system, x_star) -> Target:
    n = system.state_dim
    if name == "ball_and_beam":
        L = float(dict(system.params)["beam_length"])
        tol = jnp.array([0.05, 0.1, jnp.inf, jnp.inf])
        return Target("|r| ≤ 0.05 m and |θ| ≤ 0.1 rad at t1, and |r| ≤ beam_length/2 "
                      "(ball on the beam) at every saved time", jnp.zeros(4), tol, L)
    d = n // 2
    tol = jnp.concatenate([jnp.full((d,), 0.1), jnp.full((n - d,), jnp.inf)])
    return Target(f"|q − q*|_∞ ≤ 0.1 at t1, q* = {np.asarray(x_star[:d]).round(4).tolist()}",
                  jnp.asarray(x_star), tol)


def initial_states(name: str, params: dict, n_paths: int, key, spread: float):
    """Initial states: ball_and_beam: balls at rest, ``r ~ U[−spread, spread]·beam_length``
    (``spread = 0.3``: 60 % of the beam), the beam level; others: the registry's initial
    state for every path."""
    if name == "ball_and_beam":
        L = float(params.get("beam_length", 1.0))
        r = jax.random.uniform(key, (n_paths,), minval=-spread * L, maxval=spread * L)
        z = jnp.zeros_like(r)
        return jnp.stack([r, z, z, z], axis=1), (
            f"balls at rest, r₀ ~ U[−{spread * L:g}, {spread * L:g}] m "
            f"({2 * spread:.0%} of the beam), θ₀ = 0")
    x0 = jnp.asarray(registry.initial_state(name, **params), float)
    return jnp.broadcast_to(x0, (n_paths, x0.shape[0])), f"x₀ = {np.asarray(x0).tolist()}"


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson's score interval for a success probability (default 95 %): unlike
    ``p̂ ± z·s.e.`` it stays inside [0, 1] and keeps its coverage near p = 1."""
    if n <= 0:
        raise ValueError(f"wilson_interval: n must be ≥ 1, got {n}")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def _shift(V, x_star):
    V0 = V(x_star)
    return lambda x: V(x) - V0


def build_controller(name: str, kind: str, params: dict, sigma: float, settings: dict, *,
                     key, log=None, levels=None):
    """``(ctrl, V, x_star, info)`` for controller ``kind`` on system ``name`` at noise
    ``sigma`` (``levels``: the noise levels a tuned or trained controller sees)."""
    if kind not in CONTROLLERS:
        raise ValueError(f"unknown controller {kind!r}; expected one of {list(CONTROLLERS)}")
    s = {**DEFAULTS, **settings}
    system = registry.get(name, **noise_params(name, sigma, params))
    n = system.state_dim
    levels = tuple(levels) if levels is not None else (
        (0.0, 0.5 * sigma, sigma) if sigma else (0.0,))
    info = {"kind": kind}
    x_star = jnp.zeros((n,))
    if kind == "damping":
        # Damping injection only removes energy: the target must already be a strict
        # minimum of H, or H is no Lyapunov function of the closed loop.
        low = float(jnp.linalg.eigvalsh(jax.hessian(system.hamiltonian)(x_star))[0])
        if low <= 0:
            raise ValueError(
                f"--controller damping on {name!r}: H has no strict minimum at the target "
                f"x* = 0 (smallest eigenvalue of ∇²H(x*) is {low:.3g}), so damping injection "
                "cannot stabilise it and H is no Lyapunov function; use --controller lqr, "
                "lqr_mu, nn or cmaes (or ida where its matching condition holds)")
        ctrl = damping_injection(system, s["gain"])
        V = _shift(closed_loop(system, ctrl).hamiltonian, x_star)
        return ctrl, V, x_star, info
    if kind == "ida":
        d = n // 2
        q_star = jnp.broadcast_to(jnp.asarray(s["q_star"], float), (d,))
        phi = lambda q: 0.5 * s["k_d"] * jnp.sum((q - q_star) ** 2)
        ctrl = potential_shaping(system, phi, s["gain"])
        H_d = ctrl.H_d
        x_star = jnp.concatenate([q_star, jnp.zeros((n - d,))])
        for _ in range(20):  # the rest point of H_d (Newton from q*)
            x_star = x_star - jnp.linalg.solve(jax.hessian(H_d)(x_star), jax.grad(H_d)(x_star))
        info["H_d"] = f"H + ½·{s['k_d']}·|q − {np.asarray(q_star).tolist()}|²"
        return ctrl, _shift(H_d, x_star), x_star, info
    base = lqr(registry.get(name, **noise_params(name, 0.0, params)),
               Q=None if s["q"] is None else jnp.diag(jnp.asarray(s["q"], float)),
               R=s["r"])
    info["lqr_gain"] = np.asarray(base.K).tolist()
    if kind == "lqr":
        return base, base.lyapunov, x_star, info
    if kind == "lqr_mu":
        rho = s["rho"]
        if rho is None:
            s0 = float(noise_injection(system, base.lyapunov, 0.0, x_star))
            rho = _kappa_max(base, s) / s0 if s0 > 0 else 0.0
        ctrl = base + stochastic_compensation(system, base.lyapunov, float(rho))
        info["rho"] = float(rho)
        return ctrl, base.lyapunov, x_star, info
    train_systems = [registry.get(name, **noise_params(name, lv, params)) for lv in levels]
    info["training_noise_levels"] = list(levels)
    if kind == "nn":
        kmax = _kappa_max(base, s)
        ctrl = gradient_field_controller(system, base, base.P, key=jax.random.fold_in(key, 11),
                                         kappa_max=kmax)
        region = _training_region(name, params, n, s["spread"])
        ctrl, hist = train_gradient_field(ctrl, train_systems, region,
                                          key=jax.random.fold_in(key, 12), c=s["nn_c"],
                                          steps=s["nn_steps"], batch=256, learning_rate=1e-2,
                                          log=log)
        info.update(kappa_max=kmax, c_train=s["nn_c"], history=hist,
                    training_region=[np.asarray(r).tolist() for r in region])
        return ctrl, ctrl.V, x_star, info
    # cmaes
    x0, _ = initial_states(name, params, int(s["train_paths"]), jax.random.fold_in(key, 21),
                           s["spread"])
    penalty = None
    if name == "ball_and_beam":
        half = 0.5 * float(params.get("beam_length", 1.0))
        penalty = lambda x: 1e3 * jax.nn.relu(jnp.abs(x[0]) - half) ** 2
    # ball_and_beam: r and θ weighted by 1/tol² of the target set (|r| ≤ 0.05, |θ| ≤ 0.1)
    Q = jnp.diag(jnp.array([400.0, 100.0, 0.1, 0.1])) if name == "ball_and_beam" else None
    cost = expected_cost(train_systems, x0, float(s.get("t_train", 8.0)),
                         float(s.get("dt", 0.01)), key=jax.random.fold_in(key, 22), Q=Q,
                         R=float(s["cmaes_r"]), penalty=penalty, save_every=10)
    ctrl, hist = tune_cmaes(cost, scaled_gain(base), lambda c: c.theta,
                            key=jax.random.fold_in(key, 23), generations=int(s["generations"]),
                            population=int(s["population"]),
                            std_init=float(s["std_init"]), log=log)
    info.update(tuned_gain=np.asarray(ctrl.K).tolist(), history=hist)
    P = quadratic_lyapunov(train_systems[0], ctrl)
    V = lambda x: x @ P @ x
    return ctrl, V, x_star, info


def _kappa_max(base, s) -> float:
    """The largest damping gain along ``Gᵀ∇V`` (V = zᵀPz, G on the last momentum) that
    Euler–Maruyama with step ``dt`` keeps well inside its stability limit."""
    return 1.5 / (float(s.get("dt", 0.01)) * 2 * float(base.P[-1, -1]))


def _training_region(name, params, n, spread):
    if name == "ball_and_beam":
        L = float(params.get("beam_length", 1.0))
        half = (spread + 0.05) * L
        return (jnp.array([-half, -0.2, -0.03, -0.03]), jnp.array([half, 0.2, 0.03, 0.03]))
    return (-jnp.ones(n), jnp.ones(n))


def evaluate(system, ctrl, V, x0, t1: float, dt: float, *, key, target: Target,
             control_period=None, save_every: int = 10, n_states: int = 4096,
             fit_on: str = "visited", pilot_paths: int = 256):
    """Simulate the closed loop from ``x0`` and verify ``E V``: returns
    ``(metrics, report, solution)``.

    ``fit_on="visited"``: ``(c, d)`` are fitted on ``n_states`` states visited by an
    independent pilot run (other key, same initial law), jittered by 2 % of their range;
    ``"box"``: on the box around the visited states, enlarged by 10 % (looser: its
    corners are states no path comes near). The pilot runs the first ``pilot_paths``
    initial states. The Monte Carlo check then runs on fresh paths from all of ``x0``;
    ``success_ci95`` is Wilson's 95 % interval of the success rate."""
    if fit_on not in ("visited", "box"):
        raise ValueError(f"fit_on must be 'visited' or 'box', got {fit_on!r}")
    pilot = solve(system, x0[:pilot_paths], t1, dt, key=jax.random.fold_in(key, 7),
                  control=ctrl, control_period=control_period, save_every=save_every,
                  keep_increments=False)
    xp = np.asarray(pilot.x)
    xp = xp[np.all(np.isfinite(xp), axis=(1, 2))].reshape(-1, xp.shape[-1])
    lo, hi = xp.min(0), xp.max(0)
    pad = 0.1 * (hi - lo) + 1e-6
    region = (jnp.asarray(lo - pad), jnp.asarray(hi + pad))
    states = None
    if fit_on == "visited":
        rng = np.random.default_rng(int(jax.random.randint(jax.random.fold_in(key, 8), (),
                                                           0, 2**31 - 1)))
        pick = xp[rng.integers(0, xp.shape[0], n_states)]
        states = jnp.asarray(pick + 0.02 * (hi - lo) * rng.standard_normal(pick.shape))
    sol = solve(system, x0, t1, dt, key=key, control=ctrl, control_period=control_period,
                save_every=save_every, keep_increments=False)
    x = np.asarray(sol.x)
    finite = np.all(np.isfinite(x), axis=(1, 2))
    closed = closed_loop(system, ctrl)
    report = lyapunov_check(closed, V, region=region, states=states,
                            key=jax.random.fold_in(key, 99), n_states=n_states, traj=sol)
    ok = target.success(x)
    u = np.asarray(sol.u)
    h = float(sol.t[1] - sol.t[0])
    effort = float(np.mean(np.sum(h * (np.sum(u[:, 1:-1] ** 2, -1)), 1)
                           + 0.5 * h * (np.sum(u[:, 0] ** 2, -1) + np.sum(u[:, -1] ** 2, -1))))
    metrics = {
        "success_rate": float(ok.mean()),
        "success_ci95": list(wilson_interval(int(ok.sum()), int(ok.size))),
        "paths": int(ok.size),
        "expected_V_final": report.details["expected_V_final"],
        "expected_V_bound": report.details["expected_V_bound_final"],
        "c": report.c, "d": report.d, "level_d_over_c": report.level,
        "bound_holds_at_every_saved_time": report.holds,
        "control_effort": effort,
        "diverged_paths": int((~finite).sum()),
        "lyapunov_verdict": report.verdict,
    }
    return metrics, report, sol


def run_control(name: str, kind: str, *, params: dict, settings: dict, sigma: float,
                paths: int, t1: float, dt: float, seed: int, out: Path, force: bool = False,
                log=None) -> dict:
    """``sphnn control``: build, simulate, verify, write ``config.json``,
    ``metrics.json`` and ``figures/*.png`` into ``out``; returns the metrics."""
    from . import plots as cplots

    out = Path(out)
    if out.exists() and any(out.iterdir()) and not force:
        raise FileExistsError(f"{out} exists and is not empty; pass --force to overwrite it")
    if paths < 2:
        raise ValueError(f"--paths must be ≥ 2, got {paths}")
    if not sigma >= 0:
        raise ValueError(f"--sigma must be ≥ 0, got {sigma}")
    unknown = sorted(set(settings) - set(DEFAULTS))
    if unknown:
        raise ValueError(f"unknown setting(s) {unknown}: neither a parameter of {name!r} "
                         f"({sorted(registry.parameters(name))}) nor a controller setting "
                         f"({sorted(DEFAULTS)})")
    settings = {**settings, "dt": dt}
    key = jax.random.key(seed)
    ctrl, V, x_star, info = build_controller(name, kind, params, sigma, settings,
                                             key=jax.random.fold_in(key, 1), log=log)
    system = registry.get(name, **noise_params(name, sigma, params))
    x0, x0_text = initial_states(name, params, paths, jax.random.fold_in(key, 2),
                                 float({**DEFAULTS, **settings}["spread"]))
    target = target_set(name, system, x_star)
    n_steps = round(t1 / dt)
    save_every = max(1, n_steps // 200)
    while n_steps % save_every:
        save_every -= 1
    metrics, report, sol = evaluate(system, ctrl, V, x0, t1, dt, key=jax.random.fold_in(key, 3),
                                    target=target, save_every=save_every,
                                    control_period=settings.get("control_period"))
    out.mkdir(parents=True, exist_ok=True)
    figures = cplots.single_run(out / "figures", sol, report, name=name, kind=kind)
    history = info.pop("history", None)
    config = {"system": name, "params": dict(system.params), "controller": kind,
              "controller_info": info, "settings": {**DEFAULTS, **settings}, "sigma": sigma,
              "paths": paths, "t1": t1, "dt": dt, "seed": seed, "save_every": save_every,
              "initial_states": x0_text, "target_set": target.description,
              "x_star": np.asarray(x_star).tolist()}
    if history is not None:
        metrics["training_history"] = {k: v for k, v in history.items()
                                       if isinstance(v, list)}
    metrics["figures"] = [str(f.relative_to(out)) for f in figures]
    (out / "config.json").write_text(json.dumps(config, indent=2, default=_json))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=_json))
    return metrics


def _json(v):
    if hasattr(v, "tolist"):
        return v.tolist()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return str(v)


