"""What an experiment receives and returns.

An experiment is a function ``run(ctx) -> Result``: it gets its output folder,
profile, seed and overrides, and returns its configuration, metrics, the
paper's claims beside the measured numbers, and the figures it wrote.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np

from .settings import Settings


@dataclass(frozen=True)
class Context:
    name: str
    out: Path  # OUT/NAME
    profile: str  # "quick" or "full"
    seed: int = 0
    overrides: dict = field(default_factory=dict)
    progress: bool = False
    settings: Settings | None = None  # the experiment's declared settings, overrides applied

    @property
    def figures(self) -> Path:
        path = self.out / "figures"
        path.mkdir(parents=True, exist_ok=True)
        return path

    @property
    def quick(self) -> bool:
        return self.profile == "quick"

    def key(self, index: int = 0):
        return jax.random.fold_in(jax.random.key(self.seed), index)

    def setting(self, name: str, quick, full):
        """A profile-dependent setting that ``overrides`` may replace (the
        compatibility path of experiments that declare no
        [`Settings`][sphnn.experiments.Settings])."""
        if name in self.overrides:
            value = self.overrides[name]
            if isinstance(quick, int | float) and not isinstance(quick, bool):
                if not isinstance(value, int | float) or isinstance(value, bool) or (
                        isinstance(quick, int) and value != int(value)):
                    kind = "an integer" if isinstance(quick, int) else "a number"
                    raise ValueError(f"--set {name} expects {kind} (default {quick!r}), "
                                     f"got {value!r}")
                return type(quick)(value)
            return value
        return quick if self.quick else full


@dataclass
class Claim:
    """The paper's claim, what we measured, and whether it held."""

    claim: str
    paper: str
    measured: str
    holds: bool | np.bool_ | None  # None: not decidable from this run; stored as a bool
    note: str = ""

    def __post_init__(self):
        if self.holds is not None:
            self.holds = bool(self.holds)  # numpy booleans are not JSON


@dataclass
class Result:
    config: dict
    metrics: dict
    claims: list[Claim]
    figures: list[str]  # paths relative to the experiment folder
    summary: str = ""
