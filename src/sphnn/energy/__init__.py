"""The energy ledger of simulated paths and the verification of passivity.

**Energy ledger** (Itô form, paper eqs. (50), (52)):
over each saved interval ``[t_k, t_{k+1}]`` of length ``Δt``::

    ΔH = dissipated + supplied + injected + martingale + residual
       = −∇HᵀR∇H Δt + yᵀu Δt + (∇Hᵀ(c + a) + ½ tr(BCBᵀ∇²H)) Δt + ∇HᵀB ΔW + residual

with ``c`` the Itô correction of the Stratonovich columns, ``a`` a drift outside
the port-Hamiltonian form and ``B = [ε_S V_S, ε_C G diag(u), Σ]`` every Brownian
column. For a trajectory from an explicit scheme the terms are left-point
(Itô) sums at the *saved* resolution (save every step for a fine ledger), and
the residual is the discretisation error, which shrinks with ``h``. A trajectory
from an implicit scheme carries its exact discrete balance (``traj.balance``,
Definition 8): ``dissipated`` and ``supplied`` are taken from it,
the martingale term is the left-point Itô sum ``∇H(x_k)ᵀB(x_k)ΔW`` (exactly
mean-zero), ``injected`` is the rest of the scheme's noise and drift-correction
energy, and the residual is the scheme's own defect (round-off for
quadratic ``H``, any ``H`` with the discrete gradient scheme).

**Passivity** (Definition 7, eqs. (27), (28), (36)):
[`check_passivity`][sphnn.check_passivity] tests, from Monte Carlo paths,

- ``strong``: ``H(X_t) − H(X_0) ≤ ∫₀ᵗ uᵀy δZ^C`` for all t on every path;
- ``weak``: ``E H(X_t) − E H(X_0) ≤ E ∫₀ᵗ uᵀy δZ^C`` for all t;
- ``msp``: mean-square passivity: ``R ⪰ 0``, coisotropy ``∇HᵀΣ = 0``, and
  ``V_t = H(X_t) − ∫₀ᵗ uᵀy ds`` a supermartingale, i.e. ``LH − yᵀu ≤ 0`` on the
  visited states (the Itô term ``½tr(ΣΣᵀ∇²H)`` included: docs/conventions.md corrects
  the paper's MSP sufficiency theorem, which drops it), with the empirical
  check ``E V_t ≤ E V_0``;
- ``discrete``: ``E[ΔH^k] ≤ h E[(y^k)ᵀu^k]`` for every step k (eq. (36)).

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

from ._check import check_msp_monotone, check_passivity, check_weak_passivity
from ._ledger import Ledger, energy_ledger, port_supply
from ._report import KINDS, PassivityReport
from ._tests import RESIDUAL_FINDING
from ._verdicts import LEDGER_CONDITION, ledger_finding

__all__ = [
    "KINDS", "LEDGER_CONDITION", "RESIDUAL_FINDING", "Ledger", "PassivityReport",
    "check_msp_monotone", "check_passivity", "check_weak_passivity", "energy_ledger",
    "ledger_finding", "port_supply",
]
