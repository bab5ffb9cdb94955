"""The passivity tests as numbers (Definition of passivity in arXiv 2509.06674:
strong, weak, mean-square and discrete passivity, and the monotone ``E V_t``
check of its closing remarks).

Each test returns a [`PassivityReport`][sphnn.energy.PassivityReport] whose ``verdict``
is still empty, and the facts the words need; ``sphnn.energy._verdicts``
writes the verdict. Nothing here formats a sentence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtri

from ..calculus import energy_injection, generator
from ..limits import DENSE_EIGEN_LIMIT
from ..operators import as_dense, matvec
from ._ledger import Ledger, path_inputs, port_supply
from ._report import PassivityReport

__all__ = [
    "MONOTONE_CONDITION", "RESIDUAL_FINDING", "Context", "band", "discrete", "mean_test",
    "msp", "msp_monotone", "residual_finding", "streamed_weak", "strong", "structural", "weak",
    "wilson",
]

# The ledger's residual must stay below this fraction of the energy scale
# max_t E|H(X_t)| for the run to be read as following its structure.
RESIDUAL_FINDING = 0.25
# ledger_finding validates the structure on at most this many visited states.
FINDING_STATES = 64

STRONG_CONDITION = "H(X_t) − H(X_0) ≤ ∫uᵀy δZ^C on every path"
WEAK_CONDITION = "E H(X_t) − E H(X_0) ≤ E ∫uᵀy δZ^C for all t"
DISCRETE_CONDITION = "E[ΔH^k] ≤ h E[(y^k)ᵀu^k] for every step k"
MONOTONE_CONDITION = ("t ↦ E[H(X_t) − ∫uᵀy ds] is non-increasing (block increments, "
                      "Bonferroni bands)")


@dataclass
class Context:
    """What every test reads: the system, its paths, their ledger, the band's
    ``z``, the absolute tolerance and the residual forgiven as discretisation
    error."""

    system: object
    traj: object
    ledger: Ledger
    z: float
    atol: float
    confidence: float
    max_states: int
    allowed_residual: object = None  # the residual forgiven as discretisation error


def residual_finding(system, traj, ledger: Ledger, atol: float = 0.0,
                     threshold: float = RESIDUAL_FINDING) -> dict | None:
    """``None`` when the ledger's numerical residual is small; else its numbers:
    ``ratio = max_t |E residual_t| / max_t E|H(X_t)|`` above ``threshold``, the
    residual and the scale, the time it peaks, and the structural defect found
    on the visited states by [`PHS.validate`][sphnn.PHS.validate] (``None`` if none)."""
    res = np.abs(np.asarray(ledger.residual, float).mean(axis=0))
    H = np.abs(np.asarray(ledger.stored, float) + np.asarray(ledger.H0, float)[:, None])
    scale = max(float(H.mean(axis=0).max()), atol, 1e-300)
    k = int(np.argmax(res))
    ratio = float(res[k]) / scale
    if not (ratio > threshold and res[k] > 10 * atol):
        return None
    defect = None
    validate = getattr(system, "validate", None)
    if validate is not None:
        x = np.asarray(traj.x, float)
        states = x.reshape(-1, x.shape[-1])
        states = states[:: max(1, states.shape[0] // FINDING_STATES)][:FINDING_STATES]
        try:
            validate(states)
        except ValueError as err:
            defect = str(err)
    t = float(np.asarray(ledger.t)[k])
    return {"ratio": ratio, "residual": float(res[k]), "scale": scale, "t": t,
            "structure_defect": defect}


def band(values, z, deterministic=False):
    """Path mean, its standard error and the band, over axis 0 (a deterministic
    system has no Monte Carlo error, even with one path)."""
    v = np.asarray(values, dtype=float)
    P = v.shape[0]
    mean = v.mean(axis=0)
    if deterministic:
        se = np.zeros_like(mean)
    else:
        se = v.std(axis=0, ddof=1) / np.sqrt(P) if P > 1 else np.full_like(mean, np.inf)
    return mean, se, mean - z * se, mean + z * se


def mean_test(t, excess, residual, z, atol, deterministic=False):
    """Band test of ``E[excess_t] ≤ 0`` up to the allowance ``|E residual_t| + atol``,
    over the times ``t > t_0``. Returns a dict of results."""
    mean, se, lo, hi = band(excess, z, deterministic)
    allow = np.abs(np.asarray(residual, float).mean(axis=0)) + atol
    sl = slice(1, None)
    lo_m, hi_m, mean_m = (lo - allow)[sl], (hi - allow)[sl], mean[sl]
    violated = lo_m > 0
    holds = bool(np.all(hi_m <= 0)) and not violated.any()
    t_np = np.asarray(t, float)[sl]
    k_worst = int(np.argmax(mean_m))
    out = dict(
        holds=False if violated.any() else (True if holds else None),
        margin=float(mean_m.max()), ci=(float(lo[sl].max()), float(hi[sl].max())),
        t_worst=float(t_np[k_worst]), se_worst=float(se[sl][k_worst]),
        allowance=float(allow.max()),
        n_violated=int(violated.sum()), n_times=int(violated.size),
        first_violation=float(t_np[np.argmax(violated)]) if violated.any() else None,
        violated=violated,
        k_straddle=int(np.argmax(hi_m)),
        series=dict(t=np.asarray(t, float), mean=mean, lo=lo, hi=hi, allowance=allow),
    )
    return out


def wilson(k, n, z):
    """Wilson score interval of a binomial proportion ``k/n``."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def _balance(ledger, index=-1):
    """Mean cumulative ledger terms at one time (the verdicts quote them)."""
    return dict(t=float(ledger.t[index]), **ledger.summary(index))


# ---------------------------------------------------------------- strong
def strong(ctx: Context) -> tuple[PassivityReport, dict]:
    L = ctx.ledger
    supply = np.asarray(port_supply(ctx.system, ctx.traj, L), float)
    stored = np.asarray(L.stored, float)
    allow = np.abs(np.asarray(ctx.allowed_residual, float)) + ctx.atol
    excess = (stored - supply)[:, 1:]
    beyond = excess - allow[:, 1:] + ctx.atol  # excess beyond the numerical error
    bad = beyond > ctx.atol
    P = excess.shape[0]
    t = np.asarray(L.t, float)[1:]
    per_path = bad.any(axis=1)
    n_bad = int(per_path.sum())
    frac = n_bad / P
    lo, hi = wilson(n_bad, P, ctx.z)
    p_w, k_w = np.unravel_index(int(np.argmax(beyond)), beyond.shape)
    margin = float(beyond[p_w, k_w])
    first = None
    first_path = None
    if n_bad:
        first_k = np.where(per_path, np.argmax(bad, axis=1), np.iinfo(np.int64).max)
        first_path = int(np.argmin(first_k))
        first = float(t[first_k[first_path]])
    details = dict(
        n_paths=P, n_violating=n_bad, fraction_violating=frac, fraction_ci=[lo, hi],
        worst_excess=margin, worst_time=float(t[k_w]), worst_path=int(p_w),
        first_violation_time=first, first_violation_path=first_path,
        allowance_max=float(allow.max()), tol=ctx.atol, ledger_method=L.method,
    )
    conditions = {STRONG_CONDITION: n_bad == 0}
    report = PassivityReport("strong", n_bad == 0, "", margin, None, ctx.confidence,
                             conditions, details,
                             series=dict(t=np.asarray(L.t, float), excess=stored - supply))
    return report, dict(balance=_balance(L), structure_noise=bool(ctx.system.structure_noise))


# ------------------------------------------------------------------ weak
def weak(ctx: Context) -> tuple[PassivityReport, dict]:
    L = ctx.ledger
    supply = np.asarray(port_supply(ctx.system, ctx.traj, L), float)
    excess = np.asarray(L.stored, float) - supply
    r = mean_test(L.t, excess, ctx.allowed_residual, ctx.z, ctx.atol, not ctx.system.noise_dim)
    P = excess.shape[0]
    details = _mean_details(r, P, ctx, L)
    holds = r["holds"]
    conditions = {WEAK_CONDITION: holds}
    tv = np.asarray(r["series"]["t"], float)[1:][r["violated"]]
    facts = dict(n_paths=P, ci=r["ci"], t_worst=r["t_worst"], allowance=r["allowance"],
                 atol=ctx.atol, n_violated=r["n_violated"], n_times=r["n_times"],
                 violated_from=float(tv[0]) if tv.size else None,
                 violated_to=float(tv[-1]) if tv.size else None, balance=_balance(L))
    report = PassivityReport("weak", holds, "", r["margin"], r["ci"], ctx.confidence,
                             conditions, details, series=r["series"])
    return report, facts


def _mean_details(r, P, ctx, L):
    return dict(n_paths=P, t_worst=r["t_worst"], se_worst=r["se_worst"],
                allowance_max=r["allowance"], tol=ctx.atol,
                n_times_violated=r["n_violated"], n_times=r["n_times"],
                first_violation_time=r["first_violation"], z=ctx.z, ledger_method=L.method,
                final_means=L.summary(-1))


# ------------------------------------------------------------------- msp
MSP_CONDITIONS = (
    "R ⪰ 0 on the visited states",
    "coisotropic noise ∇HᵀΣ = 0",
    "no Itô energy injection: ∇Hᵀc + ½tr(BCBᵀ∇²H) ≤ 0",
    "V_t = H(X_t) − ∫uᵀy ds has drift LH − yᵀu ≤ 0 (supermartingale)",
    "E V_t ≤ E V_0 (empirical)",
)


def msp(ctx: Context) -> tuple[PassivityReport, dict]:
    system, L = ctx.system, ctx.ledger
    x = jnp.asarray(ctx.traj.x, L.stored.dtype)
    P, T, n = x.shape
    t = jnp.asarray(L.t)
    u = path_inputs(system, ctx.traj, t, x)
    tt = jnp.broadcast_to(t[None, :], (P, T)).reshape(-1)
    xs, us = x.reshape(P * T, n), u.reshape(P * T, -1)
    stride = max(1, math.ceil(xs.shape[0] / ctx.max_states))
    tt, xs, us = tt[::stride], xs[::stride], us[::stride]
    st = jax.tree_util.tree_map(np.asarray, structural(system, tt, xs, us))
    H_scale = 1.0 + float(jnp.mean(jnp.abs(L.H0)))
    rate_tol = ctx.atol if ctx.atol > 1e-9 * H_scale else 1e-9 * H_scale
    r_min = float(st["r_min_eig"].min())
    r_ok = r_min >= -1e-10 * max(1.0, float(st["r_scale"].max()))
    coiso_abs = float(st["coiso_abs"].max()) if st["coiso_abs"].size else 0.0
    coiso_rel = float(st["coiso_rel"].max()) if st["coiso_rel"].size else 0.0
    coiso_ok = coiso_rel <= 1e-8
    groups = {g: float(v.max()) for g, v in st["coiso_groups"].items()}
    trace_max, trace_mean = float(st["trace"].max()), float(st["trace"].mean())
    corr_max = float(st["correction"].max())
    inj_max, inj_mean = float(st["injection"].max()), float(st["injection"].mean())
    drift = st["drift_V"]
    drift_max, drift_mean = float(drift.max()), float(drift.mean())
    drift_ok = drift_max <= rate_tol
    # empirical: V_t = H(X_t) − ∫uᵀy ds, E V_t ≤ E V_0 (Itô ds supply)
    V = np.asarray(L.stored, float) - np.asarray(L.supplied, float)
    r = mean_test(L.t, V, ctx.allowed_residual, ctx.z, ctx.atol, not system.noise_dim)
    emp_ok = r["holds"]
    conditions = dict(zip(MSP_CONDITIONS, (r_ok, coiso_ok, inj_max <= rate_tol, drift_ok,
                                           emp_ok), strict=True))
    holds = bool(r_ok and coiso_ok and drift_ok and emp_ok is not False)
    details = dict(
        n_states=int(xs.shape[0]), r_min_eigenvalue=r_min,
        coisotropy_residual_max=coiso_abs, coisotropy_cosine_max=coiso_rel,
        coisotropy_by_port=groups, ito_trace_term_max=trace_max, ito_trace_term_mean=trace_mean,
        ito_correction_term_max=corr_max, energy_injection_max=inj_max,
        energy_injection_mean=inj_mean, drift_of_V_max=drift_max, drift_of_V_mean=drift_mean,
        rate_tol=rate_tol, empirical_EV_excess=r["margin"], empirical_EV_ci=list(r["ci"]),
        empirical_first_violation=r["first_violation"], convention=system.convention,
        ledger_method=L.method,
    )
    facts = dict(r_ok=r_ok, coiso_ok=coiso_ok, drift_ok=drift_ok, emp_ok=emp_ok,
                 correction_min=float(st["correction"].min()))
    report = PassivityReport("msp", holds, "", drift_max, None, ctx.confidence, conditions,
                             details, series=r["series"])
    return report, facts


@eqx.filter_jit
def structural(system, t, x, u):
    """Per-state structural quantities for the MSP check."""
    L_H = generator(system)
    M = system.noise_dim
    n = system.state_dim

    def one(tk, xk, uk):
        e = system.grad_H(xk)
        Rx = system.R_at(xk)
        if Rx is None:
            r_min = jnp.zeros((), xk.dtype)
            r_scale = jnp.zeros((), xk.dtype)
        elif n <= DENSE_EIGEN_LIMIT:
            Rd = as_dense(Rx)
            r_min = jnp.min(jnp.linalg.eigvalsh(0.5 * (Rd + Rd.T)))
            r_scale = jnp.max(jnp.abs(Rd))
        else:  # Rayleigh quotient along ∇H (what passivity uses), a necessary check
            r_min = jnp.vdot(e, matvec(Rx, e)) / jnp.maximum(jnp.vdot(e, e), 1e-300)
            r_scale = jnp.abs(r_min)
        b = system.drift(tk, xk, uk)
        LH = L_H(tk, xk, uk)
        trace = LH - jnp.vdot(e, b)
        inj = (energy_injection(system, tk, xk, uk) if (M or system.extra_drift is not None)
               else jnp.zeros((), xk.dtype))
        sup = jnp.vdot(system.output(tk, xk), uk) if system.input_dim else jnp.zeros((), xk.dtype)
        out = dict(r_min_eig=r_min, r_scale=r_scale, trace=trace, injection=inj,
                   correction=inj - trace, drift_V=LH - sup)
        if M:
            zero = jnp.zeros((M,), xk.dtype)
            _, vjp = jax.vjp(lambda w: system.noise_increment(tk, xk, w, uk), zero)
            row = vjp(e)[0]  # ∇HᵀB, (M,)
            basis = jnp.eye(M, dtype=xk.dtype)
            norms = jax.lax.map(
                lambda w: jnp.linalg.norm(system.noise_increment(tk, xk, w, uk)), basis,
                batch_size=min(M, 256))
            out["coiso_abs_row"] = jnp.abs(row)
            out["coiso_rel_row"] = jnp.abs(row) / jnp.maximum(jnp.linalg.norm(e) * norms, 1e-300)
        return out

    res = jax.vmap(one)(t, x, u)
    out = {k: v for k, v in res.items() if not k.endswith("_row")}
    if M:
        rows, rel = res["coiso_abs_row"], res["coiso_rel_row"]
        out["coiso_abs"] = jnp.max(rows, axis=1)
        out["coiso_rel"] = jnp.max(rel, axis=1)
        groups, i = {}, 0
        if system.structure_noise:
            groups["structure"] = rows[:, 0]
            i = 1
        if system.control_noise and system.input_dim:
            groups["control"] = jnp.max(rows[:, i : i + system.input_dim], axis=1)
            i += system.input_dim
        if system.base_noise_dim:
            groups["noise"] = jnp.max(rows[:, i:], axis=1)
        out["coiso_groups"] = groups
    else:
        out["coiso_abs"] = jnp.zeros((0,), x.dtype)
        out["coiso_rel"] = jnp.zeros((0,), x.dtype)
        out["coiso_groups"] = {}
    return out


# -------------------------------------------------------------- discrete
def discrete(ctx: Context) -> tuple[PassivityReport, dict]:
    L = ctx.ledger
    supply = np.asarray(port_supply(ctx.system, ctx.traj, L), float)
    d = np.diff(np.asarray(L.stored, float) - supply, axis=1)  # ΔH^k − h (y^k)ᵀu^k
    res = np.diff(np.asarray(ctx.allowed_residual, float), axis=1)
    P = d.shape[0]
    mean, se, lo, hi = band(d, ctx.z, not ctx.system.noise_dim)
    allow = np.abs(res.mean(axis=0)) + ctx.atol
    violated = (lo - allow) > 0
    holds = False if violated.any() else (True if np.all(hi - allow <= 0) else None)
    t = np.asarray(L.t, float)
    k = int(np.argmax(mean))
    h = float(np.median(np.diff(t)))
    margin = float(mean[k])
    ci = (float(lo.max()), float(hi.max()))
    details = dict(n_paths=P, n_steps=int(d.shape[1]), h=h, worst_step=k,
                   worst_time=float(t[k]), n_steps_violated=int(violated.sum()),
                   first_violation_step=int(np.argmax(violated)) if violated.any() else None,
                   first_violation_time=float(t[np.argmax(violated)]) if violated.any() else None,
                   allowance_max=float(allow.max()), tol=ctx.atol, ledger_method=L.method,
                   scheme=(ctx.traj.meta or {}).get("scheme"))
    conditions = {DISCRETE_CONDITION: holds}
    facts = dict(balance=_balance(L))
    if violated.any():
        kw = int(np.flatnonzero(violated)[np.argmax(mean[violated])])  # worst flagged step
        facts.update(worst_flagged_step=kw, worst_flagged_time=float(t[kw]),
                     worst_flagged_excess=float(mean[kw]))
    report = PassivityReport("discrete", holds, "", margin, ci, ctx.confidence, conditions,
                             details, series=dict(t=t[:-1], mean=mean, lo=lo, hi=hi,
                                                  allowance=allow))
    return report, facts


# ----------------------------------------------------------- msp-monotone
def msp_monotone(system, L: Ledger, confidence: float, atol: float,
                 blocks: int) -> tuple[PassivityReport, dict]:
    """Block increments ``D_b = V_{s_{b+1}} − V_{s_b}`` of ``V_t = H(X_t) − ∫uᵀy ds``
    against Bonferroni bands ([`sphnn.monotone`][sphnn.monotone])."""
    V = np.asarray(L.stored, float) - np.asarray(L.supplied, float)
    res = np.asarray(L.residual, float).mean(axis=0)
    t = np.asarray(L.t, float)
    P, T = V.shape
    B = int(min(blocks, T - 1))
    edges = np.unique(np.round(np.linspace(0, T - 1, B + 1)).astype(int))
    D = V[:, edges[1:]] - V[:, edges[:-1]]  # (P, B)
    allow = np.abs(res[edges[1:]] - res[edges[:-1]]) + atol
    deterministic = not getattr(system, "noise_dim", 1)
    z = float(ndtri(1.0 - (1.0 - confidence) / (2.0 * D.shape[1])))
    mean = D.mean(axis=0)
    se = np.zeros_like(mean) if deterministic else (
        D.std(axis=0, ddof=1) / np.sqrt(P) if P > 1 else np.full_like(mean, np.inf))
    lo, hi = mean - z * se, mean + z * se
    rising = lo > allow
    holds = False if rising.any() else (True if np.all(hi <= allow) else None)
    k = int(np.argmax(mean - allow))
    EV = V.mean(axis=0)
    rise = float(np.max(EV - np.minimum.accumulate(EV)))  # largest E V_t − min_{s≤t} E V_s
    details = dict(n_paths=P, blocks=int(D.shape[1]), z_bonferroni=z, tol=atol,
                   block_starts=t[edges[:-1]].tolist(), block_increments=mean.tolist(),
                   block_lo=lo.tolist(), block_hi=hi.tolist(), allowance=allow.tolist(),
                   n_rising_blocks=int(rising.sum()), largest_rise_of_EV=rise,
                   ledger_method=L.method)
    first = int(np.argmax(rising))
    facts = dict(worst=(float(t[edges[k]]), float(t[edges[k + 1]]), float(mean[k]),
                        float(hi[k]), float(allow[k])),
                 first=(float(t[edges[first]]), float(t[edges[first + 1]]), float(mean[first]),
                        float(lo[first]), float(hi[first]), float(allow[first])),
                 span=(float(t[0]), float(t[-1])))
    report = PassivityReport("msp-monotone", holds, "", float(mean[k]),
                             (float(lo[k]), float(hi[k])), confidence,
                             {MONOTONE_CONDITION: holds}, details,
                             series=dict(t=t, mean=EV, block_edges=t[edges]))
    return report, facts


# --------------------------------------------------------- streamed weak
def streamed_weak(system, streamed, terms: dict, confidence: float,
                  tol: float | None) -> tuple[PassivityReport, dict]:
    """The weak test on streamed moments
    ([`sphnn.streamed_passivity`][sphnn.streamed_passivity])."""
    from scipy.special import ndtri as scipy_ndtri  # SciPy only here: its import is slow

    obs = streamed.observed
    z = float(scipy_ndtri(1.0 - (1.0 - confidence) / 2.0))
    t = np.asarray(streamed.t, float)
    mean = np.asarray(terms["excess"]["mean"], float)
    se = (np.zeros_like(mean) if not system.noise_dim
          else np.asarray(terms["excess"]["se"], float))
    H0 = abs(float(np.asarray(obs["H"]["mean"])[0])) if "H" in obs else 0.0
    atol = float(tol) if tol is not None else 1e-9 * (1.0 + H0)
    allow = np.abs(np.asarray(terms["residual"]["mean"], float)) + atol
    lo, hi = mean - z * se, mean + z * se
    sl = slice(1, None)
    violated = (lo - allow)[sl] > 0
    holds = False if violated.any() else (True if np.all((hi - allow)[sl] <= 0) else None)
    k = int(np.argmax(mean[sl]))
    margin, ci = float(mean[sl][k]), (float(lo[sl].max()), float(hi[sl].max()))
    P = int(streamed.n_paths)
    details = dict(n_paths=P, t_worst=float(t[sl][k]), se_worst=float(se[sl][k]),
                   allowance_max=float(allow.max()), tol=atol,
                   n_times_violated=int(violated.sum()), n_times=int(violated.size), z=z,
                   ledger_method="streamed")
    report = PassivityReport("weak", holds, "", margin, ci, confidence,
                             {WEAK_CONDITION: holds}, details,
                             series=dict(t=t, mean=mean, lo=lo, hi=hi, allowance=allow))
    return report, dict(t_worst=float(t[sl][k]))
