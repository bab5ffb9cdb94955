"""Weak passivity from streamed moments (no paths kept).

Weak passivity (arXiv:2509.06674, eq. (28)) is a statement about means:
``E H(X_t) − E H(X_0) ≤ E ∫₀ᵗ uᵀy δZ^C`` for all t. Its Monte Carlo test needs
only the mean and standard error of the excess ``H(X_t) − H(X_0) − ∫uᵀy δZ^C``
and the mean of the ledger's numerical residual at the saved times, which
``simulate(..., observe="passivity")`` accumulates over chunks of paths in
memory ``O(chunk)``. [`sphnn.check_passivity`][sphnn.check_passivity] dispatches here when it is
given such a [`sphnn.streaming.Streamed`][sphnn.streaming.Streamed] result; the band test is the
same as for stored paths (mean ± z·se against ``|E residual| + tol``).
"""

from __future__ import annotations

from .energy import check_weak_passivity

__all__ = ["check_weak_passivity"]
