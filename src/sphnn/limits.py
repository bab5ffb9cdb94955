"""Size limits, one named constant per meaning (a leaf module).

Each limit is a switch between an exact dense computation and a matrix-free
one; they have different costs, so they are separate numbers.
"""

from __future__ import annotations

__all__ = ["DENSE_CHECK_LIMIT", "DENSE_COMPOSITE_LIMIT", "DENSE_EIGEN_LIMIT"]

DENSE_CHECK_LIMIT = 512
"""Structure checks (``J = −Jᵀ``, ``R ⪰ 0`` in `sphnn.PHS.validate`) use the
dense matrix up to this state dimension and random quadratic-form probes above."""

DENSE_COMPOSITE_LIMIT = 64
"""An interconnection with constant structure and at most this many states is
materialised as dense arrays (``dense=None`` in `sphnn.interconnect`),
and a coupling map over at most this many ports is a dense matrix."""

DENSE_EIGEN_LIMIT = 512
"""The mean-square passivity check (``check_passivity(kind="msp")``) takes the
smallest eigenvalue of ``R(x)`` from the dense matrix up to this state
dimension, and the Rayleigh quotient along ``∇H`` (what passivity uses) above."""

# The implicit schemes' own switch (simplified Newton on a dense Jacobian, or
# Newton–Krylov) is ``sphnn.schemes.stage_solve.DENSE_LIMIT``, next to the solver.
