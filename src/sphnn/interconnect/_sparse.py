"""Sparse port maps ``y ↦ A y`` (dense, diagonal or segment-sum form) for the
coupling matrices ``K`` and ``D`` of an interconnection."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ..limits import DENSE_COMPOSITE_LIMIT


class SparseMap(eqx.Module):
    """``y ↦ A y`` for a sparse square ``A`` given by COO triplets: dense for a
    few ports, diagonal (DIA) form when few diagonals carry all entries (a
    chain or ring: pure shifted slices, no gather), segment sum otherwise.
    Work and memory are linear in the number of entries."""

    mode: str = eqx.field(static=True)
    size: int = eqx.field(static=True)
    offsets: tuple = eqx.field(static=True)
    values: Array | None
    rows: Array | None
    cols: Array | None

    def __init__(self, rows, cols, vals, size: int):
        self.size = int(size)
        self.offsets = ()
        self.rows = self.cols = None
        nnz = len(vals)
        if self.size <= DENSE_COMPOSITE_LIMIT:
            A = np.zeros((self.size, self.size))
            np.add.at(A, (rows, cols), vals)
            self.mode, self.values = "dense", jnp.asarray(A)
            return
        offs, inverse = np.unique(cols - rows, return_inverse=True)
        if len(offs) <= 16 and len(offs) * self.size <= 4 * nnz + 64:
            V = np.zeros((len(offs), self.size))
            np.add.at(V, (inverse, rows), vals)
            self.mode, self.values = "dia", jnp.asarray(V)
            self.offsets = tuple(int(d) for d in offs)
            return
        self.mode = "segment"
        self.values = jnp.asarray(vals)
        self.rows = jnp.asarray(rows, dtype=jnp.int32)
        self.cols = jnp.asarray(cols, dtype=jnp.int32)

    def __call__(self, y):
        if self.mode == "dense":
            return self.values @ y
        m = self.size
        if self.mode == "dia":
            # (A y)_r = Σ_d V[d, r] y[r + d]; ``lax.pad`` with negative padding shifts
            # without a gather (stacking the shifts is ~50× slower on XLA:CPU).
            zero = jnp.zeros((), y.dtype)
            out = jnp.zeros_like(y)
            for k, d in enumerate(self.offsets):
                out = out + self.values[k] * jax.lax.pad(y, zero, [(-d, d, 0)])
            return out
        return jax.ops.segment_sum(self.values * y[self.cols], self.rows, num_segments=m)
