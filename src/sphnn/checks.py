"""Structural checks of a port-Hamiltonian system's fields at probe or
visited states: shapes, finiteness, ``J = −Jᵀ``, ``R = Rᵀ ⪰ 0`` (dense up to
[`sphnn.limits.DENSE_CHECK_LIMIT`][sphnn.limits.DENSE_CHECK_LIMIT] states, random quadratic-form
probes
above), and a valid correlation matrix; each failure names the field and the
state."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import Array

from .limits import DENSE_CHECK_LIMIT
from .operators import as_dense, matvec, operator_shape

__all__ = ["check_correlation", "check_finite", "check_psd", "check_rows", "check_skew",
           "check_square", "column_count", "is_traced", "probe_state", "validation_states"]


def validation_states(validate, x, n):
    """The states ``PHS(validate=...)`` checks: ``None``, the probe, ``k`` samples
    around it (fixed seed) or given states."""
    if validate is None or validate is False:
        return None
    if validate is True:
        return x[None]
    if isinstance(validate, int | np.integer):
        k = int(validate)
        if k < 1:
            raise ValueError(f"validate must be True, False, a number of states ≥ 1 or an "
                             f"array (k, {n}) of states, got {validate}")
        rng = np.random.default_rng(2)
        scales = np.array([0.3, 1.0, 3.0, 10.0])[np.arange(k) % 4][:, None]
        samples = np.asarray(x)[None] + scales * rng.standard_normal((k, n))
        return jnp.concatenate([x[None], jnp.asarray(samples, x.dtype)])[:k]
    states = jnp.asarray(validate, dtype=float)
    if states.ndim != 2 or states.shape[1] != n:
        raise ValueError(f"validate: states must have shape (k, {n}), got {states.shape}")
    return states


def probe_state(n: int) -> Array:
    # A fixed, generic state: zeros would make ∇H vanish for most systems.
    return 0.3 * jnp.asarray(np.random.default_rng(0).standard_normal(n))


def column_count(field, M, n) -> int:
    # A vector (n,) for G or Σ is a common slip; name it instead of an IndexError.
    if M is None:
        return 0
    shape = operator_shape(M)
    if len(shape) != 2:
        raise ValueError(f"{field} must be an ({n}, m) matrix (state_dim rows), got shape {shape}")
    return int(shape[1])


def is_traced(x, tree) -> bool:
    leaves = jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_array))
    return any(isinstance(leaf, jax.core.Tracer) for leaf in [x, *leaves])


def _fmt(x) -> str:
    x = np.asarray(x)
    if x.size > 6:
        return f"[{', '.join(f'{v:.3g}' for v in x[:6])}, ...] (n={x.size})"
    return "[" + ", ".join(f"{v:.3g}" for v in x) + "]"


def check_finite(field, value, x):
    if isinstance(value, lx.AbstractLinearOperator):
        return
    if not bool(jnp.all(jnp.isfinite(jnp.asarray(value)))):
        raise ValueError(f"{field} is not finite at x = {_fmt(x)}")


def check_square(field, M, n, x):
    shape = operator_shape(M)
    if shape != (n, n):
        raise ValueError(f"{field} must have shape ({n}, {n}), got {shape} at x = {_fmt(x)}")
    check_finite(field, M, x)


def check_rows(field, M, n, x, cols):
    shape = operator_shape(M)
    if len(shape) != 2 or shape[0] != n or shape[1] != cols:
        raise ValueError(
            f"{field} must have shape ({n}, {cols}) (state_dim rows), got {shape} at x = {_fmt(x)}"
        )
    check_finite(field, M, x)




def _quadratic_forms(M, n, k=8):
    """Random forms ``(uᵀMv, vᵀMu, vᵀMv/|v|², |u||v|)`` for large operators
    (``vᵀMv/|v|²`` is a Rayleigh quotient, ≥ λ_min: a negative one proves M not PSD)."""
    rng = np.random.default_rng(1)
    U = jnp.asarray(rng.standard_normal((k, n)))
    V = jnp.asarray(rng.standard_normal((k, n)))
    MV = jax.vmap(lambda v: matvec(M, v))(V)
    MU = jax.vmap(lambda u: matvec(M, u))(U)
    return (jnp.sum(U * MV, 1), jnp.sum(V * MU, 1), jnp.sum(V * MV, 1) / jnp.sum(V * V, 1),
            jnp.linalg.norm(U, axis=1) * jnp.linalg.norm(V, axis=1), MV)


def check_skew(J, x, tol):
    n = operator_shape(J)[0]
    if n <= DENSE_CHECK_LIMIT:
        A = as_dense(J)
        violation = float(jnp.max(jnp.abs(A + A.T)))
        scale = max(1.0, float(jnp.max(jnp.abs(A))))
    else:
        uMv, vMu, _, norms, MV = _quadratic_forms(J, n)
        violation = float(jnp.max(jnp.abs(uMv + vMu) / norms))
        scale = max(1.0, float(jnp.max(jnp.abs(MV))))
    if violation > tol * scale:
        raise ValueError(
            f"J must be skew-symmetric (J = -Jᵀ): max|J + Jᵀ| = {violation:.3g} at x = {_fmt(x)}"
        )


def check_psd(R, x, tol):
    n = operator_shape(R)[0]
    if n <= DENSE_CHECK_LIMIT:
        A = as_dense(R)
        asym = float(jnp.max(jnp.abs(A - A.T)))
        scale = max(1.0, float(jnp.max(jnp.abs(A))))
        min_eig = float(jnp.min(jnp.linalg.eigvalsh(0.5 * (A + A.T)))) if n else 0.0
    else:
        uMv, vMu, rayleigh, norms, MV = _quadratic_forms(R, n)
        asym = float(jnp.max(jnp.abs(uMv - vMu) / norms))
        scale = max(1.0, float(jnp.max(jnp.abs(MV))))
        min_eig = float(jnp.min(rayleigh))  # ≥ λ_min: a necessary check
    if asym > tol * scale:
        raise ValueError(
            f"R must be symmetric: max|R − Rᵀ| = {asym:.3g} at x = {_fmt(x)}"
        )
    if min_eig < -tol * scale:
        raise ValueError(
            f"R must be positive semi-definite: min eigenvalue {min_eig:.3g} at x = {_fmt(x)}"
        )


def check_correlation(C):
    asym = float(jnp.max(jnp.abs(C - C.T))) if C.size else 0.0
    if asym > 1e-10:
        raise ValueError(f"correlation must be symmetric: max|C − Cᵀ| = {asym:.3g}")
    if C.size:
        min_eig = float(jnp.min(jnp.linalg.eigvalsh(C)))
        if min_eig < -1e-10:
            raise ValueError(
                f"correlation must be positive semi-definite: min eigenvalue {min_eig:.3g}"
            )
