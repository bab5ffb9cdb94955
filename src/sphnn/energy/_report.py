"""The passivity report: a verdict in words over the numbers that decide it."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["KINDS", "PassivityReport"]

@dataclass(frozen=True)
class PassivityReport:
    """The outcome of [`check_passivity`][sphnn.check_passivity].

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
    ``series``: time series for plots (not part of
    [`to_json`][sphnn.energy.PassivityReport.to_json])."""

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
