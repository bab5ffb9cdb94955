"""The post-training check of arXiv:2509.06674's closing remarks: on long roll-outs
``t ↦ E[V_t]``, ``V_t = H(X_t) − ∫₀ᵗ uᵀy ds``, must be non-increasing.

``check_passivity(system, traj, kind="msp-monotone")`` (or
[`check_msp_monotone`][sphnn.monotone.check_msp_monotone]) cuts the saved times into ``blocks``
consecutive intervals ``[s_b, s_{b+1}]`` and tests, for each, the paired increment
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

from .energy import check_msp_monotone

__all__ = ["check_msp_monotone"]
