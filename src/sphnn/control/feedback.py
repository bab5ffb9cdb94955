"""Feedback laws ``u = ctrl(t, x)`` as Equinox modules: the common base, sums,
linear state feedback and damping injection (arXiv:2509.06674, §6: ``u = −K(x) + μ(x)``).

Every controller is a pure function of ``(t, x)`` returning ``(m_u,)`` and can be
passed as ``simulate(..., control=ctrl)`` or ``solve(..., control=ctrl)``.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float


class Controller(eqx.Module):
    """A feedback law ``u = ctrl(t, x)``; ``a + b`` adds two laws. Abstract: every
    concrete controller is a final subclass implementing ``__call__``."""

    @abc.abstractmethod
    def __call__(self, t, x: Float[Array, " n"]) -> Float[Array, " m"]:
        """The input ``u(t, x)``."""

    def __add__(self, other: Controller) -> Sum:
        return Sum((self, other))


class Sum(Controller):
    """``u = Σ_i ctrl_i(t, x)``, e.g. the deterministic design plus the stochastic
    compensation, ``u = −K(x) + μ(x)`` (arXiv:2509.06674, §6)."""

    parts: tuple

    def __call__(self, t, x):
        return sum(p(t, x) for p in self.parts)


class LinearFeedback(Controller):
    """``u = u* − K (x − x*)`` (an LQR, a tuned gain). ``P`` (optional) is the
    quadratic Lyapunov matrix of the design, ``V = (x − x*)ᵀ P (x − x*)``."""

    K: Float[Array, "m n"]
    x_star: Float[Array, " n"]
    u_star: Float[Array, " m"]
    P: Float[Array, "n n"] | None = None

    def __call__(self, t, x):
        return self.u_star - self.K @ (x - self.x_star)

    def lyapunov(self, x):
        """``V(x) = (x − x*)ᵀ P (x − x*)``."""
        if self.P is None:
            raise ValueError("this LinearFeedback carries no Lyapunov matrix P")
        z = x - self.x_star
        return z @ self.P @ z


def gain_matrix(gain, m: int, what: str) -> Array:
    K = np.asarray(gain, dtype=float)
    if K.ndim == 0:
        K = float(K) * np.eye(m)
    elif K.ndim == 1 and K.shape == (m,):
        K = np.diag(K)
    if K.shape != (m, m):
        raise ValueError(f"{what}: gain must be a number, {m} numbers or an ({m}, {m}) matrix "
                         f"(the input dimension), got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError(f"{what}: gain must be finite, got {gain!r}")
    lam = np.linalg.eigvalsh(0.5 * (K + K.T)) if m else np.zeros(0)
    if m and lam.min() < -1e-12 * max(1.0, np.abs(lam).max()):
        raise ValueError(f"{what}: gain must be positive semi-definite (K ⪰ 0): its symmetric "
                         f"part has eigenvalue {lam.min():.3g}")
    return jnp.asarray(K)


class DampingInjection(Controller):
    """Damping injection ``u = −K y``, ``y = G(x)ᵀ∇H(x)`` with ``K ⪰ 0``: the
    closed loop is the SPHS with ``R + G K_s Gᵀ`` (``K_s`` the symmetric part) and
    ``J − G K_a Gᵀ`` (``K_a`` the skew part), so ``LH = −∇Hᵀ(R + G K_s Gᵀ)∇H +
    ½ tr(ΣΣᵀ∇²H)`` (paper eq. (52) with ``u = −K y``)."""

    system: eqx.Module
    K: Float[Array, "m m"]

    def __call__(self, t, x):
        return -self.K @ self.system.output(t, x)


def damping_injection(system, gain) -> DampingInjection:
    """``u = −K y`` (``gain``: a number, one number per input, or an ``(m, m)`` matrix
    with positive semi-definite symmetric part; otherwise a ``ValueError``)."""
    if not system.input_dim:
        raise ValueError("damping_injection: the system has no input port G")
    return DampingInjection(system, gain_matrix(gain, system.input_dim, "damping_injection"))
