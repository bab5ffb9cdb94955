"""The LQR of the linearisation: the baseline every nonlinear design must beat.

``A = ∂b/∂x``, ``B = ∂b/∂u`` at ``(x*, u*)`` (``b`` the Itô drift, by autodiff); the
Riccati equation ``AᵀP + PA − PBR⁻¹BᵀP + Q = 0`` is solved by SciPy's
``scipy.linalg.solve_continuous_are`` (not by hand); ``u = u* − R⁻¹BᵀP (x − x*)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .feedback import LinearFeedback


def linearise(system, x_star=None, u_star=None, t: float = 0.0):
    """``(A, B)`` of the Itô drift at ``(x*, u*)`` (default the origin, ``u = 0``)."""
    n, m = system.state_dim, system.input_dim
    x_star = jnp.zeros((n,)) if x_star is None else jnp.asarray(x_star, dtype=float)
    u_star = jnp.zeros((m,)) if u_star is None else jnp.asarray(u_star, dtype=float)
    if x_star.shape != (n,) or u_star.shape != (m,):
        raise ValueError(f"linearise: x_star must have shape ({n},) and u_star ({m},), got "
                         f"{x_star.shape} and {u_star.shape}")
    A = jax.jacfwd(lambda x: system.drift(t, x, u_star))(x_star)
    B = jax.jacfwd(lambda u: system.drift(t, x_star, u))(u_star)
    return np.asarray(A), np.asarray(B), x_star, u_star


def lqr(system, Q=None, R=None, *, x_star=None, u_star=None) -> LinearFeedback:
    """The LQR of ``system`` linearised at ``(x*, u*)`` with weights ``Q`` (``(n, n)``,
    default ``I``) and ``R`` (``(m, m)``, default ``I``); returns a
    [`LinearFeedback`][sphnn.control.LinearFeedback] carrying the Riccati solution ``P``."""
    from scipy.linalg import solve_continuous_are

    if not system.input_dim:
        raise ValueError("lqr: the system has no input port G")
    A, B, x_star, u_star = linearise(system, x_star, u_star)
    n, m = B.shape
    Q = np.eye(n) if Q is None else np.atleast_2d(np.asarray(Q, dtype=float))
    R = np.eye(m) if R is None else np.atleast_2d(np.asarray(R, dtype=float))
    if Q.shape == (1, n):
        Q = np.diag(Q[0])
    if Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError(f"lqr: Q must be ({n}, {n}) (or {n} diagonal entries) and R ({m}, {m}),"
                         f" got {Q.shape} and {R.shape}")
    if np.linalg.eigvalsh(0.5 * (Q + Q.T)).min() < 0 or np.linalg.eigvalsh(
            0.5 * (R + R.T)).min() <= 0:
        raise ValueError("lqr: Q must be positive semi-definite and R positive definite")
    try:
        P = solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise ValueError(f"lqr: the Riccati equation has no stabilising solution ({err}); "
                         "is (A, B) stabilisable at this point?") from None
    K = np.linalg.solve(R, B.T @ P)
    return LinearFeedback(jnp.asarray(K), x_star, u_star, jnp.asarray(P))


def quadratic_lyapunov(system, ctrl, Q=None, *, x_star=None):
    """``P`` with ``A_clᵀP + P A_cl = −Q`` for the closed loop linearised at ``x*``
    (``A_cl = ∂b(x, ctrl(0, x))/∂x``, SciPy's ``solve_continuous_lyapunov``), so that
    ``V = (x − x*)ᵀP(x − x*)`` is a Lyapunov function of the linearisation. A
    ``ValueError`` when ``A_cl`` is not Hurwitz."""
    from scipy.linalg import solve_continuous_lyapunov

    n = system.state_dim
    x_star = jnp.zeros((n,)) if x_star is None else jnp.asarray(x_star, dtype=float)
    A = np.asarray(jax.jacfwd(lambda x: system.drift(0.0, x, ctrl(0.0, x)))(x_star))
    eig = np.linalg.eigvals(A)
    if eig.real.max() >= 0:
        raise ValueError(f"quadratic_lyapunov: the linearised closed loop is not stable "
                         f"(eigenvalue with real part {eig.real.max():.3g})")
    Q = np.eye(n) if Q is None else np.asarray(Q, dtype=float)
    P = solve_continuous_lyapunov(A.T, -Q)
    return jnp.asarray(0.5 * (P + P.T))
