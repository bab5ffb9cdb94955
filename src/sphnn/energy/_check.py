"""``check_passivity``: run a passivity test on paths (or streamed moments), then
write its verdict; the numbers come from ``sphnn.energy._tests``, the words
from ``sphnn.energy._verdicts``."""

from __future__ import annotations

from dataclasses import replace

import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtri

from . import _tests, _verdicts
from ._ledger import Ledger, energy_ledger
from ._report import KINDS, PassivityReport

__all__ = ["check_msp_monotone", "check_passivity", "check_weak_passivity"]

_TESTS = {"strong": _tests.strong, "weak": _tests.weak, "msp": _tests.msp,
          "discrete": _tests.discrete}


def _check_confidence(confidence):
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")


def check_passivity(system, traj, kind: str = "weak", confidence: float = 0.99, *,
                    tol: float | None = None, ledger: Ledger | None = None,
                    max_states: int = 4096) -> PassivityReport:
    """Test the passivity of ``system`` from its paths ``traj`` (module docstring;
    Definition 7, eqs. (27), (28), (36)).

    **Parameters**

    - `kind`: ``"strong"``, ``"weak"``, ``"msp"``, ``"discrete"`` or
      ``"msp-monotone"`` (``t ↦ E V_t`` non-increasing: [`sphnn.monotone`][sphnn.monotone]).
    - `confidence`: level of the two-sided Monte Carlo bands ``mean ± z s/√P``
      (``z = Φ⁻¹(1 − (1 − confidence)/2)``).
    - `tol`: absolute energy tolerance added to the numerical allowance (default
      ``1e-9 (1 + E|H(X_0)|)``).
    - `ledger`: a precomputed [`energy_ledger`][sphnn.energy_ledger] of ``traj``.
    - `max_states`: ``msp`` evaluates the structural conditions on at most this
      many visited states (evenly strided).

    ``traj`` may also be streamed statistics (``simulate(..., observe=
    "passivity")``, no paths kept): then only ``kind="weak"`` is possible
    ([`sphnn.streamed_passivity`][sphnn.streamed_passivity]).
    """
    if kind not in KINDS:
        raise ValueError(f"unknown passivity kind {kind!r}; expected one of {list(KINDS)}")
    if getattr(traj, "observed", None) is not None and not hasattr(traj, "x"):
        if kind != "weak":
            raise ValueError(f"kind={kind!r} needs the paths; streamed statistics (observe=) "
                             "support kind='weak' only")
        return check_weak_passivity(system, traj, confidence, tol=tol)
    _check_confidence(confidence)
    if kind == "msp-monotone":  # t ↦ E V_t non-increasing on long roll-outs
        return check_msp_monotone(system, traj, confidence, tol=tol, ledger=ledger)
    ledger = energy_ledger(system, traj) if ledger is None else ledger
    z = float(ndtri(1.0 - (1.0 - confidence) / 2.0))
    atol = float(tol) if tol is not None else 1e-9 * (1.0 + float(jnp.mean(jnp.abs(ledger.H0))))
    finding = _verdicts.ledger_finding(system, traj, ledger, atol)
    # A residual of the size of the stored energy is no rounding term: nothing is
    # forgiven then, and the verdict says that the structure or the scheme is wrong.
    allowed = ledger.residual if finding is None else jnp.zeros_like(ledger.residual)
    ctx = _tests.Context(system=system, traj=traj, ledger=ledger, z=z, atol=atol,
                         confidence=confidence, max_states=max_states, allowed_residual=allowed)
    report, facts = _TESTS[kind](ctx)
    report = replace(report, verdict=_verdicts.render(report, facts))
    if finding is None:
        return report
    return replace(report, verdict=finding["message"] + " " + report.verdict,
                   conditions={**report.conditions, _verdicts.LEDGER_CONDITION: False},
                   details={**report.details, "ledger_finding": {
                       k: v for k, v in finding.items() if k != "message"}})


def check_msp_monotone(system, traj, confidence: float = 0.99, *, tol: float | None = None,
                       ledger=None, blocks: int = 20) -> PassivityReport:
    """Test that ``E V_t`` is non-increasing along ``traj`` ([`sphnn.monotone`][sphnn.monotone]).

    ``blocks``: the number of consecutive time blocks tested (at most the
    number of saved intervals)."""
    _check_confidence(confidence)
    if isinstance(blocks, bool) or int(blocks) != blocks or blocks < 1:
        raise ValueError(f"blocks must be a positive integer, got {blocks!r}")
    L = energy_ledger(system, traj) if ledger is None else ledger
    if np.shape(L.stored)[1] < 2:
        raise ValueError("check_msp_monotone needs at least two saved times")
    atol = float(tol) if tol is not None else 1e-9 * (1.0 + float(np.mean(np.abs(L.H0))))
    report, facts = _tests.msp_monotone(system, L, confidence, atol, int(blocks))
    report = replace(report, verdict=_verdicts.msp_monotone(report, facts))
    finding = _verdicts.ledger_finding(system, traj, L, atol)
    if finding is not None:  # (a frozen report: assigning its fields raised before)
        report = replace(report, verdict=finding["message"] + " " + report.verdict,
                         details={**report.details, "ledger_finding": {
                             k: v for k, v in finding.items() if k != "message"}})
    return report


def check_weak_passivity(system, streamed, confidence: float = 0.99, *,
                         tol: float | None = None) -> PassivityReport:
    """The ``weak`` passivity report of streamed statistics
    ([`sphnn.streamed_passivity`][sphnn.streamed_passivity])."""
    _check_confidence(confidence)
    obs = streamed.observed
    terms = obs.get("passivity") if isinstance(obs, dict) else None
    if not (isinstance(terms, dict) and {"excess", "residual"} <= set(terms)):
        raise ValueError("check_passivity of streamed statistics needs observe='passivity' "
                         "(or a list/dict containing it) in simulate")
    report, facts = _tests.streamed_weak(system, streamed, terms, confidence, tol)
    return replace(report, verdict=_verdicts.streamed_weak(report, facts))
