"""Interconnection of SPHS and Dirac structures (docs/interconnection.md, paper §1.2 and §4.1).

Power-preserving interconnection (paper Proposition 3)
-----------------------------------------------------------------
``N`` systems ``dXᵢ = [(Jᵢ − Rᵢ)∇Hᵢ + Gᵢuᵢ] dt + Σᵢ dWᵢ``, ``yᵢ = Gᵢᵀ∇Hᵢ``, are
coupled through their control ports by a skew matrix ``K = −Kᵀ`` over the
concatenated inputs::

    uᵢ = −Σⱼ Kᵢⱼ yⱼ + vᵢ                                            (coupling)

With ``x = (x₁, …, x_N)``, ``H(x) = Σᵢ Hᵢ(xᵢ)`` and the block-diagonal
``J_blk, R_blk, G_blk, Σ_blk`` the closed loop is again an SPHS::

    dX = [(J_c − R_c)∇H + G_c v] dt + Σ_blk dW,    y_c = G_cᵀ∇H
    J_c = J_blk − G_blk K G_blkᵀ        (skew because K is)
    R_c = R_blk + G_blk D G_blkᵀ        (D ⪰ 0: dampers between ports)
    G_c = G_blk restricted to the external (free) inputs v

Power balance: ``∇HᵀJ_c∇H = −yᵀKy = 0``: the coupling exchanges energy
between the parts and creates none. Dampers (``damper``) are resistive
elements without storage: a force ``−c (yₐ − y_b)`` on ``a`` and the opposite
one on ``b`` (a dashpot across the relative velocity), i.e. the symmetric
part ``D = c (eₐ − e_b)(eₐ − e_b)ᵀ`` of the port relation, dissipating
``c (yₐ − y_b)² ≥ 0``. A non-skew ``K`` is rejected: it would create energy.

Every composite operator is a ``lineax.FunctionLinearOperator`` that works on
slices of the state (block diagonal) and applies ``K`` and ``D`` in diagonal
(DIA) or segment-sum form, so no dense ``n × n`` matrix is ever formed; ``N``
identical components go in as [`replicate`][sphnn.interconnect.replicate] groups and are ``vmap``-ed
over their stacked slices, so assembly and tracing cost grow linearly in
``N`` and do not loop over ``N`` in Python.

Dirac structures (paper §1.2, Definition 3)
------------------------------------------------------
[`DiracStructure`][sphnn.interconnect.DiracStructure] is the kernel form ``D = {(f, e) : F f + E e
= 0}``,
Dirac iff ``F Eᵀ + E Fᵀ = 0`` (isotropy) and ``rank [F E] = dim`` (maximality);
[`compose`][sphnn.interconnect.compose] is the paper's composition ``D_A ∘ D_B`` over shared ports
with ``(f₁, e₁, f, e) ∈ D_A`` and ``(−f, e, f₂, e₂) ∈ D_B``; and
[`DiracStructure.to_phs`][sphnn.interconnect.DiracStructure.to_phs] closes storage, resistive and
control ports
into a [`PHS`][sphnn.PHS], or reports the algebraic constraints of the
implicit (DAE) case.
"""

from ..systems.components import mass, spring
from ._assembly import interconnect
from ._coupling import Coupling, PortRef, damper, feedback, gyrator
from ._dirac import DiracStructure, ImplicitDiracError, ImplicitReport, compose
from ._network import Replicated, replicate

__all__ = [
    "Coupling", "DiracStructure", "ImplicitDiracError", "ImplicitReport", "PortRef", "Replicated",
    "compose", "damper", "feedback", "gyrator", "interconnect", "mass", "replicate", "spring",
]
