"""The [`Loss`][sphnn.nn.losses.Loss] object: a named objective with its data
needs, which losses, regularisers and the trainer all share (a leaf of
``sphnn.nn``, so that models' regularisers need not import the losses)."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx

from .data import Batch

__all__ = ["Loss"]


class Loss(eqx.Module):
    """A named objective ``fn(model, batch) -> scalar`` with its data needs.

    ``needs`` ⊆ {"dx", "energy"}; ``period`` (a time) asks the trainer for
    rollout windows of ``round(period/dt)`` steps, ``n_windows`` of them per
    batch."""

    fn: Callable
    name: str = eqx.field(static=True)
    needs: frozenset = eqx.field(static=True, default=frozenset())
    period: float | None = eqx.field(static=True, default=None)
    n_windows: int = eqx.field(static=True, default=0)

    def __call__(self, model, batch: Batch):
        return self.fn(model, batch)

    def window_steps(self, dt: float) -> int:
        """Rollout window length in steps for sampling interval ``dt`` (0: none)."""
        if self.period is None or self.n_windows == 0:
            return 0
        return max(1, round(self.period / dt))

    def __add__(self, other: Loss) -> Loss:
        if not isinstance(other, Loss):
            return NotImplemented
        if self.period is not None and other.period is not None and self.period != other.period:
            raise ValueError("cannot add two rollout losses with different periods")
        f, g = self.fn, other.fn
        return Loss(lambda m, b: f(m, b) + g(m, b), name=f"{self.name} + {other.name}",
                    needs=self.needs | other.needs,
                    period=self.period if self.period is not None else other.period,
                    n_windows=max(self.n_windows, other.n_windows))
