"""Experiment ``compositional``: learn one part with a port, compose networks of it.

One noisy damped oscillator with a force port (``x = (q, p)``,
``H = kq²/2 + p²/2m``, damping ``c`` on ``p``, additive noise ``σ`` on ``p``,
``G = [0; 1]``: force in, velocity out) is excited by random-phase multisines
and learned as a [`sphnn.nn.PortedPHNN`][sphnn.nn.PortedPHNN]. The learned part is composed
with known linear springs into rings and chains
([`sphnn.nn.spring_network`][sphnn.nn.spring_network]) of N = 8, 100 and 10⁴ parts that were never
seen, and compared with the true networks: the true networks are linear with additive noise, so
their law is the exact Gaussian (OU) law of [`sphnn.moments`][sphnn.moments]; the learned composites
are simulated by Monte Carlo. The part model is ``MechanicalEnergy`` (learned mass and
stiffness, started at 0.5 away from the true 1) with, by default, no MLP correction
(``correction="none"``): with one, its sampling error (a force offset of about σ/√T of
the data) is larger than the Monte Carlo error the ring's mean is judged by
(docs/compositional.md).

Also: one weight-tied part fitted on a whole ring's trajectories
([`sphnn.nn.NetworkModel`][sphnn.nn.NetworkModel], N = 8), monolithic baselines (a
``StochasticPHNN`` with learned skew ``J`` and an ``MLPField`` of the whole
N = 100 state, trained on the N = 100 ring's own data for a declared number
of optimiser steps each, with the part's batch size: steps chosen so that
they train at least as long as the part's fit, their times recorded, no
compared number depending on them), and the passivity of a composite of
coisotropic learned parts (``check_passivity(kind="msp")``).

Anchor: Neary & Topcu, "Compositional learning of dynamical system models
using port-Hamiltonian neural networks" (L4DC 2023): deterministic pHNN parts
learned from sub-system data and composed into small networks. Here: the
parts are stochastic (learned ``Σ_θ``), the composite's *law* is compared
with the truth, the composition is matrix-free up to 10⁴ parts, and
passivity of the composite holds by construction.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from statistics import NormalDist

import jax
import jax.numpy as jnp
import numpy as np

from .. import nn, plots
from ..energy import check_passivity
from ..moments import gaussian_moments, quadratic_expectation
from ..simulate import simulate
from ..structure import PHS, canonical_J
from .base import Claim, Context, Result
from .settings import Settings


@dataclass(frozen=True)
class CompositionalSettings(Settings):
    """The settings of the compositional experiment: the defaults are the quick profile.

    ``steps_phnn`` and ``steps_mlp`` are the monolithic baselines' optimiser
    steps: a step budget (reproducible from this configuration), chosen so
    that on the development machine (2 CPU cores) each baseline trains at
    least as long as the part's fit (the measured times are in the metrics,
    ``timings_s``). ``start_mass``/``start_stiffness`` start the part model's
    ``M_θ``/``K_θ`` away from the truth (1, 1); ``correction`` is the
    ``MechanicalEnergy`` correction of the part model."""

    n_traj: int = 128
    t1: float = 20.0
    dt_data: float = 0.02
    steps: int = 1500
    width: int = 16
    batch: int = 512
    start_mass: float = 0.5
    start_stiffness: float = 0.5
    correction: str = "none"
    paths: int = 4000
    T: float = 5.0
    dt: float = 0.01
    mid_N: int = 100
    big_N: int = 10_000
    net_N: int = 8
    net_traj: int = 16
    net_steps: int = 600
    steps_phnn: int = 50
    steps_mlp: int = 3000
    confidence: float = 0.99

    @classmethod
    def full(cls):
        """The paper-sized profile."""
        return cls(n_traj=256, t1=40.0, steps=4000, width=32, batch=1024, paths=20000, T=10.0,
                   dt=0.005, net_traj=64, net_steps=2000, steps_phnn=200, steps_mlp=12000)


SETTINGS = CompositionalSettings


def oscillator(k: float = 1.0, m: float = 1.0, c: float = 0.3, sigma: float = 0.3, *,
               coisotropic: bool = False) -> PHS:
    """The true part: ``dq = p/m dt``, ``dp = (−kq − c p/m + u) dt + Σ dW``,
    ``y = p/m``. ``Σ = [0; σ]`` (additive, Itô), or with ``coisotropic=True``
    ``Σ(x) = σ J∇H(x)`` read in the Stratonovich sense (tangent to the
    energy levels: mean-square passive)."""
    H = lambda x: 0.5 * k * x[0] ** 2 + 0.5 * x[1] ** 2 / m
    J = canonical_J(1)
    if coisotropic:
        noise = lambda x: sigma * (J @ jnp.array([k * x[0], x[1] / m]))[:, None]
        conv = "stratonovich"
    else:
        noise, conv = (jnp.array([[0.0], [sigma]]) if sigma else None), "ito"
    return PHS(H, J, R=jnp.diag(jnp.array([0.0, c])), G=jnp.array([[0.0], [1.0]]),
               noise=noise, convention=conv, name="oscillator",
               params=dict(k=k, m=m, c=c, sigma=sigma, coisotropic=coisotropic))


def network_initial(N: int, topology: str = "ring", stretch: float = 0.2):
    """``q_i = ½cos(2πi/N)``, ``p_i = 0``, every spring stretched by ``stretch``."""
    i = np.arange(N)
    parts = np.stack([0.5 * np.cos(2 * np.pi * i / N), np.zeros(N)], 1).ravel()
    springs = np.full(N if topology == "ring" else N - 1, stretch)
    return jnp.asarray(np.concatenate([parts, springs]))


def _part_model(width, key, *, coisotropic=False, start=(0.5, 0.5), correction="none"):
    opts = dict(R_mask=[[0, 0], [0, 1]])
    if coisotropic:
        # ε of the projection ĝĝᵀ = ∇H∇Hᵀ/(‖∇H‖² + ε): 1e-12 leaves cosines ~1e-7 near
        # H's minimum, above check_passivity's 1e-8
        opts.update(coisotropic=True, diffusion="full", noise_dim=1, init_noise=0.3, eps=1e-24)
        return nn.PortedPHNN(2, width=width, hamiltonian=nn.Separable("quadratic"), key=key,
                             **opts)
    # quadratic energy with learned mass and stiffness (a plain tanh-MLP potential imitates ½kq²
    # with force errors of a few % that bias the composite's mean), an MLP correction only with
    # correction="mlp"; M_θ, K_θ start away from the truth (M = K = 1)
    return nn.PortedPHNN(2, width=width, energy="mechanical", key=key,
                         energy_options=dict(mass=start[0], stiffness=start[1],
                                             correction=correction),
                         noise_mask=[[0, 0], [0, 1]], **opts)


def _fit(model, data, steps, batch, seed, lam=1.0):
    """``steps`` Adam steps (cosine decay); use ``.last_model``, the end of the schedule: the
    best-validation iterate (10 % of the trajectories held out) is chosen by noise (from step
    450 on the validation losses agree to 5e-6 of 0.091) and stops the damping short (quick
    data: c = 0.318 there, 0.304 at the end; the truth 0.3)."""
    train, val = data.split((0.9, 0.1), seed=seed)
    return nn.fit(model, train, nn.transition_loss(lam), val_data=val, steps=steps,
                  batch_size=batch, lr=3e-3, eval_every=max(1, steps // 10), seed=seed,
                  progress=False)


def _moments_mc(x):
    """Monte Carlo mean ``(T, n)``, covariance at the last time, s.e. of the means."""
    P = x.shape[0]
    return x.mean(0), np.cov(x[:, -1].T), x.std(0, ddof=1) / np.sqrt(P)


def _law(system, true_system, x0, T, dt, paths, key, save_every):
    """Learned composite (MC) against the true network's exact law."""
    traj = simulate(system, x0, T, dt, key=key, n_paths=paths, scheme="heun",
                    save_every=save_every, keep_increments=False)
    ref = simulate(true_system, x0, T, dt, key=key, n_paths=paths, scheme="heun",
                   save_every=save_every, keep_increments=False)
    t = np.asarray(traj.t)
    ms, Ps = gaussian_moments(true_system, x0, traj.t)
    ms, Ps = np.asarray(ms), np.asarray(Ps)
    out = {}
    for name, tr in (("learned", traj), ("true_mc", ref)):
        x = np.asarray(tr.x)
        mean, cov, se = _moments_mc(x)
        z = np.abs(mean[1:] - ms[1:]) / se[1:]
        out[name] = dict(cov_rel=float(np.linalg.norm(cov - Ps[-1]) / np.linalg.norm(Ps[-1])),
                         z_mean_max=float(z.max()), z_mean_T_max=float(z[-1].max()),
                         mean_err_max=float(np.abs(mean[1:] - ms[1:]).max()), n_z=int(z.size),
                         cov=cov, mean=mean, x=x)
    H_true = np.asarray(jax.vmap(jax.vmap(true_system.hamiltonian))(ref.x)).mean(0)
    # H_θ is defined up to a constant: gauge it to H_θ(0) = 0 as the true H
    H_learned = (np.asarray(jax.vmap(jax.vmap(system.hamiltonian))(traj.x)).mean(0)
                 - float(system.hamiltonian(jnp.zeros(system.state_dim))))
    Q = np.asarray(jax.hessian(true_system.hamiltonian)(jnp.zeros(true_system.state_dim)))
    H_exact = np.asarray(quadratic_expectation(jnp.asarray(Q), jnp.asarray(ms), jnp.asarray(Ps)))
    return t, ms, Ps, out, dict(H_exact=H_exact, H_true_mc=H_true, H_learned=H_learned)


def _drift_error(model_drift, true_sys, states):
    f_true = jax.vmap(lambda x: true_sys.drift(0.0, x))(states)
    f_hat = jax.vmap(lambda x: model_drift(0.0, x))(states)
    return float(jnp.sqrt(jnp.mean(jnp.sum((f_hat - f_true) ** 2, -1))
                          / jnp.mean(jnp.sum(f_true**2, -1))))


def _diffusion_error(model_diff, true_sys, states):
    def cov(fn, x):
        S = fn(0.0, x)
        S = S.as_matrix() if hasattr(S, "as_matrix") else S
        return S @ S.T

    ref = jax.vmap(lambda x: cov(true_sys.diffusion, x))(states[:8])
    est = jax.vmap(lambda x: cov(model_diff, x))(states[:8])
    return float(jnp.linalg.norm(est - ref) / jnp.linalg.norm(ref))


def run(ctx: Context) -> Result:
    cpu0 = time.process_time()  # user + sys of every thread: the "minutes on 2 cores" figure
    k, m, c, sigma, kappa = 1.0, 1.0, 0.3, 0.3, 0.5
    s = CompositionalSettings.of(ctx)
    n_traj, t1, dt_data, steps, width, batch = (s.n_traj, s.t1, s.dt_data, s.steps, s.width,
                                                s.batch)
    paths, T, dt, mid_N, big_N = s.paths, s.T, s.dt, s.mid_N, s.big_N
    net_N, net_traj, net_steps = s.net_N, s.net_traj, s.net_steps
    base_steps = {"monolithic pHNN": s.steps_phnn, "monolithic MLP": s.steps_mlp}
    excitation = nn.Multisine(rms=1.0, f_min=0.02, f_max=0.5, n_freq=16)
    save_every = max(1, round(0.1 / dt))
    sub = max(1, round(dt_data / 0.01))  # simulation step 0.01 for the data
    timings = {}

    # 1. one part, excited, learned
    true_part = oscillator(k, m, c, sigma)
    start = time.perf_counter()
    data = nn.generate(true_part, n_traj, t1, dt_data, key=ctx.key(0), excitation=excitation,
                       substeps=sub, scheme="heun", x0=nn.uniform(-1.0, 1.0))
    timings["part_data_s"] = time.perf_counter() - start
    start = time.perf_counter()
    part_opts = dict(start=(s.start_mass, s.start_stiffness), correction=s.correction)
    fitted = _fit(_part_model(width, ctx.key(1), **part_opts), data, steps, batch, ctx.seed)
    timings["part_fit_s"] = time.perf_counter() - start
    part = fitted.last_model
    learned = part.as_system()
    c_hat = float(learned.R[1, 1])
    sigma_hat = float(learned.noise[1, 1])
    grid = jnp.stack(jnp.meshgrid(jnp.linspace(-1.5, 1.5, 7), jnp.linspace(-1.5, 1.5, 7)),
                     -1).reshape(-1, 2)
    part_err = _drift_error(lambda t, x: part.drift(t, x, jnp.zeros(1)), true_part, grid)
    energy_net = part.core.H_net
    k_hat = float(energy_net.stiffness()[0, 0])
    m_hat = float(1.0 / energy_net.inverse_mass()[0, 0])
    qs = jnp.linspace(-1.5, 1.5, 13)
    force = jax.vmap(jax.grad(lambda q: energy_net.potential(q[None])))(qs)
    force_err = float(jnp.max(jnp.abs(force - k * qs)))  # max |V′_θ(q) − kq| on [−1.5, 1.5]

    # 2. rings and chains of 8 learned parts vs the exact law of the true network
    laws, figs = {}, []
    for topo in ("ring", "chain"):
        sys_hat = nn.spring_network(learned, 8, topology=topo, stiffness=kappa)
        sys_true = nn.spring_network(true_part, 8, topology=topo, stiffness=kappa)
        x0 = network_initial(8, topo)
        laws[topo] = _law(sys_hat, sys_true, x0, T, dt, paths, ctx.key(2), save_every)
    t, ms, Ps, ring, energy = laws["ring"]
    n_z = ring["learned"]["n_z"]  # states × saved times after t = 0
    z_bound = NormalDist().inv_cdf(1 - (1 - s.confidence) / (2 * n_z))

    # 3. N = 10⁴ learned ring: matrix-free, Σ Q_n conserved
    start = time.perf_counter()
    big = nn.spring_network(learned, big_N, stiffness=kappa)
    big_traj = simulate(big, network_initial(big_N), 1.0, dt, key=ctx.key(3), n_paths=8,
                        scheme="heun", save_every=round(1.0 / dt), keep_increments=False)
    timings["big_N_s"] = time.perf_counter() - start
    Qs = np.asarray(big_traj.x[:, :, 2 * big_N:]).sum(-1)
    big_cons = float(np.max(np.abs(Qs - Qs[:, :1])))
    eps = float(np.finfo(np.asarray(big_traj.x).dtype).eps)
    big_tol = 100 * eps * big_N * np.sqrt(1.0 / dt) * max(1.0, float(np.abs(Qs[0, 0])) / big_N)
    big_ops = sorted({type(getattr(big, f)).__name__ for f in ("J", "R", "noise")})
    ring_Q = ring["learned"]["x"][:, :, 16:].sum(-1)
    ring_cons = float(np.max(np.abs(ring_Q - ring_Q[:, :1])))

    # 4. one weight-tied part learned from a whole ring's trajectories
    ring8 = nn.spring_network(true_part, net_N, stiffness=kappa)
    n8 = ring8.state_dim
    lo = np.concatenate([np.tile([-1.0, -1.0], net_N), np.full(net_N, -0.5)])
    net_data = nn.generate(ring8, net_traj, t1, dt_data, key=ctx.key(4), substeps=sub,
                           scheme="heun",
                           x0=nn.uniform(jnp.asarray(lo), -jnp.asarray(lo)))
    start = time.perf_counter()
    tied = _fit(nn.NetworkModel(_part_model(width, ctx.key(5), **part_opts), net_N,
                                stiffness=kappa),
                net_data, net_steps, max(64, batch // 8), ctx.seed)
    timings["tied_fit_s"] = time.perf_counter() - start
    tied_part = tied.last_model.part.as_system()

    # 5. monolithic baselines on the N = 100 ring's own data: as many trajectories, of the same
    #    duration and sampling, as the tied fit (each 100× the part-time of a single-part one),
    #    trained for a declared number of steps each (CompositionalSettings), batch as the part's
    ringN = nn.spring_network(true_part, mid_N, stiffness=kappa)
    nN = ringN.state_dim
    loN = np.concatenate([np.tile([-1.0, -1.0], mid_N), np.full(mid_N, -0.5)])
    uN = nn.uniform(jnp.asarray(loN), -jnp.asarray(loN))
    dataN = nn.generate(ringN, net_traj, t1, dt_data, key=ctx.key(6), substeps=sub,
                        scheme="heun", x0=uN)
    test = nn.generate(ringN, 4, t1, dt_data, key=ctx.key(7), substeps=sub, scheme="heun",
                       x0=uN)
    states = jnp.asarray(test.x[:, ::10].reshape(-1, nN))
    baselines = {
        "monolithic pHNN": nn.StochasticPHNN(nN, width=width, J="learned", key=ctx.key(8)),
        "monolithic MLP": nn.MLPField(nN, width=width, key=ctx.key(9)),
    }
    base_fit, base_time = {}, {}
    for name, model in baselines.items():
        start = time.perf_counter()
        # drift only (λ = 0): the covariance term of a 300 × 300 Σ costs B·n³ per step;
        # a declared step budget, not a time budget: the run is reproducible from its config
        res = _fit(model, dataN, base_steps[name], batch, ctx.seed, lam=0.0)
        base_fit[name] = res.last_model
        base_time[name] = res.train_time
        timings[f"{name} fit"] = time.perf_counter() - start
    composed = nn.spring_network(learned, mid_N, stiffness=kappa)
    composed_tied = nn.spring_network(tied_part, mid_N, stiffness=kappa)
    errs = {
        "composed (single-part data)": _drift_error(composed.drift, ringN, states),
        f"weight-tied (ring-{net_N} data)": _drift_error(composed_tied.drift, ringN, states),
        **{name: _drift_error(mdl.drift, ringN, states) for name, mdl in base_fit.items()},
    }
    diff_errs = {
        "composed (single-part data)": _diffusion_error(composed.diffusion, ringN, states),
        f"weight-tied (ring-{net_N} data)": _diffusion_error(composed_tied.diffusion, ringN,
                                                            states),
    }
    best_name = min((nm for nm in errs if nm.startswith("monolithic")), key=errs.get)
    best_base = errs[best_name]
    ratio = errs["composed (single-part data)"] / best_base

    # 6. passivity of a composite of coisotropic learned parts
    co_part = oscillator(k, m, c, sigma, coisotropic=True)
    co_data = nn.generate(co_part, max(16, n_traj // 4), t1, dt_data, key=ctx.key(10),
                          excitation=excitation, substeps=sub, scheme="heun")
    co_model = _fit(_part_model(width, ctx.key(11), coisotropic=True), co_data,
                    max(150, steps // 10), batch, ctx.seed).last_model
    co_ring = nn.spring_network(co_model.as_system(), 8, stiffness=kappa, damping=0.1)
    co_traj = simulate(co_ring, network_initial(8), 2.0, dt, key=ctx.key(12), n_paths=256,
                       scheme="heun", save_every=10)
    msp = check_passivity(co_ring, co_traj, kind="msp")
    add_ring = nn.spring_network(learned, 8, stiffness=kappa, damping=0.1)
    add_traj = simulate(add_ring, network_initial(8), 2.0, dt, key=ctx.key(12), n_paths=256,
                        scheme="heun", save_every=10)
    msp_add = check_passivity(add_ring, add_traj, kind="msp")

    # figures
    tt = t
    std = lambda P: np.sqrt(np.diagonal(P, axis1=-2, axis2=-1))
    lm = ring["learned"]["mean"]
    figs.append(plots.curves_vs_time(
        tt, {"exact q₁ (true ring)": ms[:, 0], "learned ring q₁ (MC mean)": lm[:, 0],
             "exact p₁": ms[:, 1], "learned ring p₁ (MC mean)": lm[:, 1]},
        ctx.figures / "ring8_mean.png", ylabel="mean state",
        bands={"exact q₁ (true ring)": (ms[:, 0] - 2 * std(Ps)[:, 0],
                                        ms[:, 0] + 2 * std(Ps)[:, 0])},
        styles={"learned ring q₁ (MC mean)": {"ls": "--"}, "learned ring p₁ (MC mean)":
                {"ls": "--"}},
        title="ring of 8: exact mean of the true ring (±2 sd band) vs learned composite"))
    figs.append(plots.covariance_comparison(
        ring["learned"]["cov"], Ps[-1], ctx.figures / "ring8_covariance_at_T.png",
        title=f"ring of 8 at t = {T:g}: learned composite (MC) vs exact law of the true ring"))
    figs.append(plots.energy_vs_time(
        tt, {"exact E[H] (true ring)": energy["H_exact"],
             "E[H_θ] learned ring (MC)": energy["H_learned"]},
        ctx.figures / "ring8_energy.png", title="ring of 8: expected energy over time"))
    names = list(errs)
    figs.append(plots.bars(names, [errs[n] for n in names], ctx.figures / "ring100_drift_error.png",
                           ylabel="relative RMS drift error",
                           title=f"ring of {mid_N}: drift error on held-out states"))
    figs.append(plots.training_curves(fitted.history, ctx.figures / "part_training.png",
                                      title="learning the part from excited data"))

    rc = laws["chain"][3]
    claims = [
        Claim("ring of 8 learned parts: covariance at T", "within 10 % relative (Frobenius)",
              f"{ring['learned']['cov_rel']:.3f} (MC floor of the true ring with the same "
              f"paths: {ring['true_mc']['cov_rel']:.3f})", ring["learned"]["cov_rel"] < 0.10,
              f"{paths} Heun paths, dt = {dt:g}"),
        Claim("ring of 8 learned parts: mean", "within Monte Carlo error",
              f"max |z| over {n_z} (state, time) pairs {ring['learned']['z_mean_max']:.2f} "
              f"(the true ring's own MC, same criterion: {ring['true_mc']['z_mean_max']:.2f}, "
              f"{'within' if ring['true_mc']['z_mean_max'] < z_bound else 'outside'})",
              ring["learned"]["z_mean_max"] < z_bound,
              f"max |z| < {z_bound:.2f}: the Bonferroni-corrected two-sided "
              f"{100 * s.confidence:g} % bound for {n_z} comparisons; z = (MC mean − exact OU "
              f"mean) / MC s.e."),
        Claim("chain of 8 learned parts: covariance at T", "within 10 % relative (Frobenius)",
              f"{rc['learned']['cov_rel']:.3f} (MC floor {rc['true_mc']['cov_rel']:.3f})",
              rc["learned"]["cov_rel"] < 0.10),
        Claim(f"ring of {big_N} learned parts simulates matrix-free", "no n × n array",
              f"J, R, Σ are {', '.join(big_ops)}; 8 paths over t ∈ [0, 1] (time: "
              f"metrics timings_s.big_N_s)",
              all(o != "ArrayImpl" for o in big_ops)),
        Claim(f"ring of {big_N}: conserves Σ Q_n as the true ring does", "conserved on every path",
              f"max drift {big_cons:.2e} (N = {big_N}), {ring_cons:.2e} (N = 8)",
              big_cons < big_tol, f"rounding tolerance {big_tol:.1e}"),
        Claim(f"composed error at N = {mid_N} ≤ ½ the monolithic baselines'",
              "at most half",
              f"ratio {ratio:.3f} (composed {errs['composed (single-part data)']:.3f}"
              f", best monolithic: {best_name} {best_base:.3f})", ratio <= 0.5,
              f"relative RMS drift error on held-out ring states; monolithic data: {net_traj} "
              f"ring-{mid_N} trajectories over [0, {t1:g}] ({net_traj * mid_N / n_traj:.0f}× the "
              f"part-time of the {n_traj} single-part ones); a step budget: pHNN "
              f"{base_steps['monolithic pHNN']}, MLP {base_steps['monolithic MLP']} steps of "
              f"batch {batch} (part: {steps}), chosen so that each trains at least as long as "
              f"the part's fit (the times of this run: metrics timings_s)"),
        Claim("composite of coisotropic learned parts is mean-square passive",
              "passive by construction", f"check_passivity(kind='msp'): {msp.holds} "
              f"(additive-noise composite: {msp_add.holds}, it injects ½σ²)", msp.holds is True),
    ]
    metrics = {
        "part": {"c_true": c, "c_learned": c_hat, "sigma_true": sigma, "sigma_learned": sigma_hat,
                 "drift_rel_error": part_err, "n_params": part.n_params(),
                 "k_learned": k_hat, "m_learned": m_hat, "start": [s.start_mass, s.start_stiffness],
                 "correction": s.correction, "force_error": force_err},
        "ring8": {k2: v for k2, v in ring["learned"].items() if k2 in ("cov_rel", "z_mean_max",
                                                                        "z_mean_T_max")},
        "ring8_true_mc": {k2: v for k2, v in ring["true_mc"].items()
                          if k2 in ("cov_rel", "z_mean_max", "z_mean_T_max")},
        "ring8_z_bound": {"bound": z_bound, "comparisons": n_z, "confidence": s.confidence,
                          "max_abs_mean_error": ring["learned"]["mean_err_max"],
                          "true_mc_max_abs_mean_error": ring["true_mc"]["mean_err_max"]},
        "chain8": {k2: v for k2, v in rc["learned"].items() if k2 in ("cov_rel", "z_mean_max")},
        "ring8_energy_T": {"exact": float(energy["H_exact"][-1]),
                           "learned": float(energy["H_learned"][-1])},
        "big_N": big_N, "big_N_conservation": big_cons, "big_N_operators": big_ops,
        f"ring{mid_N}_drift_rel_error": errs, f"ring{mid_N}_diffusion_rel_error": diff_errs,
        "composed_over_best_monolithic": ratio,
        "monolithic_generalisation": f"a monolithic model of the N = {mid_N} state has "
                                     f"{nN} inputs: it cannot be applied to any other N",
        "tied_part": {"c_learned": float(tied_part.R[1, 1]),
                      "sigma_learned": float(tied_part.noise[1, 1])},
        "passivity_msp": {"coisotropic_composite": msp.holds, "additive_composite": msp_add.holds,
                          "margin": msp.margin, "verdict": msp.verdict,
                          "failed": [k2 for k2, v in msp.conditions.items() if v is False],
                          "additive_failed": [k2 for k2, v in msp_add.conditions.items()
                                              if v is False]},
        # timing fields (timings_s, cpu_time_s): measured, no claim depends on them
        "timings_s": {**{k2: round(v, 2) for k2, v in timings.items()},
                      **{f"fit {k2}": round(v, 2) for k2, v in base_time.items()},
                      "baseline_fit_over_part_fit": {
                          k2: round(timings[f"{k2} fit"] / timings["part_fit_s"], 2)
                          for k2 in base_time}},
        "monolithic_steps": base_steps,
        "cpu_time_s": round(time.process_time() - cpu0, 1),
        "n_params": {"part": part.n_params(),
                     **{k2: mdl.n_params() for k2, mdl in base_fit.items()}},
    }
    config = {"k": k, "m": m, "c": c, "sigma": sigma, "spring": kappa, "n_traj": n_traj,
              "t1": t1, "dt_data": dt_data, "excitation": excitation.describe(), "steps": steps,
              "width": width, "batch": batch, "paths": paths, "T": T, "dt": dt, "mid_N": mid_N,
              "big_N": big_N, "net_N": net_N, "net_traj": net_traj, "net_steps": net_steps,
              "base_steps": base_steps, "loss": "transition(λ=1)", "scheme": "heun",
              "start_mass": s.start_mass, "start_stiffness": s.start_stiffness,
              "correction": s.correction,
              "state8": n8}
    summary = (f"One noisy damped oscillator with a force port (k={k}, c={c}, σ={sigma}) learned "
               f"as a PortedPHNN from {n_traj} multisine-excited trajectories, composed with "
               f"springs (κ={kappa}) into rings/chains of 8, {mid_N} and {big_N} parts and "
               f"compared with the true networks' exact Gaussian law; weight-tied learning from "
               f"ring data; monolithic baselines at N={mid_N}. Anchor: Neary & Topcu (L4DC 2023), "
               f"deterministic compositional pHNNs on small networks.")
    return Result(config, metrics, claims, [f"figures/{f.name}" for f in figs], summary)
