"""Array-or-operator helpers: a structure field (``J``, ``R``, ``G``, ``Σ``) is a
dense array, a ``lineax`` linear operator, or a function of the state returning
either. These helpers apply, materialise and evaluate such fields; this module
is a leaf (it imports nothing of sphnn), so the system classes and the
stochastic calculus can both use it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import lineax as lx
from jaxtyping import Array

__all__ = ["as_dense", "cyclic_shift", "evaluate", "inner", "is_constant", "matmul", "matvec",
           "operator_shape", "rmatvec", "to_field"]


#: Columns up to which a dense product is written as a sum of scaled columns.
SMALL = 4


def cyclic_shift(y, d: int):
    """``y[(r + d) mod N]`` along the first axis (``N = y.shape[0]``), the stencil of
    matrix-free ring and band operators. For ``d ≡ ±1`` the shifted interior is one
    pad and the wrapped row a select, both fused into the consumer's loop; a second
    pad for the wrapped rows (any other ``d``) XLA:CPU materialises as an array of its
    own (one more pass), and ``jnp.roll``'s concatenation is a pass of its own."""
    N = y.shape[0]
    d %= N
    if d == 0:
        return y
    zero = jnp.zeros((), y.dtype)
    rest = [(0, 0, 0)] * (y.ndim - 1)
    if d in (1, N - 1):
        e = 1 if d == 1 else -1
        edge = N - 1 if e == 1 else 0
        row = jnp.arange(N).reshape(N, *([1] * (y.ndim - 1)))
        return jnp.where(row == edge, y[(edge + e) % N],
                         jax.lax.pad(y, zero, [(-e, e, 0), *rest]))
    return (jax.lax.pad(y, zero, [(-d, d, 0), *rest])
            + jax.lax.pad(y[:d], zero, [(N - d, 0, 0), *rest]))


def matvec(M, v):
    """``M v`` for a dense matrix or a lineax operator (never materialised)."""
    if isinstance(M, lx.AbstractLinearOperator):
        return M.mv(v)
    if jnp.ndim(M) == 2 and jnp.ndim(v) == 1:
        if 0 < M.shape[1] <= SMALL:
            # Σ_j M[:, j] v_j: vmapped over paths, elementwise work that XLA fuses into
            # the step, where a (paths, n) × (n, n) product of a tiny n is a kernel of its own
            return sum(M[:, j] * v[j] for j in range(M.shape[1]))
        # ``v Mᵀ``: vmapped over paths this is a (paths, n) × (n, n)ᵀ product
        # whose result needs no transpose (``M v`` gives (n, paths)).
        return v @ M.T
    return M @ v


def matmul(A, B):
    """``A B`` for dense matrices; a product with at most `SMALL` inner columns is
    written as ``Σ_k A[:, k] B[k, :]`` (vmapped over paths, a batched product of tiny
    matrices is a slow kernel of its own on XLA:CPU, the sum fuses into its consumer)."""
    if 0 < A.shape[1] <= SMALL:
        return sum(A[:, k : k + 1] * B[k : k + 1, :] for k in range(A.shape[1]))
    return A @ B


def rmatvec(M, v):
    """``Mᵀ v`` for a dense matrix or a lineax operator (dense: `matvec` of ``Mᵀ``)."""
    if isinstance(M, lx.AbstractLinearOperator):
        return M.transpose().mv(v)
    return matvec(jnp.asarray(M).T, v)


def inner(a, b):
    """``aᵀb`` as one fused reduction (vmapped over paths, ``jnp.vdot`` is a dot
    kernel of its own on XLA:CPU)."""
    return jnp.sum(a * b)


def as_dense(M) -> Array:
    """Materialise a dense matrix or a lineax operator."""
    if isinstance(M, lx.AbstractLinearOperator):
        return M.as_matrix()
    return jnp.asarray(M)


def operator_shape(M) -> tuple[int, ...]:
    """``(rows, columns)`` of a dense matrix or a lineax operator (a vector: ``(rows,)``)."""
    if isinstance(M, lx.AbstractLinearOperator):
        return (M.out_size(), M.in_size())
    return tuple(jnp.shape(M))  # type: ignore[return-value]


def is_constant(M) -> bool:
    """Whether a structure field is independent of the state (``None``, an array
    or a lineax operator, not a function of ``x``)."""
    return M is None or not callable(M) or isinstance(M, lx.AbstractLinearOperator)


def evaluate(M, x):
    """Evaluate a structure field at ``x``: arrays/operators are constant."""
    if M is None:
        return None
    if is_constant(M):
        return M
    return M(x)


def to_field(M):
    """A structure field as stored: ``None``, an operator or a function kept as
    given, anything else as a float array."""
    if M is None or isinstance(M, lx.AbstractLinearOperator) or callable(M):
        return M
    return jnp.asarray(M, dtype=float)
