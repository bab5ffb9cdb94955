"""The post-training check of arXiv:2509.06674's closing remarks: on long roll-outs
``t ↦ E[V_t]``, ``V_t = H(X_t) − ∫₀ᵗ uᵀy ds``, must be non-increasing.

``check_passivity(sys, traj, kind="msp-monotone")`` (or
:func:`check_msp_monotone`) cuts the saved times into ``blocks`` consecutive
intervals ``[s_b, s_{b+1}]`` and tests, for each, the paired increment
``D_b = V_{s_{b+1}} − V_{s_b}`` over the paths: the band
``mean ± z se/√P`` (``z`` Bonferroni-corrected over the blocks) is compared
with the numerical allowance ``|E residual_{s_{b+1}} − E residual_{s_b}| + tol``
(the energy ledger's discretisation error over the block). A block whose lower
band lies above the allowance is a significant rise: ``E V`` is not monotone
(``holds = False``); all upper bands below it: monotone (``True``); otherwise
inconclusive (``None``: run more paths). The margin is the largest mean block
increase.

Unlike ``kind="msp"`` (structural conditions at the visited states plus
``E V_t ≤ E V_0``), this reads only the paths, so it applies to any learned
model, and it catches a rise that starts late (``E V_t`` above its own
earlier values while still below ``E V_0``).
"""

from __future__ import annotations

import numpy as np
from jax.scipy.special import ndtri

from .energy import PassivityReport, energy_ledger, ledger_finding

CONDITION = "t ↦ E[H(X_t) − ∫uᵀy ds] is non-increasing (block increments, Bonferroni bands)"


def check_msp_monotone(sys, traj, confidence: float = 0.99, *, tol: float | None = None,
                       ledger=None, blocks: int = 20) -> PassivityReport:
    """Test that ``E V_t`` is non-increasing along ``traj`` (module docstring).

    ``blocks``: the number of consecutive time blocks tested (at most the
    number of saved intervals)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if isinstance(blocks, bool) or int(blocks) != blocks or blocks < 1:
        raise ValueError(f"blocks must be a positive integer, got {blocks!r}")
    L = energy_ledger(sys, traj) if ledger is None else ledger
    V = np.asarray(L.stored, float) - np.asarray(L.supplied, float)
    res = np.asarray(L.residual, float).mean(axis=0)
    t = np.asarray(L.t, float)
    P, T = V.shape
    if T < 2:
        raise ValueError("check_msp_monotone needs at least two saved times")
    atol = float(tol) if tol is not None else 1e-9 * (1.0 + float(np.mean(np.abs(L.H0))))
    B = int(min(blocks, T - 1))
    edges = np.unique(np.round(np.linspace(0, T - 1, B + 1)).astype(int))
    D = V[:, edges[1:]] - V[:, edges[:-1]]  # (P, B)
    allow = np.abs(res[edges[1:]] - res[edges[:-1]]) + atol
    deterministic = not getattr(sys, "noise_dim", 1)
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
    where = f"[{t[edges[k]]:.3g}, {t[edges[k + 1]]:.3g}]"
    if holds is False:
        first = int(np.argmax(rising))
        verdict = (f"E V_t is not monotone: it rises significantly on {int(rising.sum())} of "
                   f"{D.shape[1]} blocks, first on [{t[edges[first]]:.3g}, "
                   f"{t[edges[first + 1]]:.3g}] (mean increase {mean[first]:.3g}, band "
                   f"[{lo[first]:.3g}, {hi[first]:.3g}] above the allowance "
                   f"{allow[first]:.3g}); E V_t climbs {rise:.3g} above its running minimum, "
                   "so V_t = H(X_t) − ∫uᵀy ds is not a supermartingale.")
    elif holds:
        verdict = (f"E V_t is non-increasing at {100 * confidence:g} % confidence on all "
                   f"{D.shape[1]} blocks of [{t[0]:.3g}, {t[-1]:.3g}] (largest block increase "
                   f"{mean[k]:.3g} on {where}, within the allowance {allow[k]:.3g}).")
    else:
        verdict = (f"Inconclusive: no block of E V_t rises significantly, but the band of "
                   f"block {where} (mean {mean[k]:.3g}, upper {hi[k]:.3g}) straddles the "
                   f"allowance {allow[k]:.3g}; simulate more paths than {P} to decide.")
    report = PassivityReport("msp-monotone", holds, verdict, float(mean[k]),
                             (float(lo[k]), float(hi[k])), confidence, {CONDITION: holds},
                             details, series=dict(t=t, mean=EV, block_edges=t[edges]))
    finding = ledger_finding(sys, traj, L, atol)
    if finding is not None:
        report.verdict = finding["message"] + " " + report.verdict
        report.details["ledger_finding"] = {k: v for k, v in finding.items() if k != "message"}
    return report


__all__ = ["check_msp_monotone"]
