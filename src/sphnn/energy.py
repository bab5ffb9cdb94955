"""The energy ledger of simulated paths and the verification of passivity.

**Energy ledger** (Itô form, paper eqs. ``eq:ito_generator``, ``eq:gen_H_with_y``):
over each saved interval ``[t_k, t_{k+1}]`` of length ``Δt``::

    ΔH = dissipated + supplied + injected + martingale + residual
       = −∇HᵀR∇H Δt + yᵀu Δt + (∇Hᵀ(c + a) + ½ tr(BCBᵀ∇²H)) Δt + ∇HᵀB ΔW + residual

with ``c`` the Itô correction of the Stratonovich columns, ``a`` a drift outside
the port-Hamiltonian form and ``B = [ε_S V_S, ε_C G diag(u), Σ]`` every Brownian
column. For a trajectory from an explicit scheme the terms are left-point
(Itô) sums at the *saved* resolution (save every step for a fine ledger), and
the residual is the discretisation error, which shrinks with ``h``. A trajectory
from an implicit scheme carries its exact discrete balance (``traj.balance``,
Definition ``def:dsphs``): ``dissipated`` and ``supplied`` are taken from it,
the martingale term is the left-point Itô sum ``∇H(x_k)ᵀB(x_k)ΔW`` (exactly
mean-zero), ``injected`` is the rest of the scheme's noise and drift-correction
energy, and the residual is the scheme's own defect (round-off for
quadratic ``H``, any ``H`` with the discrete gradient scheme).

**Passivity** (Definition ``def:passivity``, eqs. ``sp``, ``wp``, ``eq:passive``):
:func:`check_passivity` tests, from Monte Carlo paths,

- ``strong``: ``H(X_t) − H(X_0) ≤ ∫₀ᵗ uᵀy δZ^C`` for all t on every path;
- ``weak``: ``E H(X_t) − E H(X_0) ≤ E ∫₀ᵗ uᵀy δZ^C`` for all t;
- ``msp``: mean-square passivity: ``R ⪰ 0``, coisotropy ``∇HᵀΣ = 0``, and
  ``V_t = H(X_t) − ∫₀ᵗ uᵀy ds`` a supermartingale, i.e. ``LH − yᵀu ≤ 0`` on the
  visited states (the Itô term ``½tr(ΣΣᵀ∇²H)`` included: docs/conventions.md corrects
  the paper's MSP sufficiency theorem, which drops it), with the empirical
  check ``E V_t ≤ E V_0``;
- ``discrete``: ``E[ΔH^k] ≤ h E[(y^k)ᵀu^k]`` for every step k (eq. ``eq:passive``).

The supply ``∫uᵀy δZ^C`` is the ledger's ``supplied`` term (``∫uᵀy ds``) plus,
when control drivers ``Z^C = t + ε_C W^C`` are present, the Stratonovich integral
``ε_C ∫ (u ⊙ y)ᵀ ∘ dW^C``: from the scheme's exact balance for implicit
schemes, else by the trapezoidal rule over the saved intervals (which converges
to the Stratonovich integral).

Numerical allowance: a simulated path carries discretisation error in ``H``,
measured by the ledger's residual. ``strong`` counts a path as violating only
where its excess exceeds ``|residual| + tol``; ``weak``, ``msp`` and ``discrete``
compare confidence bands with ``|E residual| + tol``. ``tol`` defaults to
``1e-9 (1 + E|H(X_0)|)``. With a structure-preserving scheme the residual is
round-off, so the verdict is about the system, not the integrator.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtri
from jaxtyping import Array, Float

from .calculus import energy_injection, generator
from .structure import as_dense, matvec

_BALANCE_KEYS = ("dissipated", "supplied", "injected", "noise")


# ============================================================== the ledger
class Ledger(eqx.Module):
    """Cumulative energy terms per path and time, each ``(paths, times)`` and
    zero at ``t_0``: ``stored = dissipated + supplied + injected + martingale +
    residual`` holds identically (see the module docstring for each term).

    ``H0`` is ``H(X_0)`` per path; ``method`` says how the terms were obtained
    (``"scheme"``: the implicit scheme's exact discrete balance;
    ``"left-point"``: Itô sums at the saved resolution); ``notes`` lists
    caveats (e.g. a missing martingale term)."""

    t: Float[Array, " T"]
    H0: Float[Array, " P"]
    stored: Float[Array, "P T"]
    dissipated: Float[Array, "P T"]
    supplied: Float[Array, "P T"]
    injected: Float[Array, "P T"]
    martingale: Float[Array, "P T"]
    residual: Float[Array, "P T"]
    method: str = eqx.field(static=True, default="left-point")
    notes: tuple = eqx.field(static=True, default=())

    TERMS = ("stored", "dissipated", "supplied", "injected", "martingale", "residual")

    def as_dict(self) -> dict[str, Array]:
        return {k: getattr(self, k) for k in self.TERMS}

    def increments(self) -> dict[str, Array]:
        """Per-interval (not cumulative) terms, each ``(paths, times − 1)``."""
        return {k: jnp.diff(getattr(self, k), axis=1) for k in self.TERMS}

    def summary(self, index: int = -1) -> dict[str, float]:
        """Path means of the cumulative terms at one saved time (default: the last)."""
        return {k: float(jnp.mean(getattr(self, k)[:, index])) for k in self.TERMS}


def energy_ledger(sys, traj) -> Ledger:
    """The energy ledger of ``traj`` (paths of ``sys``) (docs/conventions.md, "Energy ledger").

    ``stored = H(X_t) − H(X_0)`` is split into ``dissipated = −∫∇HᵀR∇H dt``,
    ``supplied = ∫yᵀu dt``, ``injected = ∫(∇Hᵀ(c + a) + ½tr(BCBᵀ∇²H)) dt``,
    ``martingale = ∫∇HᵀB dW`` and the ``residual``; each ``(paths, times)``,
    cumulative. Works for every scheme: implicit schemes' exact discrete
    balances are used where the trajectory carries them. The martingale term
    needs ``traj.dW`` (``simulate(..., keep_increments=True)``, the default);
    without it the term is zero and its energy stays in the residual."""
    # Analyse in the working precision whatever precision the file was saved in.
    x = jnp.asarray(traj.x, dtype=jnp.result_type(float))
    P, T, n = x.shape
    if n != sys.state_dim:
        raise ValueError(f"trajectory has {n} state components, the system {sys.state_dim}")
    if T < 2:
        raise ValueError("the energy ledger needs at least two saved times")
    if P < 1:
        raise ValueError("the energy ledger needs at least one path, got 0 (n_paths ≥ 1)")
    t = jnp.asarray(traj.t, dtype=x.dtype)
    u = _inputs(sys, traj, t, x)
    dW = None if traj.dW is None else jnp.asarray(traj.dW, dtype=x.dtype)
    notes = []
    if sys.noise_dim and dW is None:
        notes.append("traj.dW is missing: the martingale term is zero and its energy is "
                     "counted in the residual")
    if dW is not None and dW.shape != (P, T - 1, sys.noise_dim):
        raise ValueError(f"traj.dW has shape {dW.shape}, expected {(P, T - 1, sys.noise_dim)}")
    balance = traj.balance or {}
    exact = all(k in balance for k in _BALANCE_KEYS)

    H = _hamiltonians(sys, x)
    stored = H - H[:, :1]
    zeros = jnp.zeros((P, T - 1), x.dtype)
    if exact:
        bal = {k: jnp.asarray(v, x.dtype) for k, v in balance.items()}
        dis, sup = bal["dissipated"], bal["supplied"]
        mart = zeros if dW is None else _martingale(sys, t, x, u, dW)
        noise_energy = bal["injected"] + bal["noise"] + bal.get("supplied_noise", zeros)
        inj = noise_energy - mart
        method = "scheme"
    else:
        dis, sup, inj, mart = _left_point(sys, t, x, u, dW)
        method = "left-point"
    d_stored = jnp.diff(stored, axis=1)
    res = d_stored - (dis + sup + inj + mart)

    def cum(v):
        return jnp.concatenate([jnp.zeros((P, 1), v.dtype), jnp.cumsum(v, axis=1)], axis=1)

    return Ledger(t=t, H0=H[:, 0], stored=stored, dissipated=cum(dis), supplied=cum(sup),
                  injected=cum(inj), martingale=cum(mart), residual=cum(res), method=method,
                  notes=tuple(notes))


def _inputs(sys, traj, t, x):
    if not sys.input_dim:
        return jnp.zeros(x.shape[:2] + (0,), x.dtype)
    if traj.u is not None:
        return jnp.asarray(traj.u, x.dtype)
    return _per_state(lambda ti, xi: sys.default_input(ti, xi), t, x)


def _per_state(f, t, x, *rest):
    """``f(t_k, x_{p,k}, *rest_{p,k})`` over paths (vmap) and times (lax.map)."""
    over_paths = jax.vmap(f, in_axes=(None, 0) + (0,) * len(rest))
    xs = (t, jnp.swapaxes(x, 0, 1)) + tuple(jnp.swapaxes(r, 0, 1) for r in rest)
    out = jax.lax.map(lambda a: over_paths(*a), xs)
    return jax.tree_util.tree_map(lambda v: jnp.swapaxes(v, 0, 1), out)


@eqx.filter_jit
def _hamiltonians(sys, x):
    return jax.vmap(jax.vmap(sys.hamiltonian))(x)


@eqx.filter_jit
def _martingale(sys, t, x, u, dW):
    def one(tk, xk, uk, dwk):
        return jnp.vdot(sys.grad_H(xk), sys.noise_increment(tk, xk, dwk, uk))

    return _per_state(one, t[:-1], x[:, :-1], u[:, :-1], dW)


@eqx.filter_jit
def _left_point(sys, t, x, u, dW):
    dt = jnp.diff(t)

    def one(tk, xk, uk, dwk):
        e = sys.grad_H(xk)
        Rx = sys.R_at(xk)
        dis = -jnp.vdot(e, matvec(Rx, e)) if Rx is not None else jnp.zeros((), xk.dtype)
        sup = jnp.vdot(sys.output(tk, xk), uk) if sys.input_dim else jnp.zeros((), xk.dtype)
        inj = (energy_injection(sys, tk, xk, uk) if (sys.noise_dim or sys.extra_drift is not None)
               else jnp.zeros((), xk.dtype))
        mart = (jnp.vdot(e, sys.noise_increment(tk, xk, dwk, uk)) if dwk is not None
                else jnp.zeros((), xk.dtype))
        return dis, sup, inj, mart

    if dW is None:
        dis, sup, inj, mart = _per_state(lambda a, b, c: one(a, b, c, None), t[:-1], x[:, :-1],
                                         u[:, :-1])
    else:
        dis, sup, inj, mart = _per_state(one, t[:-1], x[:, :-1], u[:, :-1], dW)
    return dis * dt, sup * dt, inj * dt, mart


# ===================================================== the port supply
def port_supply(sys, traj, ledger: Ledger | None = None) -> Float[Array, "P T"]:
    """Cumulative supplied energy ``∫₀ᵗ uᵀy δZ^C`` per path and time (module
    docstring): the ledger's ``∫uᵀy ds`` plus the control drivers' Stratonovich
    part when ``ε_C > 0``."""
    ledger = energy_ledger(sys, traj) if ledger is None else ledger
    S = ledger.supplied
    if not (sys.control_noise and sys.input_dim):
        return S
    P, T = S.shape
    balance = traj.balance or {}
    if "supplied_noise" in balance:
        inc = jnp.asarray(balance["supplied_noise"], S.dtype)
    else:
        if traj.dW is None:
            raise ValueError("the control drivers' supply ε_C∫(u⊙y)ᵀ∘dW^C needs traj.dW "
                             "(simulate with keep_increments=True)")
        x = jnp.asarray(traj.x, S.dtype)
        t = jnp.asarray(traj.t, S.dtype)
        u = _inputs(sys, traj, t, x)
        y = _per_state(lambda ti, xi: sys.output(ti, xi), t, x)
        g = sys.control_noise * u * y  # (P, T, m)
        i0 = 1 if sys.structure_noise else 0
        dWc = jnp.asarray(traj.dW, S.dtype)[:, :, i0 : i0 + sys.input_dim]
        inc = jnp.sum(0.5 * (g[:, :-1] + g[:, 1:]) * dWc, axis=-1)
    return S + jnp.concatenate([jnp.zeros((P, 1), S.dtype), jnp.cumsum(inc, axis=1)], axis=1)


# ================================================== passivity reports
@dataclass(frozen=True)
class PassivityReport:
    """The outcome of :func:`check_passivity`.

    ``holds``: ``True``, ``False``, or ``None`` when the evidence is inconclusive
    (a confidence band straddles the allowance). ``verdict``: the finding in
    words. ``margin``: the tested quantity at its worst — ``weak``: the largest
    expected excess ``max_t E[ΔH − supply]``; ``strong``: the largest excess over
    paths and times beyond the numerical allowance; ``msp``: the largest drift
    ``LH − yᵀu`` of ``V_t`` over the visited states; ``discrete``: the largest
    ``E[ΔH^k − h (y^k)ᵀu^k]`` over steps (``≤ 0`` means passive). ``ci``: the
    band of ``margin`` at the given ``confidence`` where it is a Monte Carlo
    mean (``None`` for ``strong``). ``conditions``: each condition tested
    and whether it holds. ``details``: the numbers behind the verdict.
    ``series``: time series for plots (not part of :meth:`to_json`)."""

    kind: str
    holds: bool | None
    verdict: str
    margin: float
    ci: tuple[float, float] | None
    confidence: float
    conditions: dict = field(default_factory=dict)
    details: dict = field(default_factory=dict)
    series: dict | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "holds": self.holds, "verdict": self.verdict,
                "margin": self.margin, "ci": None if self.ci is None else list(self.ci),
                "confidence": self.confidence, "conditions": self.conditions,
                "details": self.details}

    def to_json(self, indent: int | None = 2) -> str:
        """The report as JSON (what ``sphnn passivity FILE.npz`` prints)."""
        return json.dumps(_jsonable(self.to_dict()), indent=indent, ensure_ascii=False)

    def __str__(self) -> str:
        return self.verdict


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating) or (hasattr(obj, "shape") and np.ndim(obj) == 0):
        v = float(obj)
        return v if math.isfinite(v) else str(v)
    return obj


KINDS = ("strong", "weak", "msp", "discrete", "msp-monotone")


def check_passivity(sys, traj, kind: str = "weak", confidence: float = 0.99, *,
                    tol: float | None = None, ledger: Ledger | None = None,
                    max_states: int = 4096) -> PassivityReport:
    """Test the passivity of ``sys`` from its paths ``traj`` (module docstring;
    Definition ``def:passivity``, eqs. ``sp``, ``wp``, ``eq:passive``).

    Parameters
    ----------
    kind: ``"strong"``, ``"weak"``, ``"msp"``, ``"discrete"`` or
        ``"msp-monotone"`` (``t ↦ E V_t`` non-increasing: :mod:`sphnn.monotone`).
    confidence: level of the two-sided Monte Carlo bands ``mean ± z s/√P``
        (``z = Φ⁻¹(1 − (1 − confidence)/2)``).
    tol: absolute energy tolerance added to the numerical allowance (default
        ``1e-9 (1 + E|H(X_0)|)``).
    ledger: a precomputed :func:`energy_ledger` of ``traj``.
    max_states: ``msp`` evaluates the structural conditions on at most this
        many visited states (evenly strided).

    ``traj`` may also be streamed statistics (``simulate(..., observe=
    "passivity")``, no paths kept): then only ``kind="weak"`` is possible
    (:mod:`sphnn.streamed_passivity`).
    """
    if kind not in KINDS:
        raise ValueError(f"unknown passivity kind {kind!r}; expected one of {list(KINDS)}")
    if getattr(traj, "observed", None) is not None and not hasattr(traj, "x"):
        if kind != "weak":
            raise ValueError(f"kind={kind!r} needs the paths; streamed statistics (observe=) "
                             "support kind='weak' only")
        from .streamed_passivity import check_weak_passivity

        return check_weak_passivity(sys, traj, confidence, tol=tol)
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if kind == "msp-monotone":  # t ↦ E V_t non-increasing on long roll-outs
        from .monotone import check_msp_monotone

        return check_msp_monotone(sys, traj, confidence, tol=tol, ledger=ledger)
    ledger = energy_ledger(sys, traj) if ledger is None else ledger
    z = float(ndtri(1.0 - (1.0 - confidence) / 2.0))
    atol = float(tol) if tol is not None else 1e-9 * (1.0 + float(jnp.mean(jnp.abs(ledger.H0))))
    finding = ledger_finding(sys, traj, ledger, atol)
    # A residual of the size of the stored energy is no rounding term: nothing is
    # forgiven then, and the verdict says that the structure or the scheme is wrong.
    allowed = ledger.residual if finding is None else jnp.zeros_like(ledger.residual)
    ctx = _Context(sys=sys, traj=traj, ledger=ledger, z=z, atol=atol, confidence=confidence,
                   max_states=max_states, allowed_residual=allowed)
    report = {"strong": _strong, "weak": _weak, "msp": _msp, "discrete": _discrete}[kind](ctx)
    if finding is None:
        return report
    return replace(report, verdict=finding["message"] + " " + report.verdict,
                   conditions={**report.conditions, LEDGER_CONDITION: False},
                   details={**report.details, "ledger_finding": {
                       k: v for k, v in finding.items() if k != "message"}})


# The ledger's residual must stay below this fraction of the energy scale
# max_t E|H(X_t)| for the run to be read as following its structure.
RESIDUAL_FINDING = 0.25
LEDGER_CONDITION = "the energy ledger closes (|E residual| ≤ 25 % of max_t E|H(X_t)|)"


def ledger_finding(sys, traj, ledger: Ledger, atol: float = 0.0,
                   threshold: float = RESIDUAL_FINDING) -> dict | None:
    """``None`` when the ledger's numerical residual is small; else a finding:
    ``ratio`` = ``max_t |E residual_t| / max_t E|H(X_t)|`` above ``threshold``
    (Euler–Maruyama on a damped oscillator at ``dt = 0.01``: about 0.05),
    the time it peaks, the structural defect found on the visited states (J
    not skew, R not PSD, via :meth:`PHS.validate`) if any, and a message saying
    that the structure or the scheme is wrong."""
    res = np.abs(np.asarray(ledger.residual, float).mean(axis=0))
    H = np.abs(np.asarray(ledger.stored, float) + np.asarray(ledger.H0, float)[:, None])
    scale = max(float(H.mean(axis=0).max()), atol, 1e-300)
    k = int(np.argmax(res))
    ratio = float(res[k]) / scale
    if not (ratio > threshold and res[k] > 10 * atol):
        return None
    defect = None
    validate = getattr(sys, "validate", None)
    if validate is not None:
        x = np.asarray(traj.x, float)
        states = x.reshape(-1, x.shape[-1])
        states = states[:: max(1, states.shape[0] // 64)][:64]
        try:
            validate(states)
        except ValueError as err:
            defect = str(err)
    t = float(np.asarray(ledger.t)[k])
    cause = (f"the structure is wrong on the visited states: {defect}" if defect else
             "the structure (J skew, R ⪰ 0 on the visited states: check with "
             "sys.validate(traj.x.reshape(-1, n))) or the scheme is wrong (a step too coarse: "
             "use a smaller dt or a structure-preserving scheme such as midpoint or "
             "discrete_gradient)")
    message = (f"The energy ledger does not close: its numerical residual |E residual| reaches "
               f"{_g(res[k])} at t = {_g(t)}, {100 * ratio:.3g} % of the energy scale "
               f"max_t E|H(X_t)| = {_g(scale)}, so it is a finding, not a rounding term: "
               f"{cause}. No residual is forgiven in the verdict below.")
    return {"ratio": ratio, "residual": float(res[k]), "scale": scale, "t": t,
            "structure_defect": defect, "message": message}


@dataclass
class _Context:
    sys: object
    traj: object
    ledger: Ledger
    z: float
    atol: float
    confidence: float
    max_states: int
    allowed_residual: object = None  # the residual forgiven as discretisation error


def _pct(confidence):
    return f"{100 * confidence:g} %"


def _g(v, digits=3):
    return f"{float(v):.{digits}g}"


def _band(values, z, deterministic=False):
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


def _mean_test(t, excess, residual, z, atol, deterministic=False):
    """Band test of ``E[excess_t] ≤ 0`` up to the allowance ``|E residual_t| + atol``,
    over the times ``t > t_0``. Returns a dict of results."""
    mean, se, lo, hi = _band(excess, z, deterministic)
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


def _causes(ledger, index=-1):
    """Mean cumulative ledger terms at one time, for the verdict text."""
    s = ledger.summary(index)
    return (f"mean energy balance at t = {_g(ledger.t[index])}: stored {_g(s['stored'])} = "
            f"dissipated {_g(s['dissipated'])} + supplied {_g(s['supplied'])} + injected by "
            f"the noise {_g(s['injected'])} + martingale {_g(s['martingale'])} + numerical "
            f"residual {_g(s['residual'])}")


# ---------------------------------------------------------------- strong
def _strong(ctx: _Context) -> PassivityReport:
    L = ctx.ledger
    supply = np.asarray(port_supply(ctx.sys, ctx.traj, L), float)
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
    lo, hi = _wilson(n_bad, P, ctx.z)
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
    conditions = {"H(X_t) − H(X_0) ≤ ∫uᵀy δZ^C on every path": n_bad == 0}
    if n_bad == 0:
        verdict = (
            f"Strongly passive on all {P} simulated paths: the stored energy H(X_t) − H(X_0) "
            f"never exceeded the energy supplied through the control port (largest excess "
            f"beyond the path's numerical energy error {_g(margin)}; that error ≤ "
            f"{_g(allow.max())}). With {P} paths the "
            f"fraction of violating paths is below {_g(hi)} ({_pct(ctx.confidence)} "
            f"confidence).")
    else:
        verdict = (
            f"Not strongly passive: {n_bad} of {P} paths ({100 * frac:.1f} %, "
            f"{_pct(ctx.confidence)} interval [{100 * lo:.1f} %, {100 * hi:.1f} %]) store more "
            f"energy than was supplied through the control port. Worst excess {_g(margin)} "
            f"at t = {_g(t[k_w])} (path {p_w}); first violation at t = {_g(first)} "
            f"(path {first_path}). {_causes(L)}.")
        if ctx.sys.structure_noise:
            verdict += (" The structure driver Z = t + ε_S W reverses the sign of the "
                        "dissipation −∫∇HᵀR∇H δZ along single paths (paper eq. adcond), so "
                        "pathwise passivity fails even though R ⪰ 0.")
    return PassivityReport("strong", n_bad == 0, verdict, margin, None, ctx.confidence,
                           conditions, details,
                           series=dict(t=np.asarray(L.t, float), excess=stored - supply))


def _wilson(k, n, z):
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


# ------------------------------------------------------------------ weak
def _weak(ctx: _Context) -> PassivityReport:
    L = ctx.ledger
    supply = np.asarray(port_supply(ctx.sys, ctx.traj, L), float)
    excess = np.asarray(L.stored, float) - supply
    r = _mean_test(L.t, excess, ctx.allowed_residual, ctx.z, ctx.atol, not ctx.sys.noise_dim)
    P = excess.shape[0]
    details = _mean_details(r, P, ctx, L)
    holds = r["holds"]
    conditions = {"E H(X_t) − E H(X_0) ≤ E ∫uᵀy δZ^C for all t": holds}
    band = f"{_pct(ctx.confidence)} band [{_g(r['ci'][0])}, {_g(r['ci'][1])}]"
    if holds is True:
        verdict = (
            f"Weakly passive ({_pct(ctx.confidence)} confidence, {P} paths): on average the "
            f"system never stored more energy than it was supplied; the largest expected "
            f"excess E[ΔH − supply] is {_g(r['margin'])} ({band}) at t = {_g(r['t_worst'])}.")
    elif holds is False:
        tv = np.asarray(r["series"]["t"], float)[1:][r["violated"]]
        when = ("at every saved time" if r["n_violated"] == r["n_times"] else
                f"at {r['n_violated']} of {r['n_times']} saved times, between "
                f"t = {_g(tv[0])} and t = {_g(tv[-1])}")
        verdict = (
            f"Not weakly passive: the expected stored energy E[H(X_t) − H(X_0)] exceeds the "
            f"expected supply with {_pct(ctx.confidence)} confidence {when}. The expected "
            f"excess E[ΔH − supply] reaches {_g(r['margin'])} ({band}) at "
            f"t = {_g(r['t_worst'])}. {_causes(L)}.")
    else:
        verdict = (
            f"Inconclusive: the {_pct(ctx.confidence)} band of the expected excess "
            f"E[ΔH − supply] straddles zero (largest mean {_g(r['margin'])}, {band}; numerical "
            f"allowance {_g(r['allowance'])}). Simulate more paths than {P}"
            + (" or use a structure-preserving scheme (midpoint, discrete_gradient) to shrink "
               "the numerical allowance" if r["allowance"] > 10 * ctx.atol else "")
            + " to decide.")
    return PassivityReport("weak", holds, verdict, r["margin"], r["ci"], ctx.confidence,
                           conditions, details, series=r["series"])


def _mean_details(r, P, ctx, L):
    return dict(n_paths=P, t_worst=r["t_worst"], se_worst=r["se_worst"],
                allowance_max=r["allowance"], tol=ctx.atol,
                n_times_violated=r["n_violated"], n_times=r["n_times"],
                first_violation_time=r["first_violation"], z=ctx.z, ledger_method=L.method,
                final_means=L.summary(-1))


# ------------------------------------------------------------------- msp
def _msp(ctx: _Context) -> PassivityReport:
    sys, L = ctx.sys, ctx.ledger
    x = jnp.asarray(ctx.traj.x, L.stored.dtype)
    P, T, n = x.shape
    t = jnp.asarray(L.t)
    u = _inputs(sys, ctx.traj, t, x)
    tt = jnp.broadcast_to(t[None, :], (P, T)).reshape(-1)
    xs, us = x.reshape(P * T, n), u.reshape(P * T, -1)
    stride = max(1, math.ceil(xs.shape[0] / ctx.max_states))
    tt, xs, us = tt[::stride], xs[::stride], us[::stride]
    st = jax.tree_util.tree_map(np.asarray, _structural(sys, tt, xs, us))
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
    r = _mean_test(L.t, V, ctx.allowed_residual, ctx.z, ctx.atol, not sys.noise_dim)
    emp_ok = r["holds"]
    conditions = {
        "R ⪰ 0 on the visited states": r_ok,
        "coisotropic noise ∇HᵀΣ = 0": coiso_ok,
        "no Itô energy injection: ∇Hᵀc + ½tr(BCBᵀ∇²H) ≤ 0": inj_max <= rate_tol,
        "V_t = H(X_t) − ∫uᵀy ds has drift LH − yᵀu ≤ 0 (supermartingale)": drift_ok,
        "E V_t ≤ E V_0 (empirical)": emp_ok,
    }
    holds = bool(r_ok and coiso_ok and drift_ok and emp_ok is not False)
    details = dict(
        n_states=int(xs.shape[0]), r_min_eigenvalue=r_min,
        coisotropy_residual_max=coiso_abs, coisotropy_cosine_max=coiso_rel,
        coisotropy_by_port=groups, ito_trace_term_max=trace_max, ito_trace_term_mean=trace_mean,
        ito_correction_term_max=corr_max, energy_injection_max=inj_max,
        energy_injection_mean=inj_mean, drift_of_V_max=drift_max, drift_of_V_mean=drift_mean,
        rate_tol=rate_tol, empirical_EV_excess=r["margin"], empirical_EV_ci=list(r["ci"]),
        empirical_first_violation=r["first_violation"], convention=sys.convention,
        ledger_method=L.method,
    )
    structural = []
    structural.append(f"R ⪰ 0 {'holds' if r_ok else 'FAILS'} (min eigenvalue {_g(r_min)})")
    structural.append(
        f"the noise is {'coisotropic' if coiso_ok else 'NOT coisotropic'} "
        f"(max |∇HᵀB| = {_g(coiso_abs)}, max cosine {_g(coiso_rel)})")
    emp = {True: "E V_t stays below E V_0", False: "E V_t rises above E V_0",
           None: "the empirical check of E V_t is inconclusive"}[emp_ok]
    if holds:
        verdict = (
            f"Mean-square passive: {structural[0]}, {structural[1]}, and V_t = H(X_t) − ∫uᵀy ds "
            f"is a supermartingale: its drift LH − yᵀu is at most {_g(drift_max)} on the "
            f"{xs.shape[0]} visited states checked ({emp}). The Itô term ½tr(ΣΣᵀ∇²H) (up to "
            f"{_g(trace_max)}) is offset by the Itô correction ∇Hᵀc (down to "
            f"{_g(float(st['correction'].min()))}), so the noise injects no energy "
            f"(at most {_g(inj_max)}).")
    else:
        verdict = f"Not mean-square passive: {structural[0]}; {structural[1]}."
        reading = "Itô" if sys.convention == "ito" else "Stratonovich"
        if r_ok and coiso_ok and not drift_ok:
            verdict += (
                f" These are the paper's sufficient conditions, but they do not suffice: read "
                f"in the {reading} sense the noise injects energy at rate "
                f"∇Hᵀc + ½tr(ΣΣᵀ∇²H) up to {_g(inj_max)} (mean {_g(inj_mean)}; the Itô trace "
                f"term alone up to {_g(trace_max)}), which coisotropy does not remove, so "
                f"V_t = H(X_t) − ∫uᵀy ds is not a supermartingale (drift up to {_g(drift_max)}; "
                f"{emp}, E[V_t − V_0] = {_g(r['margin'])}, band [{_g(r['ci'][0])}, "
                f"{_g(r['ci'][1])}]). A coisotropic noise read in the Stratonovich sense keeps "
                f"H's pathwise balance instead.")
        elif drift_ok and emp_ok is not False:
            verdict += (f" V_t is nevertheless a supermartingale (drift ≤ {_g(drift_max)}): the "
                        f"system is weakly passive with supply ∫uᵀy ds, but not MSP as defined.")
        else:
            verdict += (f" The energy injected by the noise (up to {_g(inj_max)} per unit time) "
                        f"outweighs the dissipation: the drift of V_t reaches {_g(drift_max)}; "
                        f"{emp} (E[V_t − V_0] = {_g(r['margin'])}).")
    return PassivityReport("msp", holds, verdict, drift_max, None, ctx.confidence, conditions,
                           details, series=r["series"])


@eqx.filter_jit
def _structural(sys, t, x, u):
    """Per-state structural quantities for the MSP check."""
    L_H = generator(sys)
    M = sys.noise_dim
    n = sys.state_dim

    def one(tk, xk, uk):
        e = sys.grad_H(xk)
        Rx = sys.R_at(xk)
        if Rx is None:
            r_min = jnp.zeros((), xk.dtype)
            r_scale = jnp.zeros((), xk.dtype)
        elif n <= 512:
            Rd = as_dense(Rx)
            r_min = jnp.min(jnp.linalg.eigvalsh(0.5 * (Rd + Rd.T)))
            r_scale = jnp.max(jnp.abs(Rd))
        else:  # Rayleigh quotient along ∇H (what passivity uses), a necessary check
            r_min = jnp.vdot(e, matvec(Rx, e)) / jnp.maximum(jnp.vdot(e, e), 1e-300)
            r_scale = jnp.abs(r_min)
        b = sys.drift(tk, xk, uk)
        LH = L_H(tk, xk, uk)
        trace = LH - jnp.vdot(e, b)
        inj = (energy_injection(sys, tk, xk, uk) if (M or sys.extra_drift is not None)
               else jnp.zeros((), xk.dtype))
        sup = jnp.vdot(sys.output(tk, xk), uk) if sys.input_dim else jnp.zeros((), xk.dtype)
        out = dict(r_min_eig=r_min, r_scale=r_scale, trace=trace, injection=inj,
                   correction=inj - trace, drift_V=LH - sup)
        if M:
            zero = jnp.zeros((M,), xk.dtype)
            _, vjp = jax.vjp(lambda w: sys.noise_increment(tk, xk, w, uk), zero)
            row = vjp(e)[0]  # ∇HᵀB, (M,)
            basis = jnp.eye(M, dtype=xk.dtype)
            norms = jax.lax.map(
                lambda w: jnp.linalg.norm(sys.noise_increment(tk, xk, w, uk)), basis,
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
        if sys.structure_noise:
            groups["structure"] = rows[:, 0]
            i = 1
        if sys.control_noise and sys.input_dim:
            groups["control"] = jnp.max(rows[:, i : i + sys.input_dim], axis=1)
            i += sys.input_dim
        if sys.base_noise_dim:
            groups["noise"] = jnp.max(rows[:, i:], axis=1)
        out["coiso_groups"] = groups
    else:
        out["coiso_abs"] = jnp.zeros((0,), x.dtype)
        out["coiso_rel"] = jnp.zeros((0,), x.dtype)
        out["coiso_groups"] = {}
    return out


# -------------------------------------------------------------- discrete
def _discrete(ctx: _Context) -> PassivityReport:
    L = ctx.ledger
    supply = np.asarray(port_supply(ctx.sys, ctx.traj, L), float)
    d = np.diff(np.asarray(L.stored, float) - supply, axis=1)  # ΔH^k − h (y^k)ᵀu^k
    res = np.diff(np.asarray(ctx.allowed_residual, float), axis=1)
    P = d.shape[0]
    mean, se, lo, hi = _band(d, ctx.z, not ctx.sys.noise_dim)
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
    conditions = {"E[ΔH^k] ≤ h E[(y^k)ᵀu^k] for every step k": holds}
    band = f"{_pct(ctx.confidence)} band [{_g(ci[0])}, {_g(ci[1])}]"
    if holds is True:
        verdict = (
            f"Passive as a discrete-time system (eq. eq:passive, h = {_g(h)}, {P} paths): "
            f"in every one of the {d.shape[1]} steps the expected energy increase stayed "
            f"below the expected supply h E[yᵀu]; the largest expected step excess is "
            f"{_g(margin)} ({band}) at step {k} (t = {_g(t[k])}).")
    elif holds is False:
        kv = int(np.argmax(violated))
        kw = int(np.flatnonzero(violated)[np.argmax(mean[violated])])  # worst flagged step
        verdict = (
            f"Not passive as a discrete-time system (eq. eq:passive, h = {_g(h)}): in "
            f"{int(violated.sum())} of {d.shape[1]} steps the expected energy increase "
            f"E[ΔH^k] exceeds the expected supply h E[(y^k)ᵀu^k] with "
            f"{_pct(ctx.confidence)} confidence, first at step {kv} (t = {_g(t[kv])}); the "
            f"worst of these steps is {kw} (t = {_g(t[kw])}), excess {_g(mean[kw])} per step. "
            f"{_causes(L)}.")
    else:
        verdict = (
            f"Inconclusive (discrete passivity, h = {_g(h)}): no step shows a significant "
            f"energy excess, but the {_pct(ctx.confidence)} band of some step excess "
            f"straddles zero (largest mean {_g(margin)}, {band}); simulate more than {P} paths.")
    return PassivityReport("discrete", holds, verdict, margin, ci, ctx.confidence, conditions,
                           details, series=dict(t=t[:-1], mean=mean, lo=lo, hi=hi,
                                                allowance=allow))


# ------------------------------------------------------------------ files
def check_passivity_file(path: str | Path, kind: str = "weak", confidence: float = 0.99,
                         **kwargs) -> PassivityReport:
    """:func:`check_passivity` of a saved trajectory (``.npz``), with the system
    rebuilt from the file's meta (``sphnn.systems.get(meta['system'],
    **meta['params'])``): what ``sphnn passivity FILE.npz`` runs."""
    from . import systems
    from .trajectory import Trajectory

    traj = Trajectory.load(path)
    meta = traj.meta or {}
    name = meta.get("system")
    if name is None or name not in systems.REGISTRY:
        raise ValueError(f"{path}: the system {name!r} in the file's meta is not a reference "
                         f"system, so it cannot be rebuilt; call sphnn.check_passivity(sys, traj)")
    from .resources import check_analysis_memory, expected_state_dim

    params = meta.get("params") or {}
    n = expected_state_dim(name, params)
    if n is not None and n != traj.state_dim:  # before building: N = 10⁸ allocates gigabytes
        raise ValueError(f"{path}: the meta asks for {name} with {params}, a system of "
                         f"{n} states, but the file holds states of dimension {traj.state_dim}")
    check_analysis_memory(traj.n_paths, traj.n_times, traj.state_dim,
                          0 if traj.dW is None else np.shape(traj.dW)[-1])
    sys = systems.get(name, **params)
    report = check_passivity(sys, traj, kind=kind, confidence=confidence, **kwargs)
    report.details.update(file=str(path), system=name, scheme=meta.get("scheme"),
                          dt=meta.get("dt"), n_paths=traj.n_paths)
    return report
