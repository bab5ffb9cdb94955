"""Weak passivity from streamed moments (no paths kept).

Weak passivity (arXiv:2509.06674, eq. ``wp``) is a statement about means:
``E H(X_t) − E H(X_0) ≤ E ∫₀ᵗ uᵀy δZ^C`` for all t. Its Monte Carlo test needs
only the mean and standard error of the excess ``H(X_t) − H(X_0) − ∫uᵀy δZ^C``
and the mean of the ledger's numerical residual at the saved times, which
``simulate(..., observe="passivity")`` accumulates over chunks of paths in
memory ``O(chunk)``. :func:`sphnn.check_passivity` dispatches here when it is
given such a :class:`sphnn.streaming.Streamed` result; the band test is the
same as for stored paths (mean ± z·se against ``|E residual| + tol``).
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtri

from .energy import PassivityReport


def check_weak_passivity(sys, streamed, confidence: float = 0.99, *,
                         tol: float | None = None) -> PassivityReport:
    """The ``weak`` passivity report of ``streamed`` (module docstring)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    obs = streamed.observed
    terms = obs.get("passivity") if isinstance(obs, dict) else None
    if not (isinstance(terms, dict) and {"excess", "residual"} <= set(terms)):
        raise ValueError("check_passivity of streamed statistics needs observe='passivity' "
                         "(or a list/dict containing it) in simulate")
    z = float(ndtri(1.0 - (1.0 - confidence) / 2.0))
    t = np.asarray(streamed.t, float)
    mean = np.asarray(terms["excess"]["mean"], float)
    se = (np.zeros_like(mean) if not sys.noise_dim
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
    pct = f"{100 * confidence:g} %"
    band = f"{pct} band [{ci[0]:.3g}, {ci[1]:.3g}]"
    if holds is True:
        verdict = (f"Weakly passive ({pct} confidence, {P} paths, streamed): on average the "
                   f"system never stored more energy than it was supplied; the largest expected "
                   f"excess E[ΔH − supply] is {margin:.3g} ({band}) at t = {t[sl][k]:.3g}.")
    elif holds is False:
        verdict = (f"Not weakly passive ({P} paths, streamed): the expected excess "
                   f"E[ΔH − supply] exceeds the allowance with {pct} confidence at "
                   f"{int(violated.sum())} of {violated.size} saved times; it reaches "
                   f"{margin:.3g} ({band}) at t = {t[sl][k]:.3g}.")
    else:
        verdict = (f"Inconclusive ({P} paths, streamed): the {pct} band of the expected "
                   f"excess straddles the allowance (largest mean {margin:.3g}, {band}); "
                   "simulate more paths to decide.")
    details = dict(n_paths=P, t_worst=float(t[sl][k]), se_worst=float(se[sl][k]),
                   allowance_max=float(allow.max()), tol=atol,
                   n_times_violated=int(violated.sum()), n_times=int(violated.size), z=z,
                   ledger_method="streamed")
    return PassivityReport("weak", holds, verdict, margin, ci, confidence,
                           {"E H(X_t) − E H(X_0) ≤ E ∫uᵀy δZ^C for all t": holds}, details,
                           series=dict(t=t, mean=mean, lo=lo, hi=hi, allowance=allow))


__all__ = ["check_weak_passivity"]
