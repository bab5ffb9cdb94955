"""Experiment ``control``: stochastic control of SPHS, the paper's outlook
(arXiv:2509.06674, §6), ball-and-beam included.

1. Damping injection on the noisy mass-spring: the stationary ``E[H]`` of the closed
   loop against its closed form (the Lyapunov equation ``AP + PAᵀ + ΣΣᵀ = 0`` of the
   linear closed loop, SciPy), and ``lyapunov_check``'s ``d/c`` against that level.
2. IDA-PBC's matching condition: potential shaping in the ball position of the
   ball-and-beam is refused (the ball is not actuated).
3. Sampled-data control: the energy a zero-order hold adds, from the ledger.
4. Ball-and-beam at several noise levels: the LQR of the linearisation (the
   deterministic design ``K``), ``K`` with the stochastic compensation ``μ``, the neural
   gradient-field controller and CMA-ES-tuned gains; success rate, ``E V(X_t)`` under
   the fitted bound, control effort.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from .. import energy_ledger, systems
from ..control import (
    MatchingError,
    closed_loop,
    damping_injection,
    lyapunov_check,
    potential_shaping,
)
from ..control import plots as cplots
from ..control.run import build_controller, evaluate, initial_states, noise_params, target_set
from ..control.sampled import sampling_energy
from ..simulate import simulate
from ..solve import solve
from .base import Claim, Context, Result
from .settings import Settings

CONTROLLER_LABELS = {"lqr": "LQR (K, no μ)", "lqr_mu": "LQR + μ", "nn": "neural gradient field",
                     "cmaes": "CMA-ES-tuned"}


@dataclass(frozen=True)
class ControlSettings(Settings):
    """The settings of the control experiment; the defaults are the quick profile.

    ``ms_*``: the damping-injection check on the noisy mass-spring; the rest: the
    ball-and-beam study (noise levels ``sigmas``, ``paths`` evaluation paths on
    ``[0, t1]`` with step ``dt``, ``generations`` of CMA-ES, ``nn_steps`` steps
    of the neural controller's training, the ``controllers`` compared)."""

    ms_paths: int = 2000
    ms_dt: float = 0.005
    sigmas: tuple[float, ...] = (0.0, 0.003, 0.006, 0.01)
    paths: int = 1000
    t1: float = 10.0
    dt: float = 0.01
    generations: int = 40
    nn_steps: int = 150
    controllers: tuple[str, ...] = ("lqr", "lqr_mu", "nn", "cmaes")

    def __post_init__(self):
        unknown = [c for c in self.controllers if c not in CONTROLLER_LABELS]
        if unknown or not self.controllers:
            raise ValueError(f"--set controllers: expected some of {list(CONTROLLER_LABELS)}, "
                             f"got {list(self.controllers)}")
        if not self.sigmas or min(self.sigmas) < 0:
            raise ValueError(f"--set sigmas: expected noise levels ≥ 0, got {list(self.sigmas)}")
        for name in ("ms_paths", "paths", "generations", "nn_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"--set {name}: expected ≥ 1, got {getattr(self, name)}")
        for name in ("ms_dt", "t1", "dt"):
            if not getattr(self, name) > 0:
                raise ValueError(f"--set {name}: expected > 0, got {getattr(self, name)}")

    @classmethod
    def full(cls):
        """The paper-sized profile."""
        return cls(ms_paths=10000, ms_dt=0.002, sigmas=(0.0, 0.0025, 0.005, 0.0075, 0.01),
                   paths=4000, dt=0.005, generations=60, nn_steps=600)


SETTINGS = ControlSettings


def _mass_spring(ctx: Context, cfg: ControlSettings):
    c0, k, sigma = 0.1, 0.4, 0.3
    gamma = c0 + k
    paths = cfg.ms_paths
    dt = cfg.ms_dt
    system = systems.mass_spring(c=c0, sigma=sigma)
    ctrl = damping_injection(system, k)
    closed = closed_loop(system, ctrl)
    A = np.array([[0.0, 1.0], [-1.0, -gamma]])
    S = np.array([[0.0], [sigma]])
    P_inf = solve_continuous_lyapunov(A, -S @ S.T)
    EH_exact = 0.5 * float(np.trace(P_inf))  # H = ½|x|² (m = k = 1)
    traj = simulate(closed, jnp.zeros(2), 40.0, dt, key=ctx.key(1), n_paths=paths,
                    save_every=round(0.1 / dt), keep_increments=False)
    H = np.asarray(jax.vmap(jax.vmap(closed.hamiltonian))(traj.x))
    t = np.asarray(traj.t)
    tail = H[:, t >= 15.0]
    EH_mc = float(tail.mean())
    se = float(tail.mean(1).std(ddof=1) / math.sqrt(paths))
    # V = H + (γ/2) q p solves AᵀP + PA = −γP: LV = −γV + σ²/2 exactly, E V_∞ = E H_∞.
    V = lambda x: closed.hamiltonian(x) + 0.5 * gamma * x[0] * x[1]
    rep = lyapunov_check(closed, V, region=(jnp.array([-2.0, -2.0]), jnp.array([2.0, 2.0])),
                         key=ctx.key(2), x0=jnp.array([1.5, 0.0]), t1=20.0, dt=dt,
                         n_paths=min(paths, 2000), save_every=round(0.1 / dt))
    band = 2.58 * H.std(0, ddof=1) / math.sqrt(paths)
    fig = cplots.curve(
        ctx.figures / "mass_spring_stationary.png", t,
        {"Monte Carlo E[H(X_t)] (99% band)": H.mean(0)}, xlabel="time t", ylabel="E[H]",
        title="damping injection u = −k y on the noisy mass-spring",
        bands={"Monte Carlo E[H(X_t)] (99% band)": (H.mean(0) - band, H.mean(0) + band)},
        hlines={f"closed form (Lyapunov eq.) {EH_exact:.4g}": EH_exact,
                f"lyapunov_check d/c = {rep.level:.4g}": rep.level})
    return {"gamma": gamma, "sigma": sigma, "k": k, "EH_exact": EH_exact, "EH_mc": EH_mc,
            "EH_se": se, "z": (EH_mc - EH_exact) / se, "c": rep.c, "d": rep.d,
            "level": rep.level, "level_rel_err": abs(rep.level - EH_exact) / EH_exact,
            "lyapunov_holds": rep.holds, "verdict": rep.verdict}, fig


def _matching_refusal():
    system = systems.ball_and_beam()
    try:
        potential_shaping(system, lambda q: 0.5 * 5.0 * q[0] ** 2 + 0.5 * q[1] ** 2, 0.1)
    except MatchingError as err:
        return True, str(err)
    return False, "accepted"


def _sampled_data(ctx: Context):
    system = systems.mass_spring(c=0.0, sigma=0.0)
    ctrl = damping_injection(system, 1.0)
    dt = 0.01
    out = {}
    series = {}
    for period in (dt, 0.1, 0.3):
        sol = solve(system, jnp.array([1.0, 0.0]), 10.0, dt, control=ctrl, control_period=period,
                    save_every=1)
        E = np.asarray(sampling_energy(system, sol, ctrl))
        from ..trajectory import Trajectory

        traj = Trajectory(t=sol.t, x=sol.x, u=sol.u, y=sol.y)
        led = energy_ledger(system, traj)
        out[f"{period:g}"] = {"sampling_energy": float(E[0, -1]),
                              "supplied": float(led.supplied[0, -1]),
                              "H_final": float(led.H0[0] + led.stored[0, -1]),
                              "ledger_residual": float(led.residual[0, -1])}
        series[f"Δ = {period:g}"] = (np.asarray(sol.t), E[0])
    fig = cplots.curve(ctx.figures / "sampled_data_energy.png", None, series, xlabel="time t",
                       ylabel="∫ yᵀ(u_held − β(x)) dt",
                       title="energy the zero-order hold adds (u = −y, mass-spring)")
    return out, fig


def run(ctx: Context) -> Result:
    cfg = ControlSettings.of(ctx)
    sigmas = [float(v) for v in cfg.sigmas]
    paths, t1, dt = cfg.paths, cfg.t1, cfg.dt
    generations, nn_steps = cfg.generations, cfg.nn_steps
    controllers = list(cfg.controllers)
    spread = 0.3
    figs = []
    ms, fig = _mass_spring(ctx, cfg)
    figs.append(fig)
    refused, refusal_text = _matching_refusal()
    sampled, fig = _sampled_data(ctx)
    figs.append(fig)

    name, params = "ball_and_beam", {}
    settings = {"generations": generations, "nn_steps": nn_steps, "dt": dt, "spread": spread}
    designs, infos = {}, {}
    for kind in controllers:
        ctrl, V, x_star, info = build_controller(
            name, kind, params, max(sigmas), settings, key=ctx.key(10), levels=sigmas)
        designs[kind] = (ctrl, V)
        infos[kind] = info
    x0, x0_text = initial_states(name, params, paths, ctx.key(20), spread)
    results, series, finals = {}, {}, {}
    top_sys = systems.get(name, **noise_params(name, max(sigmas), params))
    for kind in controllers:
        ctrl, V = designs[kind]
        results[kind] = {}
        for i, sigma in enumerate(sigmas):
            # The plant at σ: the top level's Σ scaled (one compilation for all levels).
            system = eqx.tree_at(lambda s: s.noise, top_sys, top_sys.noise * (sigma / max(sigmas)))
            # μ is built for one noise level: rebuild it (and the networks' plant) per σ.
            c_sig = _for_system(kind, ctrl, system)
            target = target_set(name, system, jnp.zeros(4))
            m, rep, sol = evaluate(system, c_sig, V, x0, t1, dt, key=jax.random.fold_in(
                ctx.key(30), i), target=target, save_every=10)
            results[kind][f"{sigma:g}"] = m
            series.setdefault(f"σ = {sigma:g}", {})[CONTROLLER_LABELS[kind]] = rep.series
            if i == len(sigmas) - 1:
                finals[CONTROLLER_LABELS[kind]] = (np.asarray(sol.t), np.asarray(sol.x))
    figs.append(cplots.expected_V(ctx.figures / "expected_V.png", series,
                                  title="ball-and-beam: E V(X_t) (99% bands) and its bound"))
    t_final = next(iter(finals.values()))[0]
    figs.append(cplots.sample_paths(
        ctx.figures / "sample_paths.png", t_final, {k: v[1] for k, v in finals.items()},
        title=f"ball-and-beam at σ = {max(sigmas):g}: sample paths"))
    rates = {CONTROLLER_LABELS[k]: [results[k][f"{s:g}"]["success_rate"] for s in sigmas]
             for k in controllers}
    cis = {CONTROLLER_LABELS[k]: [results[k][f"{s:g}"]["success_ci95"] for s in sigmas]
           for k in controllers}
    figs.append(cplots.success_vs_sigma(ctx.figures / "success_vs_sigma.png", sigmas, rates,
                                        title="ball-and-beam: success rate against noise",
                                        intervals=cis))
    if "cmaes" in infos:
        figs.append(cplots.tuning_history(
            ctx.figures / "cmaes_history.png", {"CMA-ES (evosax)": infos["cmaes"]["history"]},
            title="CMA-ES: expected cost over the noise levels"))
    if "nn" in infos:
        h = infos["nn"]["history"]
        figs.append(cplots.curve(
            ctx.figures / "nn_training.png", np.asarray(h["step"]),
            {"decrease loss ℓ(θ)": h["loss"]}, xlabel="optimiser step", ylabel="loss",
            title="neural gradient field: E max(0, L V + cV − d)", logy=True))

    # ------------------------------------------------------------- claims
    top = f"{max(sigmas):g}"
    best = [k for k in ("cmaes", "nn") if k in results]
    # decided on Wilson's 95 % intervals: the tuned/trained controller's lower edge ≥ 0.95 at
    # every σ, a baseline's upper edge < 0.95 at some σ
    good = {k: all(results[k][f"{s:g}"]["success_ci95"][0] >= 0.95 for s in sigmas)
            for k in best}
    base_low = {k: min(results[k][f"{s:g}"]["success_ci95"][1] for s in sigmas)
                for k in ("lqr", "lqr_mu") if k in results}
    bounds_ok = {k: all(results[k][f"{s:g}"]["bound_holds_at_every_saved_time"]
                        for s in sigmas) for k in results}
    fmt_rates = "; ".join(f"{CONTROLLER_LABELS[k]}: " + ", ".join(
        f"{results[k][f'{s:g}']['success_rate']:.3f}" for s in sigmas) for k in controllers)
    claims = [
        Claim("damping injection: stationary E[H] of the closed loop = its closed form",
              "E[H] decreases to a level set by the noise (§6: Itô analysis)",
              f"MC {ms['EH_mc']:.5f} ± {ms['EH_se']:.5f} vs Lyapunov equation "
              f"{ms['EH_exact']:.5f} (z = {ms['z']:.2f})", abs(ms["z"]) < 3.5,
              f"Euler–Maruyama, dt = {cfg.ms_dt:g}"),
        Claim("lyapunov_check: d/c = the stationary level",
              "L V ≤ −cV + d ⇒ E V(X_t) ≤ e^(−ct)E V(X_0) + d/c",
              f"c = {ms['c']:.4f}, d = {ms['d']:.4f}, d/c = {ms['level']:.5f} vs "
              f"{ms['EH_exact']:.5f} ({ms['level_rel_err']:.2%}); MC bound "
              f"{'holds' if ms['lyapunov_holds'] else 'fails'}",
              ms["level_rel_err"] < 0.10 and bool(ms["lyapunov_holds"])),
        Claim("IDA-PBC refuses a design whose matching condition fails",
              "the deterministic design K needs the matching PDE (why Colonius–Grüne)",
              "ball-and-beam, shaping the (unactuated) ball position: "
              + ("refused" if refused else "accepted"), refused),
        Claim("sampled-data control: the ledger shows the energy the hold adds",
              "hybrid continuous/discrete interconnection (§1.2)",
              ", ".join(f"Δ = {p}: {v['sampling_energy']:+.4f}" for p, v in sampled.items()),
              abs(sampled["0.01"]["sampling_energy"]) < 1e-12
              and sampled["0.3"]["sampling_energy"] > sampled["0.1"]["sampling_energy"] > 0),
        Claim("a controller tuned/trained for expected performance keeps success ≥ 0.95 at "
              "every noise level where the LQR or the uncompensated design falls below",
              "the stochastic control approach is validated in simulation (§6)",
              fmt_rates + f". At σ = {top}, 95 % intervals: " + "; ".join(
                  f"{CONTROLLER_LABELS[k]} [{results[k][top]['success_ci95'][0]:.3f}, "
                  f"{results[k][top]['success_ci95'][1]:.3f}]" for k in controllers),
              any(good.values()) and bool(base_low) and min(base_low.values()) < 0.95,
              f"{paths} paths; decided on Wilson 95 % intervals (lower edge ≥ 0.95 at every σ "
              "for the tuned or trained controller, upper edge < 0.95 for a baseline); "
              "success = " + target_set(name, systems.get(name), jnp.zeros(4)).description),
        Claim("E V(X_t) stays under the verified bound e^(−ct)E V₀ + d/c at every saved time",
              "the expected Lyapunov function decreases (§6)",
              ", ".join(f"{CONTROLLER_LABELS[k]}: {'yes' if v else 'NO'}"
                        for k, v in bounds_ok.items()),
              all(bounds_ok[k] for k in best) if best else None,
              "(c, d) fitted on states of an independent pilot run"),
        Claim("noise that does not vanish at the target leaves d > 0 (E V cannot go to 0)",
              "μ compensates the stochastic effects",
              ", ".join(f"σ = {s:g}: d = {results[controllers[0]][f'{s:g}']['d']:.3g}"
                        for s in sigmas),
              all(results[controllers[0]][f"{s:g}"]["d"] > 0 for s in sigmas if s > 0)),
    ]
    if "lqr_mu" in results and "lqr" in results:
        mu_gain = [results["lqr_mu"][f"{s:g}"]["success_rate"]
                   - results["lqr"][f"{s:g}"]["success_rate"] for s in sigmas]
        claims.append(Claim(
            "the compensation μ improves the deterministic design under noise",
            "u = −K(x) + μ(x), μ compensates the stochastic effects",
            "success gain " + ", ".join(f"{g:+.3f}" for g in mu_gain),
            bool(mu_gain[-1] > 0)))
    head = "cmaes" if "cmaes" in results else controllers[-1]
    metrics = {
        "headline_controller": head, "headline_sigma": max(sigmas),
        **{k: results[head][top][k] for k in ("success_rate", "expected_V_final",
                                              "expected_V_bound", "c", "d", "control_effort")},
        "ball_and_beam": results,
        "mass_spring": ms,
        "matching_refusal": refusal_text,
        "sampled_data": sampled,
        "tuned_gain": infos.get("cmaes", {}).get("tuned_gain"),
        "lqr_gain": infos.get("lqr", {}).get("lqr_gain"),
    }
    config = {
        "system": name, "params": dict(systems.get(name).params), "sigmas": sigmas,
        "noise": "sigma (torque) = sigma_r (ball momentum) = σ", "paths": paths, "t1": t1,
        "dt": dt, "controllers": controllers, "initial_states": x0_text,
        "target_set": target_set(name, systems.get(name), jnp.zeros(4)).description,
        "cmaes": {"generations": generations, "population": 16, "std_init": 0.5, "fitness":
                  "mean over σ of E[∫ 400r² + 100θ² + 0.1|p|² + 0.01u² dt + off-beam "
                  "penalty] (r, θ weighted by 1/tol² of the target set), "
                  "64 common paths per σ, t ∈ [0, 8]"},
        "nn": {"steps": nn_steps, "c": infos.get("nn", {}).get("c_train"),
               "kappa_max": infos.get("nn", {}).get("kappa_max")},
        "lyapunov_fit": "(c, d) on 4096 states visited by an independent pilot run",
        "mass_spring": {"c": 0.1, "k_injected": 0.4, "sigma": 0.3,
                        "paths": cfg.ms_paths},
    }
    summary = (f"Ball-and-beam (Hauser–Sastry–Kokotović parameters) with torque and ball "
               f"noise σ ∈ {sigmas}, {paths} paths from {x0_text}, t1 = {t1:g}, dt = {dt:g}. "
               f"Success rates per σ — {fmt_rates}. Mass-spring damping injection: stationary "
               f"E[H] {ms['EH_mc']:.4f} (MC) vs {ms['EH_exact']:.4f} (exact), d/c = "
               f"{ms['level']:.4f}.")
    return Result(config, metrics, claims, [f"figures/{f.name}" for f in figs], summary)


def _for_system(kind, ctrl, system):
    """The controller for the plant ``system``: μ and the networks read the plant's noise."""
    from ..control import StochasticCompensation, Sum

    if kind == "lqr_mu" and isinstance(ctrl, Sum):
        base, mu = ctrl.parts
        return Sum((base, StochasticCompensation(system, mu.H_d, mu.rho)))
    if kind == "nn":
        return eqx.tree_at(lambda m: m.system, ctrl, system)
    return ctrl
